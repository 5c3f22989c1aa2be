"""Metric scale and gravity: printed ArUco markers seen in the photos, triangulated with the recovered cameras.

The markers' known side sets the scale (metres per model unit), the plane through their corners
is the ground (shifted by ``marker_height`` when they lie on a pot or board above it), and the
spread of the measured sides is the scale residual. Fallbacks: a known distance between two marker
centres, or a scale factor from the job; without any, the result says the cloud is not metric.
Without markers the up direction comes from the camera ring (the plane of the camera centres,
with the cameras looking down), and there is no ground plane.

The result is a similarity ``world_from_model`` (4 x 4, scale included) to the gravity frame:
metres, z up, ground at z = 0, origin under the point the cameras look at.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from phenomvs.errors import PhenoMVSError


@dataclass
class ScaleResult:
    """``world_from_model`` (4, 4) similarity; ``scale`` metres per model unit (None: not metric);
    ``source``: ``markers``, ``marker_distance``, ``scale_factor`` or ``none``; ``residual``:
    relative RMS of the measured marker sides about the known side (1, e.g. 0.004 = 0.4 %);
    ``gravity``: ``markers``, ``camera_ring`` or ``none``; ``markers``: per id, views and centre (m)."""

    world_from_model: np.ndarray
    scale: float | None
    source: str
    residual: float | None
    gravity: str
    ground: bool
    markers: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def metric(self) -> bool:
        return self.scale is not None

    def as_dict(self) -> dict:
        return {"world_from_model": self.world_from_model.tolist(), "scale": self.scale, "metric": self.metric,
                "source": self.source, "residual": self.residual, "gravity": self.gravity, "ground": self.ground,
                "markers": self.markers, "notes": self.notes}


# ----------------------------------------------------------------------------- detection


def detect_in_image(image: np.ndarray, dictionary: str = "DICT_4X4_50") -> dict[int, np.ndarray]:
    """ArUco markers in a BGR or grey image: ``{id: (4, 2) corners}`` in COLMAP's pixel convention.

    Uses :func:`phenomvs.markers.detect_markers` where that module exists; otherwise OpenCV's
    detector with subpixel corners, shifted by +0.5 px (OpenCV puts pixel centres at integers).
    """
    try:
        from phenomvs.markers import detect_markers
    except ImportError:
        detect_markers = None
    if detect_markers is not None:
        return {int(k): np.asarray(v, dtype=np.float64).reshape(4, 2) for k, v in detect_markers(image).items()}
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)), params)
    corners, ids, _ = detector.detectMarkers(gray)
    if ids is None:
        return {}
    return {int(i): c.reshape(4, 2).astype(np.float64) + 0.5 for i, c in zip(ids.ravel(), corners)}


def detect_all(reconstruction, image_dir: Path, dictionary: str = "DICT_4X4_50") -> dict[str, dict[int, np.ndarray]]:
    """Markers in every registered image of the model, by image name."""
    found = {}
    for image_id in reconstruction.reg_image_ids():
        name = reconstruction.image(image_id).name
        image = cv2.imread(str(Path(image_dir) / name), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
        if image is not None:
            markers = detect_in_image(image, dictionary)
            if markers:
                found[name] = markers
    return found


# ----------------------------------------------------------------------------- triangulation


def triangulate_rays(centres: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """The point nearest (least squares) to M rays: ``centres`` and unit ``directions`` (M, 3)."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c, d in zip(centres, directions):
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c
    return np.linalg.solve(A, b)


def triangulate_corners(reconstruction, detections: dict[str, dict[int, np.ndarray]],
                        max_error_px: float = 3.0) -> dict[int, tuple[np.ndarray, int]]:
    """Each marker's 4 corners in the model frame from every image that saw it: ``{id: ((4, 3), views)}``.

    Views whose reprojection is over ``max_error_px`` from the detection are dropped once and the
    corner re-solved; markers seen by fewer than 2 images are left out.
    """
    by_name = {reconstruction.image(i).name: reconstruction.image(i) for i in reconstruction.reg_image_ids()}
    views: dict[int, list] = {}
    for name, markers in detections.items():
        image = by_name.get(name)
        if image is None:
            continue
        for marker_id, corners in markers.items():
            views.setdefault(marker_id, []).append((image, corners))
    out = {}
    for marker_id, seen in views.items():
        if len(seen) < 2:
            continue
        corners3d = []
        for k in range(4):
            obs = [(image, corners[k]) for image, corners in seen]
            point = _triangulate_observations(reconstruction, obs)
            errors = np.array([_reprojection_error(reconstruction, image, point, uv) for image, uv in obs])
            good = [o for o, e in zip(obs, errors) if e <= max_error_px]
            if len(good) < 2:
                break
            if len(good) < len(obs):
                point = _triangulate_observations(reconstruction, good)
            corners3d.append(point)
        if len(corners3d) == 4:
            out[marker_id] = (np.array(corners3d), len(seen))
    return out


def _triangulate_observations(reconstruction, observations) -> np.ndarray:
    centres, directions = [], []
    for image, uv in observations:
        camera = reconstruction.camera(image.camera_id)
        ray = np.append(np.asarray(camera.cam_from_img(np.asarray(uv, dtype=np.float64)), dtype=float), 1.0)
        pose = image.cam_from_world()
        R = pose.rotation.matrix()
        d = R.T @ (ray / np.linalg.norm(ray))
        centres.append(-R.T @ np.asarray(pose.translation))
        directions.append(d)
    return triangulate_rays(np.array(centres), np.array(directions))


def _reprojection_error(reconstruction, image, point: np.ndarray, uv: np.ndarray) -> float:
    camera = reconstruction.camera(image.camera_id)
    pose = image.cam_from_world()
    p_cam = pose.rotation.matrix() @ point + np.asarray(pose.translation)
    if p_cam[2] <= 0:
        return float("inf")
    projected = np.asarray(camera.img_from_cam(p_cam), dtype=float).reshape(-1)[:2]
    return float(np.linalg.norm(projected - uv))


# ----------------------------------------------------------------------------- scale and frame


def scale_from_sides(corners: dict[int, tuple[np.ndarray, int]], side: float) -> tuple[float, float]:
    """(metres per model unit, relative RMS residual of the sides) from markers of known ``side`` (m)."""
    sides = np.concatenate([np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1) for c, _ in corners.values()])
    scale = side / float(np.median(sides))
    residual = float(np.sqrt(np.mean((sides * scale / side - 1.0) ** 2)))
    return scale, residual


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(centroid (3,), unit normal (3,), RMS distance) of the least-squares plane through (N, 3) points."""
    centroid = points.mean(axis=0)
    _, s, vt = np.linalg.svd(points - centroid, full_matrices=False)
    return centroid, vt[-1], float(s[-1] / np.sqrt(len(points)))


def look_at_point(centres: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """The point nearest to all optical axes (what a ring of cameras looks at), (3,)."""
    return triangulate_rays(centres, axes / np.linalg.norm(axes, axis=1, keepdims=True))


def gravity_frame(up: np.ndarray, origin: np.ndarray, scale: float, reference_x: np.ndarray) -> np.ndarray:
    """4 x 4 similarity: ``scale`` x rotation taking ``up`` to +z, with ``origin`` (model frame) to 0."""
    z = up / np.linalg.norm(up)
    x = reference_x - z * (reference_x @ z)
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0, 0]) - z * z[0]
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    T = np.eye(4)
    T[:3, :3] = scale * R
    T[:3, 3] = -scale * R @ origin
    return T


def camera_centres_axes(reconstruction) -> tuple[np.ndarray, np.ndarray, list[str]]:
    centres, axes, names = [], [], []
    for image_id in sorted(reconstruction.reg_image_ids()):
        image = reconstruction.image(image_id)
        R = image.cam_from_world().rotation.matrix()
        centres.append(np.asarray(image.projection_center(), dtype=float))
        axes.append(R[2])
        names.append(image.name)
    return np.array(centres), np.array(axes), names


def estimate_frame(reconstruction, image_dir: Path, marker_side: float | None = 0.04,
                   dictionary: str = "DICT_4X4_50", marker_height: float = 0.0,
                   marker_distance: tuple[int, int, float] | None = None,
                   scale_factor: float | None = None) -> ScaleResult:
    """Scale and gravity frame of a sparse model (see the module docstring for the order of sources)."""
    centres, axes, _ = camera_centres_axes(reconstruction)
    notes: list[str] = []
    detections = detect_all(reconstruction, image_dir, dictionary)
    corners = triangulate_corners(reconstruction, detections) if detections else {}
    scale, source, residual = None, "none", None
    if corners and marker_side:
        scale, residual = scale_from_sides(corners, marker_side)
        source = "markers"
    elif marker_distance is not None:
        a, b, distance = int(marker_distance[0]), int(marker_distance[1]), float(marker_distance[2])
        if a in corners and b in corners:
            measured = np.linalg.norm(corners[a][0].mean(axis=0) - corners[b][0].mean(axis=0))
            scale, source = distance / measured, "marker_distance"
        else:
            notes.append(f"marker_distance: markers {a} and {b} were not both found in two or more photos")
    if scale is None and scale_factor is not None:
        scale, source = float(scale_factor), "scale_factor"
    if scale is None:
        notes.append("not metric: no markers of known size, marker distance or scale factor")
    target = look_at_point(centres, axes) if len(centres) >= 2 else centres.mean(axis=0)
    ground = False
    if corners:
        points = np.concatenate([c for c, _ in corners.values()])
        _, normal, rms = fit_plane(points)
        # Markers lie on the floor below the cameras; with one marker the plane is its own.
        if normal @ (centres.mean(axis=0) - points.mean(axis=0)) < 0:
            normal = -normal
        up, gravity, ground = normal, "markers", True
        plane_point = points.mean(axis=0)
        origin = target - normal * ((target - plane_point) @ normal)
        if scale is not None:
            origin = origin - normal * (marker_height / scale)
        spread = np.ptp(points, axis=0).max()
        if spread > 0 and rms / spread > 0.02:
            notes.append(f"marker corners are not coplanar (RMS {rms / spread:.1%} of their spread): "
                         "markers on different levels tilt the ground plane")
    else:
        up, gravity, origin = _up_from_ring(centres, axes), "camera_ring", target
        if up is None:
            up, gravity = np.array([0.0, 0.0, 1.0]), "none"
            notes.append("no gravity: no markers found and the cameras are not on a ring")
    T = gravity_frame(up, origin, 1.0 if scale is None else scale, np.array([1.0, 0.0, 0.0]))
    marker_info = {str(k): {"views": v, "centre": (T[:3, :3] @ c.mean(axis=0) + T[:3, 3]).tolist()}
                   for k, (c, v) in sorted(corners.items())}
    return ScaleResult(T, scale, source, residual, gravity, ground, marker_info, notes)


def _up_from_ring(centres: np.ndarray, axes: np.ndarray) -> np.ndarray | None:
    """Normal of the plane of the camera centres, towards the side the cameras look down from."""
    if len(centres) < 4:
        return None
    _, normal, _ = fit_plane(centres)
    spread = np.linalg.svd(centres - centres.mean(axis=0), compute_uv=False)
    if spread[1] < 0.2 * spread[0]:  # a line of cameras fixes no plane
        return None
    if normal @ axes.mean(axis=0) > 0:
        normal = -normal
    return normal


def apply_frame(reconstruction, world_from_model: np.ndarray) -> None:
    """Move a pycolmap model in place by the similarity ``world_from_model`` (4 x 4)."""
    import pycolmap

    M = np.asarray(world_from_model, dtype=np.float64)
    s = float(np.cbrt(np.linalg.det(M[:3, :3])))
    if not s > 0:
        raise PhenoMVSError("the scale transform is degenerate (non-positive scale)")
    rotation = pycolmap.Rotation3d(M[:3, :3] / s)
    reconstruction.transform(pycolmap.Sim3d(s, rotation, M[:3, 3].reshape(3, 1)))
