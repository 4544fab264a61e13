"""One click on real trained scenes (y-down) with the default engine. Skips without ../shared/data."""


import numpy as np
import pytest

from sago_core.cameras import look_at
from sago_core.plan import segment
from sago_core.prompts import Prompt
from _formats_factory import shared_data

pytestmark = pytest.mark.slow  # two full segmentations of ~100k-Gaussian scenes

DATA = shared_data()
UP = np.array([0.0, -1.0, 0.0])


def _load(name):
    path = DATA / name
    if not path.is_file():
        pytest.skip(f"real scene {path} not available")
    from sago_core.scene.io import load_scene

    return load_scene(path)


def _camera(center, radius, yaw_deg, aim=np.zeros(3)):
    a = np.radians(yaw_deg)
    eye = center + radius * np.array([np.cos(a) * 0.92, -0.38, np.sin(a) * 0.92])
    return look_at(eye, center + aim, UP, width=384, height=384, fov_y_deg=50)


@pytest.fixture(scope="module")
def guitar():
    scene = _load("guitar.compressed.ply")
    centre = np.median(scene.means, axis=0)
    lo, hi = np.percentile(scene.means, [5, 95], axis=0)
    cam = _camera(centre, 0.9 * float(np.linalg.norm(hi - lo)), 0.0)
    return scene, cam, segment(scene, cam, Prompt.click(190, 230))  # on the body, seen from the front


@pytest.fixture(scope="module")
def seal():
    scene = _load("luma-seal.splat")
    dark = (scene.base_colors.max(1) < 0.25) & (scene.opacities > 0.5)
    cam = _camera(np.median(scene.means[dark], axis=0), 3.2, 90.0, aim=np.array([0.0, -0.3, 0.0]))
    return scene, segment(scene, cam, Prompt.click(205, 205))  # on the seal's body


def test_guitar_click_keeps_the_guitar_and_not_its_stand(guitar):
    scene, _, res = guitar
    h = scene.means @ UP
    floor, top = np.percentile(h, [1, 99])
    sel = h[res.selected]
    assert len(res.selected) > 0.1 * scene.n
    # The stand's feet and base stand on the floor; the guitar hangs above them: few of the Gaussians
    # there are selected.
    low = h < floor + 0.05 * (top - floor)
    assert np.isin(np.flatnonzero(low), res.selected).mean() < 0.1
    # The neck (the upper part of the scene) comes with the body.
    assert np.percentile(sel, 98) > floor + 0.4 * (top - floor)


def test_guitar_click_covers_the_clicked_body(guitar):
    from sago_core.render import render

    scene, cam, res = guitar
    depth = render(scene, cam).depth[230, 190]
    p = cam.unproject(np.array([[190.0, 230.0]]), np.array([depth]))[0]
    near = np.flatnonzero((np.linalg.norm(scene.means - p, axis=1) < 0.1) & (scene.opacities > 0.5))
    assert len(near) > 20 and np.isin(near, res.selected).mean() > 0.8


def test_guitar_click_brings_the_plain_back_panel(guitar):
    from sago_core.render import render

    # Seen from behind, the selection looks like the guitar's brown back, not the front's splats from
    # behind (the back is trained with a few big splats that growing over fine ones never reaches).
    scene, cam, res = guitar
    p = cam.unproject(np.array([[190.0, 230.0]]), np.array([render(scene, cam).depth[230, 190]]))[0]
    centre = np.median(scene.means, axis=0)
    lo, hi = np.percentile(scene.means, [5, 95], axis=0)
    back = _camera(centre, 0.9 * float(np.linalg.norm(hi - lo)), 180.0)
    full = render(scene, back, want_index=True)
    idx = np.maximum(full.index, 0)
    body = (full.index >= 0) & (full.alpha > 0.5) & (np.linalg.norm(scene.means[idx] - p, axis=-1) < 0.3)
    body &= scene.base_colors[idx].max(-1) > 0.25  # not the black stand
    assert body.sum() > 300
    obj = render(scene, back, subset=res.selected)
    err = np.abs(obj.rgb[body] - full.rgb[body]).mean(-1)
    assert (err < 0.1).mean() > 0.6


def test_hidden_behind_takes_a_far_side_but_not_a_table():
    from sago_core.cameras import look_at
    from sago_core.segmenters.builtin import hidden_behind

    cam = look_at(np.array([0.0, 0.0, -2.0]), np.zeros(3), UP, width=64, height=64, fov_y_deg=50)
    g = np.linspace(-0.3, 0.3, 13)
    front = np.array([[x, y, 0.0] for x in g for y in g])  # the region: a panel facing the camera
    mask = np.zeros((64, 64), dtype=bool)
    uv, _ = cam.project(front)
    mask[int(uv[:, 1].min()) : int(uv[:, 1].max()) + 1, int(uv[:, 0].min()) : int(uv[:, 0].max()) + 1] = True
    coarse = np.array([[0.0, 0.0, 0.05], [0.1, 0.1, 0.05], [0.0, 0.0, 0.5]])  # behind it; far behind
    normals = np.tile([0.0, 0.0, 1.0], (3, 1))
    px, _ = cam.project(coarse)
    args = (front, mask, coarse, np.full(3, 0.1), normals, np.ones(3, bool), px, np.zeros(3, bool))
    far = np.array([[2.0, 2.0, 3.0]])
    assert hidden_behind(*args, far, 0.15).tolist() == [True, True, False]
    # Seen splats around them in their plane: a support surface showing around the object.
    table = np.array([[x, y, 0.05] for x in (-0.8, 0.8) for y in np.linspace(-0.8, 0.8, 5)])
    assert not hidden_behind(*args, table, 0.15).any()


def test_seal_click_keeps_the_ball_and_not_the_pedestal_base(seal):
    scene, res = seal
    h = scene.means @ UP
    sel = h[res.selected]
    # The ball on its nose is the highest thing in the scene: the selection reaches it.
    assert np.percentile(sel, 99) > np.percentile(h, 99) - 0.05
    # The pedestal's cylinder (below its top slab) is left out.
    assert np.mean(sel < -0.2) < 0.02


@pytest.mark.xfail(reason="known weakness: the built-in segmenter merges the pedestal's top slab with the seal", strict=False)
def test_seal_click_leaves_the_pedestal_top_out(seal):
    scene, res = seal
    bright = scene.base_colors.mean(1) > 0.45  # the pedestal is light stone, the seal dark bronze
    assert bright[res.selected].mean() < 0.15
