"""Before/after renders of ``sago clean`` for docs/app.md: a scene from several sides, before, with what
goes tinted red, and after, every row from the same cameras (framed on the scene before clean-up).

    python scripts/clean_figures.py SCENE OUT.png [--sides 4] [--zoom 1.6] [--px 320]
"""

from __future__ import annotations

import argparse
import math

import numpy as np
from PIL import Image

from app.view import content_bounds
from sago_core.cameras import Camera, look_at
from sago_core.clean import find_floaters
from sago_core.render import render
from sago_core.scene.io import load_scene
from sago_core.scene.model import SH_C0, GaussianScene

PITCH_DEG = 20.0  # above the horizon: the ground and what lies under its rim both show
FOV_DEG = 50.0


def side_cameras(scene: GaussianScene, up: np.ndarray, sides: int, zoom: float, px: int) -> list[Camera]:
    """``sides`` cameras around the bulk of ``scene``, ``zoom`` x its bounding radius away (1: the bulk
    fills the view; more: room for what floats around it)."""
    low, high = content_bounds(scene)
    centre, radius = 0.5 * (low + high), 0.5 * float(np.linalg.norm(high - low)) * zoom
    a = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    cams = []
    for k in range(sides):
        t = 2 * math.pi * k / sides
        d = math.cos(math.radians(PITCH_DEG)) * (math.cos(t) * a + math.sin(t) * b) + math.sin(math.radians(PITCH_DEG)) * up
        eye = centre + d * radius / math.sin(math.radians(FOV_DEG / 2))
        cams.append(look_at(eye, centre, up, width=px, height=px, fov_y_deg=FOV_DEG))
    return cams


def tinted(scene: GaussianScene, mask: np.ndarray) -> GaussianScene:
    """A copy with the Gaussians of ``mask`` flat red (view-independent)."""
    out = scene.subset(np.arange(scene.n))
    sh = out.sh.copy()
    sh[mask, 0, :] = (np.array([1.0, 0.0, 0.0]) - 0.5) / SH_C0
    sh[mask, 1:, :] = 0.0
    out.sh = sh
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scene")
    p.add_argument("out")
    p.add_argument("--sides", type=int, default=4)
    p.add_argument("--zoom", type=float, default=1.6)
    p.add_argument("--px", type=int, default=320)
    args = p.parse_args()
    scene = load_scene(args.scene)
    report = find_floaters(scene)
    cams = side_cameras(scene, report.up, args.sides, args.zoom, args.px)
    rows = []
    for version in (scene, tinted(scene, report.mask), scene.subset(~report.mask)):
        rows.append(np.concatenate([(np.clip(render(version, c).rgb, 0, 1) * 255).astype(np.uint8) for c in cams], axis=1))
    Image.fromarray(np.concatenate(rows, axis=0)).save(args.out)
    print(f"{args.scene}: {report.count} of {scene.n} Gaussians go; {args.out}")


if __name__ == "__main__":
    main()
