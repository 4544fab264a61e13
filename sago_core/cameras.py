"""Pinhole cameras in the OpenCV convention, stated once for all of sago:

* camera axes: x right, y down, z forward (the viewing direction);
* ``world_to_camera`` is a 4x4 matrix taking homogeneous world points to camera points;
* pixel (0, 0) is the top-left corner of the top-left pixel, so the centre of pixel (row i, column j) is
  at (u, v) = (j + 0.5, i + 0.5), and a centred camera has cx = W / 2, cy = H / 2.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .checks import check_shape
from .errors import CameraError
from .math3d import normalize, quat_to_rotmat, rotmat_to_quat


_COMPILED_FROM = 50_000  # points from which projecting runs compiled (below, numpy is as fast)
_KERNELS: dict = {}


def _project_kernel():
    from numba import njit, prange

    @njit(parallel=True, cache=True, nogil=True)
    def project(points, r, t, fx, fy, cx, cy, width, height, near, uv, z, pix):
        # Camera.to_camera's and project's arithmetic, term by term (identical results), in one pass;
        # pix: the flat pixel index of a centre in front (z > near) and on-screen, else -1.
        for i in prange(len(points)):
            p0, p1, p2 = np.float64(points[i, 0]), np.float64(points[i, 1]), np.float64(points[i, 2])
            x = p0 * r[0, 0] + p1 * r[0, 1] + p2 * r[0, 2] + t[0]
            y = p0 * r[1, 0] + p1 * r[1, 1] + p2 * r[1, 2] + t[1]
            zz = p0 * r[2, 0] + p1 * r[2, 1] + p2 * r[2, 2] + t[2]
            z[i] = zz
            inv = 1.0 / zz if zz > 1e-9 else np.nan
            u = fx * x * inv + cx
            v = fy * y * inv + cy
            uv[i, 0], uv[i, 1] = u, v
            pix[i] = -1
            if zz > near and u >= 0 and u < width and v >= 0 and v < height:
                pix[i] = int(v) * width + int(u)

    return project


def _project_compiled(camera: "Camera", points: np.ndarray, near: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(uv [N, 2], z [N], pix [N])`` of ``points`` ``[N, 3]`` (see ``_project_kernel``)."""
    if "project" not in _KERNELS:
        _KERNELS["project"] = _project_kernel()
    n = len(points)
    uv, z, pix = np.empty((n, 2), np.float64), np.empty(n, np.float64), np.empty(n, np.int64)
    wc = camera.world_to_camera
    _KERNELS["project"](np.ascontiguousarray(points), np.ascontiguousarray(wc[:3, :3], dtype=np.float64),
                        np.ascontiguousarray(wc[:3, 3], dtype=np.float64), float(camera.fx), float(camera.fy),
                        float(camera.cx), float(camera.cy), int(camera.width), int(camera.height), float(near), uv, z, pix)
    return uv, z, pix


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera: intrinsics in pixels and a ``[4, 4]`` world-to-camera transform."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    world_to_camera: np.ndarray

    def __post_init__(self) -> None:
        w2c = np.asarray(self.world_to_camera, dtype=np.float64)
        check_shape(w2c, [4, 4], "world_to_camera")
        object.__setattr__(self, "world_to_camera", w2c)
        if self.width <= 0 or self.height <= 0:
            raise CameraError(f"camera: width and height must be positive, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise CameraError(f"camera: fx and fy must be positive, got fx={self.fx}, fy={self.fy}")
        if not all(math.isfinite(v) for v in (self.fx, self.fy, self.cx, self.cy)):
            raise CameraError(f"camera: fx, fy, cx and cy must be finite, got {self.fx}, {self.fy}, {self.cx}, {self.cy}")
        if not np.all(np.isfinite(w2c)):
            raise CameraError("camera: world_to_camera has NaN or infinite entries")

    # -- pose ------------------------------------------------------------------------------------------
    @property
    def rotation(self) -> np.ndarray:
        """``[3, 3]`` world-to-camera rotation."""
        return self.world_to_camera[:3, :3]

    @property
    def camera_to_world(self) -> np.ndarray:
        """``[4, 4]`` inverse of ``world_to_camera``."""
        return np.linalg.inv(self.world_to_camera)

    @property
    def position(self) -> np.ndarray:
        """``[3]`` camera centre in world coordinates."""
        r, t = self.world_to_camera[:3, :3], self.world_to_camera[:3, 3]
        return -r.T @ t

    @property
    def forward(self) -> np.ndarray:
        """``[3]`` viewing direction (camera +z) in world coordinates."""
        return self.world_to_camera[2, :3].copy()

    @property
    def fov_y(self) -> float:
        """Vertical field of view in radians."""
        return 2.0 * math.atan(0.5 * self.height / self.fy)

    @property
    def intrinsics(self) -> np.ndarray:
        """``[3, 3]`` matrix K."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)

    # -- projection ------------------------------------------------------------------------------------
    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points ``[N, 3]`` to camera coordinates ``[N, 3]``."""
        check_shape(points, ["N", 3], "points")
        r, t = self.world_to_camera[:3, :3], self.world_to_camera[:3, 3]
        p = np.asarray(points, dtype=np.float64)  # no copy when the caller already has float64
        # Column by column: a BLAS product with an inner size of 3 is several times slower here.
        return p[:, 0:1] * r[:, 0] + p[:, 1:2] * r[:, 1] + p[:, 2:3] * r[:, 2] + t

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points ``[N, 3]`` to pixels ``[N, 2]`` (u, v) and depth ``[N]`` (camera z).

        Points at z <= 0 get NaN pixels.
        """
        if len(points) >= _COMPILED_FROM:
            check_shape(points, ["N", 3], "points")
            return _project_compiled(self, points, math.inf)[:2]
        pc = self.to_camera(points)
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(z > 1e-9, 1.0 / z, np.nan)
        uv = np.stack([self.fx * pc[:, 0] * inv + self.cx, self.fy * pc[:, 1] * inv + self.cy], axis=1)
        return uv, z

    def pixels(self, points: np.ndarray, near: float) -> tuple[np.ndarray, np.ndarray]:
        """``([N] int64, [N] float64)``: the flat pixel index ``v * width + u`` where each of ``points``
        ``[N, 3]`` projects in front of the camera (camera z > ``near``) and on-screen, else -1, and its
        camera z; the pixels ``project`` gives, in one compiled pass (MFF asks it of every candidate in
        every drone view)."""
        check_shape(points, ["N", 3], "points")
        _, z, pix = _project_compiled(self, points, near)
        return pix, z

    def unproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels ``[N, 2]`` with camera-z depth ``[N]`` to world points ``[N, 3]``."""
        sizes = check_shape(uv, ["N", 2], "uv")
        check_shape(depth, ["N"], "depth", sizes)
        x = (uv[:, 0] - self.cx) / self.fx * depth
        y = (uv[:, 1] - self.cy) / self.fy * depth
        pc = np.stack([x, y, depth], axis=1)
        c2w = self.camera_to_world
        return pc @ c2w[:3, :3].T + c2w[:3, 3]

    def pixel_ray(self, u: float, v: float) -> tuple[np.ndarray, np.ndarray]:
        """World-space origin ``[3]`` and unit direction ``[3]`` of the ray through pixel (u, v)."""
        d_cam = np.array([(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0])
        c2w = self.camera_to_world
        return c2w[:3, 3].copy(), normalize(c2w[:3, :3] @ d_cam)

    def resized(self, width: int, height: int) -> "Camera":
        """The same view at another resolution (intrinsics scaled per axis)."""
        sx, sy = width / self.width, height / self.height
        return Camera(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, self.world_to_camera)

    # -- JSON ------------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "width": int(self.width),
            "height": int(self.height),
            "fx": float(self.fx),
            "fy": float(self.fy),
            "cx": float(self.cx),
            "cy": float(self.cy),
            "world_to_camera": [[float(v) for v in row] for row in self.world_to_camera],
        }

    @classmethod
    def from_dict(cls, d: dict, source: str = "camera") -> "Camera":
        if not isinstance(d, dict):
            raise CameraError(f"{source}: expected a JSON object, got {type(d).__name__}")
        missing = [k for k in ("width", "height", "fx", "fy", "cx", "cy", "world_to_camera") if k not in d]
        if missing:
            raise CameraError(f"{source}: missing field(s) {', '.join(missing)}")
        try:
            w2c = np.asarray(d["world_to_camera"], dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise CameraError(f"{source}: world_to_camera is not a 4x4 array of numbers ({e})") from None
        if w2c.shape != (4, 4):
            raise CameraError(f"{source}: world_to_camera must be 4 rows of 4 numbers, got shape {list(w2c.shape)}")
        # JSON numbers only: a string or a boolean here is a broken file, not a value to coerce.
        bad = [k for k in ("width", "height", "fx", "fy", "cx", "cy") if isinstance(d[k], bool) or not isinstance(d[k], (int, float))]
        if bad:
            raise CameraError(f"{source}: {', '.join(bad)} must be numbers")
        width, height = int(d["width"]), int(d["height"])
        fx, fy, cx, cy = (float(d[k]) for k in ("fx", "fy", "cx", "cy"))
        if width != d["width"] or height != d["height"]:
            raise CameraError(f"{source}: width and height must be integers")
        try:
            camera = cls(width, height, fx, fy, cx, cy, w2c)
        except CameraError as e:
            raise CameraError(f"{source}: {str(e).removeprefix('camera: ')}") from None
        if not np.allclose(w2c[3], [0, 0, 0, 1]):
            raise CameraError(f"{source}: world_to_camera's last row must be [0, 0, 0, 1], got {w2c[3].tolist()}")
        return camera

    def save(self, path: str | Path) -> None:
        from .fileio import atomic_write_bytes

        atomic_write_bytes(path, json.dumps(self.to_dict(), indent=1).encode())

    @classmethod
    def load(cls, path: str | Path) -> "Camera":
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except OSError as e:
            raise CameraError(f"{path}: cannot read ({e.strerror or e})") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise CameraError(f"{path}: not valid JSON ({e})") from None
        return cls.from_dict(d, source=str(path))

    # -- viser -----------------------------------------------------------------------------------------
    @classmethod
    def from_viser(cls, position: np.ndarray, wxyz: np.ndarray, fov_y: float, width: int, height: int) -> "Camera":
        """From viser's client camera: ``position`` [3], camera-to-world ``wxyz`` [4] in OpenCV axes,
        vertical ``fov_y`` in radians, image size in pixels."""
        r_c2w = quat_to_rotmat(np.asarray(wxyz, dtype=np.float64))
        w2c = np.eye(4)
        w2c[:3, :3] = r_c2w.T
        w2c[:3, 3] = -r_c2w.T @ np.asarray(position, dtype=np.float64)
        f = 0.5 * height / math.tan(0.5 * fov_y)
        return cls(int(width), int(height), f, f, width / 2.0, height / 2.0, w2c)

    def to_viser(self) -> tuple[np.ndarray, np.ndarray, float]:
        """``(position [3], camera-to-world wxyz [4], vertical fov in radians)`` for viser."""
        return self.position, rotmat_to_quat(self.rotation.T), self.fov_y


def look_at(
    eye: np.ndarray,
    target: np.ndarray,
    up: np.ndarray,
    *,
    width: int = 512,
    height: int = 512,
    fov_y_deg: float = 50.0,
) -> Camera:
    """A centred camera at ``eye`` looking at ``target``, with world ``up`` [3] pointing up in the image
    (towards -y). Raises ``CameraError`` if eye == target or the view is parallel to ``up``."""
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    up = normalize(np.asarray(up, dtype=np.float64))
    f = target - eye
    if np.linalg.norm(f) < 1e-12:
        raise CameraError("look_at: eye and target coincide")
    f = normalize(f)
    x = np.cross(f, up)
    if np.linalg.norm(x) < 1e-9:
        # Looking straight along the up axis: any right vector will do; pick one deterministically.
        helper = np.array([1.0, 0.0, 0.0]) if abs(f[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
        x = np.cross(f, helper)
    x = normalize(x)
    y = np.cross(f, x)
    w2c = np.eye(4)
    w2c[:3, :3] = np.stack([x, y, f])
    w2c[:3, 3] = -w2c[:3, :3] @ eye
    fy = 0.5 * height / math.tan(math.radians(fov_y_deg) / 2)
    return Camera(width, height, fy, fy, width / 2.0, height / 2.0, w2c)


@dataclass(frozen=True, eq=False)
class OrbitFrame:
    """An object-centric spherical frame: ``center`` [3], unit ``up`` [3], and unit ``ref`` [3]
    (horizontal direction of yaw 0, usually from the centre towards the prompt camera).

    Yaw turns counter-clockwise seen from above (right-handed about ``up``); pitch is the elevation
    above the plane normal to ``up``.
    """

    center: np.ndarray
    up: np.ndarray
    ref: np.ndarray

    @classmethod
    def from_camera(cls, camera: Camera, center: np.ndarray, up: np.ndarray) -> tuple["OrbitFrame", float, float]:
        """The frame whose yaw 0 points at ``camera``, with the camera's radius and pitch (radians)."""
        center = np.asarray(center, dtype=np.float64)
        up = normalize(np.asarray(up, dtype=np.float64))
        d = camera.position - center
        radius = float(np.linalg.norm(d))
        if radius < 1e-12:
            raise CameraError("orbit: camera sits at the orbit centre")
        horiz = d - up * (d @ up)
        if np.linalg.norm(horiz) < 1e-9 * radius:
            horiz = np.cross(up, camera.rotation[0])  # straight above: use the image's right axis
        ref = normalize(horiz)
        pitch = math.asin(float(np.clip((d @ up) / radius, -1, 1)))
        return cls(center, up, ref), radius, pitch

    def position(self, radius: float, yaw: float, pitch: float) -> np.ndarray:
        """World position ``[3]`` at ``radius``, ``yaw`` and ``pitch`` (radians)."""
        side = np.cross(self.up, self.ref)
        horiz = math.cos(yaw) * self.ref + math.sin(yaw) * side
        return self.center + radius * (math.cos(pitch) * horiz + math.sin(pitch) * self.up)


def orbit_camera(
    frame: OrbitFrame,
    radius: float,
    yaw: float,
    pitch: float,
    *,
    width: int = 512,
    height: int = 512,
    fov_y_deg: float = 50.0,
) -> Camera:
    """A camera on the orbit sphere looking at the frame's centre, image-up along ``frame.up``."""
    return look_at(frame.position(radius, yaw, pitch), frame.center, frame.up, width=width, height=height, fov_y_deg=fov_y_deg)
