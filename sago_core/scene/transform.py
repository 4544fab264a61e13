"""Similarity transforms of a ``GaussianScene``: positions, orientations, scales and view-dependent
colour (spherical harmonics of degree 1-3) moved together, so a rotated object looks like the original
seen from the rotated viewpoint.

SH convention: ``sago_core.scene.sh`` (the INRIA 3DGS basis), evaluated on the unit direction from the
camera to the Gaussian. Rotating an object by R turns its colour function f(d) into
f(R^T d); on each band l this is a linear map of the 2l+1 coefficients (the real-SH Wigner matrix),
which we obtain exactly by solving the basis evaluated on a fixed set of directions before and after the
rotation (the band is closed under rotation, so the least-squares fit has zero residual).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..checks import check_shape
from ..math3d import normalize, quat_multiply, quat_to_rotmat, rotmat_to_quat
from .model import GaussianScene
from .sh import sh_basis


def _basis(dirs: np.ndarray, degree: int) -> np.ndarray:
    """``[D, (degree+1)^2]`` real SH basis at unit directions ``[D, 3]``."""
    out = np.empty(((degree + 1) ** 2, len(dirs)), dtype=np.float64)
    sh_basis(dirs[:, 0], dirs[:, 1], dirs[:, 2], out)
    return out.T


def _fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    phi = np.pi * (1 + 5**0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def sh_rotation_matrices(rotation: np.ndarray, degree: int) -> list[np.ndarray]:
    """Per band l = 1..degree, the ``[2l+1, 2l+1]`` matrix D_l with ``c_new = D_l @ c`` for the
    coefficients of an object rotated by ``rotation`` ``[3, 3]``."""
    check_shape(rotation, [3, 3], "rotation")
    dirs = _fibonacci_sphere(64)
    # f_new(d) = f(R^T d): rows of dirs @ R are R^T d.
    before = _basis(dirs, degree)
    after = _basis(dirs @ np.asarray(rotation, dtype=np.float64), degree)
    out = []
    for band in range(1, degree + 1):
        sl = slice(band * band, (band + 1) * (band + 1))
        # before[:, sl] @ X = after[:, sl]; then f_new coefficients are X @ c.
        x, *_ = np.linalg.lstsq(before[:, sl], after[:, sl], rcond=None)
        out.append(x)
    return out


def rotate_sh(sh: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """SH coefficients ``[N, K, 3]`` of Gaussians rotated by ``rotation`` ``[3, 3]`` (DC unchanged)."""
    sizes = check_shape(sh, ["N", "K", 3], "sh")
    degree = int(round(sizes["K"] ** 0.5)) - 1
    out = np.array(sh, dtype=np.float32, copy=True)
    for band, d in enumerate(sh_rotation_matrices(rotation, degree), start=1):
        sl = slice(band * band, (band + 1) * (band + 1))
        out[:, sl] = np.einsum("jk,nkc->njc", d, sh[:, sl].astype(np.float64)).astype(np.float32)
    return out


@dataclass(frozen=True, eq=False)
class Pose:
    """A similarity transform x -> scale * R x + translation.

    Attributes:
        wxyz: ``[4]`` unit rotation quaternion, w first.
        translation: ``[3]``.
        scale: uniform scale factor (> 0).
    """

    wxyz: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: float = 1.0

    def __post_init__(self) -> None:
        q = normalize(np.asarray(self.wxyz, dtype=np.float64).reshape(-1))
        t = np.asarray(self.translation, dtype=np.float64).reshape(-1)
        check_shape(q, [4], "pose.wxyz")
        check_shape(t, [3], "pose.translation")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t)) and np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"pose: needs a finite rotation and translation and a positive scale, got scale={self.scale}")
        object.__setattr__(self, "wxyz", q * (1.0 if q[0] >= 0 else -1.0))
        object.__setattr__(self, "translation", t)
        object.__setattr__(self, "scale", float(self.scale))

    @classmethod
    def from_matrix(cls, rotation: np.ndarray, translation: np.ndarray, scale: float = 1.0) -> "Pose":
        check_shape(np.asarray(rotation), [3, 3], "rotation")
        return cls(rotmat_to_quat(np.asarray(rotation, dtype=np.float64)), translation, scale)

    @property
    def rotation(self) -> np.ndarray:
        """``[3, 3]`` rotation matrix."""
        return quat_to_rotmat(self.wxyz)

    @property
    def is_identity(self) -> bool:
        return bool(np.allclose(self.wxyz, [1, 0, 0, 0], atol=1e-9) and np.allclose(self.translation, 0, atol=1e-9) and abs(self.scale - 1) < 1e-9)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Points ``[N, 3]`` mapped by this pose."""
        check_shape(points, ["N", 3], "points")
        return self.scale * (np.asarray(points, dtype=np.float64) @ self.rotation.T) + self.translation

    def inverse(self) -> "Pose":
        """The pose undoing this one."""
        r_t = self.rotation.T
        return Pose(self.wxyz * np.array([1.0, -1.0, -1.0, -1.0]), -(r_t @ self.translation) / self.scale, 1.0 / self.scale)

    def compose(self, inner: "Pose") -> "Pose":
        """The pose ``self(inner(x))``."""
        return Pose(
            quat_multiply(self.wxyz, inner.wxyz),
            self.apply(inner.translation[None])[0],
            self.scale * inner.scale,
        )


def transform_scene(scene: GaussianScene, pose: Pose) -> GaussianScene:
    """A copy of ``scene`` moved by ``pose``: centres, orientations, scales and SH coefficients of
    degree 1-3 (rotated band by band). Opacity, extras and indices are kept. Extras named like INRIA
    normals (``nx, ny, nz``) are rotated too."""
    r = pose.rotation
    quats = quat_multiply(pose.wxyz[None], scene.quats.astype(np.float64))
    extras = dict(scene.extras)
    if all(k in extras for k in ("nx", "ny", "nz")):
        normals = np.stack([extras["nx"], extras["ny"], extras["nz"]], axis=1).astype(np.float64) @ r.T
        extras.update(nx=normals[:, 0].astype(np.float32), ny=normals[:, 1].astype(np.float32), nz=normals[:, 2].astype(np.float32))
    return GaussianScene(
        means=pose.apply(scene.means).astype(np.float32),
        quats=normalize(quats).astype(np.float32),
        log_scales=scene.log_scales + np.float32(np.log(pose.scale)),
        opacity_logits=scene.opacity_logits.copy(),
        sh=rotate_sh(scene.sh, r) if scene.sh_degree > 0 else scene.sh.copy(),
        extras=extras,
        indices=scene.indices.copy(),
        source_format=scene.source_format,
    )
