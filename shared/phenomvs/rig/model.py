"""A calibrated camera rig: cameras with intrinsics, distortion and pose, or a turntable.

Conventions (the same everywhere in :mod:`phenomvs.rig`):

- Poses map **world to camera**: ``x_cam = R @ x_world + t`` (metres). The camera looks down its
  ``+z`` axis, ``x`` to the right of the image, ``y`` down (OpenCV / COLMAP).
- Pixels: the top-left pixel covers ``[0, 1] x [0, 1]``, so its centre is ``(0.5, 0.5)`` (COLMAP and
  Open3D). HALCON and OpenCV put that centre at ``(0, 0)``; readers convert.
- Distortion acts on normalised coordinates ``(x, y) = (X / Z, Y / Z)``; then
  ``u = fx * x_d + cx``, ``v = fy * y_d + cy``.

  ``pinhole``   no distortion.
  ``opencv``    radial-tangential ``k1, k2, p1, p2, k3`` (OpenCV's five-term model).
  ``division``  HALCON's division model with one coefficient ``k`` (dimensionless, in normalised
                coordinates): ``x_u = x_d / (1 + k r_d^2)``. HALCON's ``kappa`` (1/m^2 on the sensor)
                is ``k / focal^2``. Its inverse is closed-form (see :func:`distort`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from phenomvs.errors import PhenoMVSError

MODELS = ("pinhole", "opencv", "division")
OPENCV_TERMS = ("k1", "k2", "p1", "p2", "k3")


@dataclass(frozen=True)
class Camera:
    """One calibrated camera.

    ``rotation`` (3, 3) and ``translation`` (3,) map world to camera, in metres; ``fx, fy, cx, cy``
    in pixels (pixel-centre convention above); ``distortion`` holds the model's coefficients by name.
    ``photo`` is the file name or glob pattern of this camera's photo in a photo folder.
    """

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    rotation: np.ndarray
    translation: np.ndarray
    model: str = "pinhole"
    distortion: dict = field(default_factory=dict)
    photo: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotation", np.asarray(self.rotation, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "translation", np.asarray(self.translation, dtype=np.float64).reshape(3))
        object.__setattr__(self, "distortion", {k: float(v) for k, v in dict(self.distortion).items()})

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix in the +0.5 pixel-centre convention."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def centre(self) -> np.ndarray:
        """(3,) camera centre in world coordinates, metres."""
        return -self.rotation.T @ self.translation

    @property
    def axis(self) -> np.ndarray:
        """(3,) viewing direction (camera +z) in world coordinates."""
        return self.rotation[2].copy()

    @property
    def world_to_camera(self) -> np.ndarray:
        """(4, 4) homogeneous world-to-camera transform."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.rotation, self.translation
        return T

    @property
    def projection(self) -> np.ndarray:
        """(3, 4) pinhole projection matrix ``K [R | t]`` (ignores distortion)."""
        return self.K @ np.hstack([self.rotation, self.translation[:, None]])

    def as_pinhole(self, **changes) -> Camera:
        """The same camera without distortion (the undistorted images' camera)."""
        return replace(self, model="pinhole", distortion={}, **changes)

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points (metres) -> (N, 3) camera-frame points."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def project(self, points: np.ndarray, distorted: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) world points -> ((N, 2) pixel coordinates ``(u, v)``, (N,) depth ``z`` in metres).

        Points behind the camera get NaN pixels. With ``distorted`` the lens model is applied, so the
        pixels are those of the original photo; without it those of the undistorted pinhole image.
        """
        pc = self.to_camera(points)
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = pc[:, :2] / z[:, None]
        xy[z <= 1e-9] = np.nan
        if distorted:
            xy = distort(xy, self.model, self.distortion)
        uv = np.empty_like(xy)
        uv[:, 0] = self.fx * xy[:, 0] + self.cx
        uv[:, 1] = self.fy * xy[:, 1] + self.cy
        return uv, z

    def pixel_rays(self, uv: np.ndarray, distorted: bool = True) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) unit ray directions in world coordinates (from :attr:`centre`)."""
        uv = np.asarray(uv, dtype=np.float64)
        xy = np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy], axis=1)
        if distorted:
            xy = undistort_points(xy, self.model, self.distortion)
        rays = np.hstack([xy, np.ones((len(xy), 1))]) @ self.rotation
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)


@dataclass(frozen=True)
class Rig:
    """Cameras of a fixed rig (or a turntable expanded into one camera per photo).

    ``up`` (3,) is the world's up direction when the calibration says it (None: find it from the
    cameras or the ground, see :mod:`phenomvs.rig.pipeline`). ``source`` says where it was read from.
    """

    cameras: tuple[Camera, ...]
    up: np.ndarray | None = None
    source: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        if self.up is not None:
            object.__setattr__(self, "up", np.asarray(self.up, dtype=np.float64).reshape(3))

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self):
        return iter(self.cameras)

    def camera(self, name: str) -> Camera:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise PhenoMVSError(f"rig has no camera named {name!r} (it has {', '.join(self.names)})")

    @property
    def names(self) -> list[str]:
        return [cam.name for cam in self.cameras]

    @property
    def centres(self) -> np.ndarray:
        """(M, 3) camera centres, metres."""
        return np.array([cam.centre for cam in self.cameras])

    def subset(self, names) -> Rig:
        keep = set(names)
        return replace(self, cameras=tuple(c for c in self.cameras if c.name in keep))


@dataclass(frozen=True)
class Turntable:
    """One fixed camera and a plant turned about ``axis`` through ``centre`` (world, metres).

    ``camera`` holds the pose at angle 0; ``angles_deg`` the turntable angle of each photo
    (right-handed about ``axis``), ``photos`` their file names (or None: ``photo_000`` ...).
    """

    camera: Camera
    axis: np.ndarray
    centre: np.ndarray
    angles_deg: tuple[float, ...]
    photos: tuple[str, ...] | None = None
    up: np.ndarray | None = None

    def expand(self) -> Rig:
        """The equivalent fixed rig: one camera per photo in the plant's (turntable's) frame.

        A plant point ``p`` turned by ``theta`` sits at ``c + R_axis(theta) (p - c)``, so the photo's
        world-to-camera map is ``x_cam = R0 (c + R_theta (p - c)) + t0``.
        """
        axis = np.asarray(self.axis, dtype=np.float64).reshape(3)
        norm = np.linalg.norm(axis)
        if not norm > 0:
            raise PhenoMVSError("turntable axis must be a non-zero vector")
        axis = axis / norm
        centre = np.asarray(self.centre, dtype=np.float64).reshape(3)
        photos = self.photos or tuple(f"photo_{i:03d}" for i in range(len(self.angles_deg)))
        if len(photos) != len(self.angles_deg):
            raise PhenoMVSError(f"turntable has {len(self.angles_deg)} angles but {len(photos)} photo names")
        cams = []
        for i, (angle, photo) in enumerate(zip(self.angles_deg, photos)):
            R_theta = axis_angle(axis, np.radians(angle))
            R = self.camera.rotation @ R_theta
            t = self.camera.rotation @ (centre - R_theta @ centre) + self.camera.translation
            cams.append(replace(self.camera, name=f"{self.camera.name}_{i:03d}", rotation=R, translation=t,
                                photo=photo))
        return Rig(tuple(cams), up=self.up if self.up is not None else axis, source="turntable")


# ------------------------------------------------------------------ geometry helpers


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about the unit vector ``axis`` (Rodrigues)."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def rotation_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rotation_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rotation_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def look_at(centre, target, up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``(R, t)`` of a camera at ``centre`` looking at ``target``, image-up toward ``up``."""
    centre, target, up = (np.asarray(v, dtype=np.float64) for v in (centre, target, up))
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ centre


def check_rotation(R: np.ndarray, what: str, tol: float = 1e-4) -> None:
    """Raise when ``R`` is not a proper rotation (orthonormal, determinant +1)."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise PhenoMVSError(f"{what}: rotation must be a finite 3x3 matrix")
    err = np.abs(R @ R.T - np.eye(3)).max()
    if err > tol or np.linalg.det(R) < 0:
        raise PhenoMVSError(f"{what}: pose is not a rotation (|R R^T - I| = {err:.2g}, det = "
                            f"{np.linalg.det(R):.3f}); give an orthonormal matrix with determinant +1")


# ------------------------------------------------------------------ lens models


def check_model(model: str, distortion: dict, what: str) -> None:
    """Raise on an unknown model name or missing / unknown coefficients."""
    if model not in MODELS:
        raise PhenoMVSError(f"{what}: unknown distortion model {model!r}; use one of {', '.join(MODELS)}")
    names = set(distortion)
    allowed = {"pinhole": set(), "opencv": set(OPENCV_TERMS), "division": {"k"}}[model]
    extra = names - allowed
    if extra:
        raise PhenoMVSError(f"{what}: model {model!r} takes {sorted(allowed) or 'no coefficients'}, "
                            f"not {sorted(extra)}")
    if model == "division" and "k" not in distortion:
        raise PhenoMVSError(f"{what}: the division model needs its coefficient 'k'")
    if not all(np.isfinite(v) for v in distortion.values()):
        raise PhenoMVSError(f"{what}: distortion coefficients must be finite numbers")


def distort(xy: np.ndarray, model: str, coeffs: dict) -> np.ndarray:
    """(N, 2) undistorted normalised coordinates -> distorted ones.

    Division model, exactly: from ``r_u = r_d / (1 + k r_d^2)``,
    ``r_d = 2 r_u / (1 + sqrt(1 - 4 k r_u^2))`` (NaN where ``1 - 4 k r_u^2 < 0``: the ray is outside
    the lens's image).
    """
    xy = np.asarray(xy, dtype=np.float64)
    if model == "pinhole":
        return xy.copy()
    if model == "division":
        k = coeffs["k"]
        r2 = np.sum(xy * xy, axis=1)
        with np.errstate(invalid="ignore"):
            scale = 2.0 / (1.0 + np.sqrt(1.0 - 4.0 * k * r2))
        return xy * scale[:, None]
    if model == "opencv":
        k1, k2, p1, p2, k3 = (coeffs.get(n, 0.0) for n in OPENCV_TERMS)
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=1)
    raise PhenoMVSError(f"unknown distortion model {model!r}; use one of {', '.join(MODELS)}")


def undistort_points(xy: np.ndarray, model: str, coeffs: dict, iterations: int = 20) -> np.ndarray:
    """(N, 2) distorted normalised coordinates -> undistorted ones.

    The division model is inverted in closed form (it is defined in this direction); OpenCV's model
    by fixed-point iteration.
    """
    xy = np.asarray(xy, dtype=np.float64)
    if model == "pinhole":
        return xy.copy()
    if model == "division":
        r2 = np.sum(xy * xy, axis=1)
        return xy / (1.0 + coeffs["k"] * r2)[:, None]
    if model == "opencv":
        k1, k2, p1, p2, k3 = (coeffs.get(n, 0.0) for n in OPENCV_TERMS)
        und = xy.copy()
        for _ in range(iterations):
            x, y = und[:, 0], und[:, 1]
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            und = np.stack([(xy[:, 0] - dx) / radial, (xy[:, 1] - dy) / radial], axis=1)
        return und
    raise PhenoMVSError(f"unknown distortion model {model!r}; use one of {', '.join(MODELS)}")
