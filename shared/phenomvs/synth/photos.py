"""Photo captures of a digital twin: camera rings like the paper's, ray-cast JPEGs with EXIF, true poses and mesh.

:func:`render_capture` photographs a :class:`~phenomvs.synth.twin.Twin` from
one or more rings of cameras (the 3DPhenoMVS capture: about 100 photos at two
heights, each camera looking at the plant) and writes, into ``out_dir``::

    images/ring0_000.jpg ...            one ring; two rings: images/upper/..., images/lower/... (one group a ring)
    masks/<image name>.png              255 where the plant (any organ) covers the pixel (COLMAP's mask naming)
    cameras.json                        intrinsics and true poses of every photo (COLMAP's conventions)
    markers.json                        the ArUco markers on the floor: dictionary, side, world corners
    mesh.ply                            the true mesh (plant, soil and pot; ``label`` per face), world frame
    truth.json                          the twin's true traits

World frame: the twin's model (gravity) frame: metres, z up, soil surface
(the ground of TRAITS.md) at z = 0. The pot (or slab) stands on a floor at
``z = floor_z`` (its bottom, < 0; in ``cameras.json`` and, as ``plane_z``, in
``markers.json``), and the printed markers lie on that floor. Cameras follow
COLMAP: ``X_cam = R @ X_world + t`` with x right, y down, z forward; pixel
centres at (column + 0.5, row + 0.5); an ideal pinhole (no distortion).
``cameras.json`` also lists, per photo, the markers it sees whole
(``markers_visible``, ground truth for detection).

The camera is a consumer camera with a 4:3 sensor: ``focal_35mm`` is the EXIF
``FocalLengthIn35mmFilm``, and ``fx = fy = focal_35mm / 35 * max(width, height)``
(the rule COLMAP uses to read that tag, so its prior is exact); 28 mm gives a
64 degree horizontal field of view.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from PIL import Image, TiffImagePlugin

from phenomvs.cloud.io import write_mesh
from phenomvs.errors import PhenoMVSError
from phenomvs.labels import Organ
from phenomvs.markers import marker_count
from phenomvs.synth.render_scene import MarkerLayout, PhotoScene, layout_markers

#: Smallest image side accepted, pixels.
MIN_SIDE = 160
#: Rays cast per batch (bounds memory: about 100 bytes a ray while shading).
RAY_BATCH = 600_000

EXIF_MAKE, EXIF_MODEL, EXIF_IFD, EXIF_ORIENTATION = 0x010F, 0x0110, 0x8769, 0x0112
EXIF_FOCAL_LENGTH, EXIF_FOCAL_35MM = 0x920A, 0xA405
EXIF_WIDTH, EXIF_HEIGHT = 0xA002, 0xA003
EXIF_PLANE_X_RES, EXIF_PLANE_Y_RES, EXIF_PLANE_UNIT = 0xA20E, 0xA20F, 0xA210


@dataclass(frozen=True)
class CaptureSpec:
    """What to photograph and how.

    Attributes
    ----------
    n_photos : photos in all, split evenly over the rings
    width : image width, pixels (landscape); the height follows ``aspect``
    aspect : (w, h) of the sensor, 4:3 like most compact and phone cameras
    rings : camera rings as ``(radius, height)`` or ``(radius, height, target_height)``
        tuples, m: the horizontal distance of the camera centres from the
        plant's vertical axis, their height above the soil (z), and the height
        of the point on the axis they look at (default: the plant's middle).
        ``None``: ``ring_count`` rings framed automatically on the plant
    ring_count : rings when ``rings`` is None (1 or 2; two: lower and upper, like the paper's tall plants)
    focal_35mm : EXIF 35 mm-equivalent focal length, mm (integer, as the tag is)
    sensor_width_mm : physical sensor width written to EXIF (sets ``FocalLength``), mm
    make, model : EXIF camera make and model
    supersample : rays per pixel side along edges (2: 2 x 2 anti-aliasing; 1: none)
    marker_ids : ids of the ArUco markers (``DICT_4X4_50``) on the floor, at least 4 unless empty
    marker_size : side of each marker's black square, m
    marker_radius : distance of the marker centres from the plant axis, m (None: just outside the pot)
    jitter : scale of the hand-held wobble of the camera poses (0: exact rings)
    exposure_jitter : relative spread of the exposure from photo to photo
    noise : sensor noise, standard deviation in 8-bit grey levels
    jpeg_quality : JPEG quality, 1-100
    masks : also write the plant masks
    seed : random stream of poses, exposure and noise (None: the twin's seed)
    """

    n_photos: int = 100
    width: int = 1600
    aspect: tuple[int, int] = (4, 3)
    rings: tuple[tuple[float, ...], ...] | None = None
    ring_count: int = 2
    focal_35mm: int = 28
    sensor_width_mm: float = 6.4
    make: str = "PhenoMVS"
    model: str = "Twin camera 28"
    supersample: int = 2
    marker_ids: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 7)
    marker_size: float = 0.04
    marker_radius: float | None = None
    jitter: float = 1.0
    exposure_jitter: float = 0.05
    noise: float = 0.8
    jpeg_quality: int = 92
    masks: bool = True
    seed: int | None = None

    @property
    def height(self) -> int:
        """Image height, pixels."""
        return int(round(self.width * self.aspect[1] / self.aspect[0]))

    @property
    def focal_px(self) -> float:
        """fx = fy, pixels."""
        return self.focal_35mm / 35.0 * max(self.width, self.height)

    def validate(self) -> None:
        """Raise :class:`PhenoMVSError` on a spec that cannot be rendered."""
        if int(self.n_photos) < 1:
            raise PhenoMVSError(f"a capture needs at least one photo, got n_photos={self.n_photos}")
        if len(self.aspect) != 2 or min(self.aspect) <= 0:
            raise PhenoMVSError(f"aspect must be two positive numbers (w, h), got {self.aspect}")
        if min(self.width, self.height) < MIN_SIDE:
            raise PhenoMVSError(f"photos of {self.width} x {self.height} px are too small to reconstruct; "
                                f"use at least {MIN_SIDE} px a side")
        if self.width > 8000:
            raise PhenoMVSError(f"width {self.width} px is more than this renderer handles (8000)")
        if not 8 <= int(self.focal_35mm) <= 200:
            raise PhenoMVSError(f"focal_35mm must be 8 to 200 mm, got {self.focal_35mm}")
        if self.sensor_width_mm <= 0:
            raise PhenoMVSError("sensor_width_mm must be positive")
        if not 1 <= int(self.supersample) <= 4:
            raise PhenoMVSError(f"supersample must be 1 to 4, got {self.supersample}")
        if self.rings is None:
            if self.ring_count not in (1, 2):
                raise PhenoMVSError(f"ring_count must be 1 or 2 when rings are framed automatically, "
                                    f"got {self.ring_count}")
        else:
            if len(self.rings) == 0:
                raise PhenoMVSError("rings is empty: give at least one (radius, height) or None")
            for ring in self.rings:
                if len(ring) not in (2, 3) or float(ring[0]) <= 0:
                    raise PhenoMVSError(f"a ring is (radius > 0, height[, target_height]) in metres, got {ring}")
        if int(self.n_photos) < self.ring_total():
            raise PhenoMVSError(f"{self.n_photos} photos cannot fill {self.ring_total()} rings")
        ids = list(self.marker_ids)
        if ids:
            if len(ids) < 4:
                raise PhenoMVSError(f"give at least 4 markers (or none), got {len(ids)}")
            if len(set(ids)) != len(ids) or not all(0 <= i < marker_count() for i in ids):
                raise PhenoMVSError(f"marker ids must be distinct ids 0 to {marker_count() - 1}, got {ids}")
            if not 0.005 <= self.marker_size <= 0.5:
                raise PhenoMVSError(f"marker_size is metres, 0.005 to 0.5; got {self.marker_size}")
        if not 1 <= int(self.jpeg_quality) <= 100:
            raise PhenoMVSError(f"jpeg_quality must be 1 to 100, got {self.jpeg_quality}")
        if self.jitter < 0 or self.exposure_jitter < 0 or self.noise < 0:
            raise PhenoMVSError("jitter, exposure_jitter and noise cannot be negative")

    def ring_total(self) -> int:
        return self.ring_count if self.rings is None else len(self.rings)


@dataclass(frozen=True)
class CameraView:
    """One photo's camera: pinhole intrinsics (pixels) and the world-to-camera pose (COLMAP's convention).

    Attributes
    ----------
    name : image name relative to ``images/`` (COLMAP's image name), e.g. ``upper/ring0_003.jpg``
    group : the ring's image group (``""`` for a single ring, else ``upper``/``lower`` or ``ring<k>``)
    width, height : pixels
    fx, fy, cx, cy : focal lengths and principal point, pixels (pixel centres at +0.5)
    R : (3, 3) world-to-camera rotation
    t : (3,) world-to-camera translation, m
    markers_visible : ids of the floor markers wholly in view and unoccluded in this photo (ground truth)
    """

    name: str
    group: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    R: np.ndarray
    t: np.ndarray
    markers_visible: tuple[int, ...] = ()

    @property
    def centre(self) -> np.ndarray:
        """(3,) camera centre in the world, m."""
        return -self.R.T @ self.t

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel positions (N, 2) (COLMAP convention) and depths (N,) m of world points (N, 3)."""
        camera = np.asarray(points, dtype=np.float64) @ self.R.T + self.t
        depth = camera[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            pixels = np.column_stack([self.fx * camera[:, 0] / depth + self.cx, self.fy * camera[:, 1] / depth + self.cy])
        return pixels, depth

    def in_frame(self, points: np.ndarray, margin: float = 1.0) -> np.ndarray:
        """(N,) bool: world points in front of the camera that project at least ``margin`` px inside the image."""
        pixels, depth = self.project(points)
        return ((depth > 0) & (pixels[:, 0] >= margin) & (pixels[:, 0] <= self.width - margin)
                & (pixels[:, 1] >= margin) & (pixels[:, 1] <= self.height - margin))

    def to_json(self) -> dict:
        return {"name": self.name, "path": f"images/{self.name}", "mask": f"masks/{self.name}.png",
                "group": self.group, "width": self.width, "height": self.height, "model": "PINHOLE",
                "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "R": self.R.tolist(), "t": self.t.tolist(), "centre": self.centre.tolist(),
                "markers_visible": list(self.markers_visible)}

    @classmethod
    def from_json(cls, item: dict) -> "CameraView":
        return cls(name=item["name"], group=item["group"], width=int(item["width"]), height=int(item["height"]),
                   fx=float(item["fx"]), fy=float(item["fy"]), cx=float(item["cx"]), cy=float(item["cy"]),
                   R=np.asarray(item["R"], dtype=np.float64), t=np.asarray(item["t"], dtype=np.float64),
                   markers_visible=tuple(int(i) for i in item.get("markers_visible", ())))


@dataclass(frozen=True)
class Capture:
    """What :func:`render_capture` wrote: paths and the cameras."""

    out_dir: Path
    images_dir: Path
    masks_dir: Path | None
    cameras_path: Path
    markers_path: Path
    mesh_path: Path
    truth_path: Path
    cameras: list[CameraView] = field(default_factory=list)
    markers: MarkerLayout | None = None
    floor_z: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)  #: seconds: scene, render (rays and shading), encode, write

    def image_path(self, camera: CameraView) -> Path:
        return self.images_dir / camera.name


def look_at(centre: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """World-to-camera rotation (3, 3) of a camera at ``centre`` looking at ``target``, world z up, ``roll`` rad."""
    forward = np.asarray(target, dtype=np.float64) - np.asarray(centre, dtype=np.float64)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:
        raise PhenoMVSError("a camera looks straight up or down: give its ring a horizontal offset")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c, s = math.cos(roll), math.sin(roll)
    right, down = c * right + s * down, -s * right + c * down
    return np.vstack([right, down, forward])


def plant_extent(twin_mesh) -> tuple[np.ndarray, float, float]:
    """The plant's axis (2,) (centre of its xy box), the mesh's reach from that axis (pot included) and the plant's top, m."""
    labels = twin_mesh.face_fields.get("label")
    faces = twin_mesh.triangles if labels is None else twin_mesh.triangles[labels != Organ.BACKGROUND]
    points = twin_mesh.vertices[np.unique(faces)] if len(faces) else twin_mesh.vertices
    axis = 0.5 * (points[:, :2].min(axis=0) + points[:, :2].max(axis=0))
    reach = float(np.linalg.norm(twin_mesh.vertices[:, :2] - axis, axis=1).max())
    return axis, reach, float(points[:, 2].max())


def _fits(points: np.ndarray, centre: np.ndarray, target: np.ndarray, spec: CaptureSpec, margin: float) -> bool:
    """Whether all points (N, 3) project inside the frame, ``margin`` (fraction of the half-sides) from its edges."""
    R = look_at(centre, target)
    camera = (points - centre) @ R.T
    if (camera[:, 2] <= 0.05).any():
        return False
    limit_x = (1.0 - margin) * 0.5 * spec.width / spec.focal_px
    limit_y = (1.0 - margin) * 0.5 * spec.height / spec.focal_px
    return bool((np.abs(camera[:, 0] / camera[:, 2]) <= limit_x).all()
                and (np.abs(camera[:, 1] / camera[:, 2]) <= limit_y).all())


def auto_rings(twin_mesh, floor_z: float, spec: CaptureSpec, marker_radius: float | None = None,
               margin: float = 0.04) -> list[tuple[float, float, float]]:
    """Rings (radius, height, target height) as close to the plant as keeps what they must see in every photo.

    One ring looks down 20 degrees and must see the whole plant and the
    markers on the floor. Two rings (like the paper's tall plants) split the
    work: the lower one looks down 10 degrees at the markers and the lower 60 %
    of the plant, the upper one looks down 35 degrees at the upper 60 %, so the
    rings overlap by a fifth of the plant's height. For each ring the camera
    distance is the smallest (found by bisection) at which those points fall
    inside the frame, ``margin`` from its edges, from every direction around.
    """
    axis, _, top = plant_extent(twin_mesh)
    labels = twin_mesh.face_fields.get("label")
    faces = twin_mesh.triangles if labels is None else twin_mesh.triangles[labels != Organ.BACKGROUND]
    plant = twin_mesh.vertices[np.unique(faces)]
    plant = plant[np.linspace(0, len(plant) - 1, min(len(plant), 3000)).astype(int)]
    support = twin_mesh.vertices[twin_mesh.vertices[:, 2] <= 1e-6]  # soil, pot wall and rim below the soil line
    support = support[np.linspace(0, len(support) - 1, min(len(support), 500)).astype(int)]
    around = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
    markers = np.empty((0, 3))
    if marker_radius is not None:
        markers = np.column_stack([marker_radius * np.cos(around), marker_radius * np.sin(around),
                                   np.full(len(around), floor_z)])
    height = max(top, 1e-3)
    if spec.ring_count == 1:
        views = [(np.vstack([plant, support, markers]), 20.0)]
    else:
        views = [(np.vstack([plant[plant[:, 2] <= 0.6 * height], support, markers]), 10.0),
                 (plant[plant[:, 2] >= 0.4 * height], 35.0)]
    rings = []
    for points, elevation in views:
        target_z = 0.5 * (points[:, 2].min() + points[:, 2].max())
        target = np.array([axis[0], axis[1], target_z])
        e = math.radians(elevation)
        low, high = 0.05, 20.0
        for _ in range(40):
            distance = 0.5 * (low + high)
            fits = all(_fits(points, target + distance * np.array([math.cos(e) * math.cos(a),
                                                                   math.cos(e) * math.sin(a), math.sin(e)]),
                             target, spec, margin) for a in around)
            low, high = (low, distance) if fits else (distance, high)
        rings.append((high * math.cos(e), target_z + high * math.sin(e), target_z))
    return rings


def group_names(count: int, heights: list[float]) -> list[str]:
    """Image group of each ring: none for one ring, ``upper``/``lower`` for two, ``ring<k>`` beyond."""
    if count == 1:
        return [""]
    if count == 2:
        return ["upper", "lower"] if heights[0] > heights[1] else ["lower", "upper"]
    return [f"ring{k}" for k in range(count)]


def plan_cameras(twin_mesh, floor_z: float, spec: CaptureSpec, rng: np.random.Generator,
                 marker_radius: float | None = None) -> list[CameraView]:
    """The capture's cameras, ring after ring, each ring going once round the plant with a little hand-held wobble.

    ``marker_radius`` (m) is where the markers lie, for the automatic framing (None: no markers).
    """
    axis, _, top = plant_extent(twin_mesh)
    if spec.rings is None:
        rings = auto_rings(twin_mesh, floor_z, spec, marker_radius)
    else:
        rings = [(float(r[0]), float(r[1]), float(r[2]) if len(r) == 3 else 0.5 * top) for r in spec.rings]
    counts = np.full(len(rings), spec.n_photos // len(rings))
    counts[: spec.n_photos % len(rings)] += 1
    groups = group_names(len(rings), [ring[1] for ring in rings])
    width, height, f = spec.width, spec.height, spec.focal_px
    cameras = []
    for k, ((radius, z, target_z), count, group) in enumerate(zip(rings, counts, groups)):
        step = 2.0 * math.pi / count
        start = rng.uniform(0.0, 2.0 * math.pi)
        for i in range(count):
            w = spec.jitter
            azimuth = start + i * step + (0.5 * step if k % 2 else 0.0) + w * rng.uniform(-0.12, 0.12) * step
            r = radius * (1.0 + w * rng.uniform(-0.03, 0.03))
            centre = np.array([axis[0] + r * math.cos(azimuth), axis[1] + r * math.sin(azimuth),
                               z + w * rng.uniform(-0.02, 0.02)])
            target = np.array([axis[0], axis[1], target_z]) + w * rng.uniform(-0.015, 0.015, 3)
            R = look_at(centre, target, roll=w * math.radians(rng.uniform(-2.0, 2.0)))
            name = f"ring{k}_{i:03d}.jpg"
            cameras.append(CameraView(name=f"{group}/{name}" if group else name, group=group, width=width,
                                      height=height, fx=f, fy=f, cx=0.5 * width, cy=0.5 * height,
                                      R=R, t=-R @ centre))
    return cameras


def _directions(camera: CameraView, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """World ray directions (N, 3) float32 through pixel positions u, v (COLMAP convention), camera-frame z = 1."""
    local = np.empty((len(u), 3), dtype=np.float32)
    local[:, 0] = (u - camera.cx) / camera.fx
    local[:, 1] = (v - camera.cy) / camera.fy
    local[:, 2] = 1.0
    r = camera.R.astype(np.float32)
    # R^T d for each row, column by column (numpy's matmul is slow for 3-wide rows).
    return np.column_stack([local[:, 0] * r[0, k] + local[:, 1] * r[1, k] + local[:, 2] * r[2, k] for k in range(3)])


def edge_pixels(surface: np.ndarray, plant: np.ndarray, depth: np.ndarray, jump: float = 0.02) -> np.ndarray:
    """Pixels (H, W) bool next to an edge: another surface, plant and not plant, or a depth jump over ``jump`` (relative).

    Both pixels of a differing pair are marked, so the edge is refined on both sides.
    """
    edge = np.zeros(surface.shape, dtype=bool)
    finite = np.where(np.isfinite(depth), depth, 1e6)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis], b[axis] = slice(1, None), slice(None, -1)
        a, b = tuple(a), tuple(b)
        differs = ((surface[a] != surface[b]) | (plant[a] != plant[b])
                   | (np.abs(finite[a] - finite[b]) > jump * np.minimum(finite[a], finite[b])))
        edge[a] |= differs
        edge[b] |= differs
    return edge


def render_view(scene: PhotoScene, camera: CameraView, supersample: int) -> tuple[np.ndarray, np.ndarray]:
    """Render one camera: radiance (H, W, 3) float32 and the plant's coverage (H, W) in [0, 1].

    One ray through each pixel centre first; then pixels along edges (a
    change of surface or of plant/not plant, or a depth jump) are cast again
    with ``supersample`` x ``supersample`` rays (subsample centres at
    (j + (k + 0.5) / S)), box-filtered. Inside surfaces the textures are band
    limited and the markers sample their own pixel footprint, so one ray is enough.
    """
    s = int(supersample)
    width, height = camera.width, camera.height
    origin = camera.centre.astype(np.float32)
    rotation = camera.R.astype(np.float32)
    footprint_per_t = 1.0 / camera.fx
    step = (rotation[0] / np.float32(camera.fx), rotation[1] / np.float32(camera.fy))
    rows, columns = np.divmod(np.arange(width * height), width)
    rgb = np.empty((width * height, 3), dtype=np.float32)
    plant = np.empty(width * height, dtype=np.float32)
    surface = np.empty(width * height, dtype=np.uint8)
    depth = np.empty(width * height, dtype=np.float32)
    for start in range(0, width * height, RAY_BATCH):
        sl = slice(start, min(width * height, start + RAY_BATCH))
        directions = _directions(camera, columns[sl] + 0.5, rows[sl] + 0.5)
        colors, labels, surfaces, t = scene.shade(origin, directions, step, footprint_per_t)
        rgb[sl], plant[sl], surface[sl], depth[sl] = colors, labels > Organ.BACKGROUND, surfaces, t
    if s > 1:
        edge = np.flatnonzero(edge_pixels(surface.reshape(height, width), plant.reshape(height, width),
                                          depth.reshape(height, width)))
        offsets = (np.arange(s) + 0.5) / s
        sub_u, sub_v = (grid.ravel() for grid in np.meshgrid(offsets, offsets))
        sub_step = (step[0] / np.float32(s), step[1] / np.float32(s))
        per_batch = max(1, RAY_BATCH // (s * s))
        for start in range(0, len(edge), per_batch):
            pixels = edge[start:start + per_batch]
            u = (columns[pixels][:, None] + sub_u[None, :]).ravel()
            v = (rows[pixels][:, None] + sub_v[None, :]).ravel()
            colors, labels, _, _ = scene.shade(origin, _directions(camera, u, v), sub_step, footprint_per_t)
            rgb[pixels] = colors.reshape(len(pixels), s * s, 3).mean(axis=1)
            plant[pixels] = (labels > Organ.BACKGROUND).reshape(len(pixels), s * s).mean(axis=1)
    return rgb.reshape(height, width, 3), plant.reshape(height, width)


def exif_bytes(spec: CaptureSpec) -> bytes:
    """EXIF of every photo: make, model, focal length (mm and 35 mm-equivalent), image size, focal-plane resolution."""
    exif = Image.Exif()
    exif[EXIF_MAKE] = spec.make
    exif[EXIF_MODEL] = spec.model
    exif[EXIF_ORIENTATION] = 1
    ifd = exif.get_ifd(EXIF_IFD)
    # FocalLength (mm) x focal-plane resolution (px/mm) = fx: both readings of the EXIF give the same focal length.
    focal_mm = spec.focal_35mm / 35.0 * spec.sensor_width_mm
    ifd[EXIF_FOCAL_LENGTH] = TiffImagePlugin.IFDRational(int(round(focal_mm * 10000)), 10000)
    ifd[EXIF_FOCAL_35MM] = int(spec.focal_35mm)
    ifd[EXIF_WIDTH] = int(spec.width)
    ifd[EXIF_HEIGHT] = int(spec.height)
    px_per_cm = max(spec.width, spec.height) / (spec.sensor_width_mm / 10.0)
    ifd[EXIF_PLANE_X_RES] = TiffImagePlugin.IFDRational(int(round(px_per_cm * 1000)), 1000)
    ifd[EXIF_PLANE_Y_RES] = TiffImagePlugin.IFDRational(int(round(px_per_cm * 1000)), 1000)
    ifd[EXIF_PLANE_UNIT] = 3  # centimetres
    return exif.tobytes()


def to_8bit(radiance: np.ndarray, exposure: float, noise: float, rng: np.random.Generator) -> np.ndarray:
    """An 8-bit RGB image (H, W, 3) from radiance, times ``exposure``, with Gaussian sensor noise (grey levels)."""
    values = radiance * np.float32(255.0 * exposure)
    if noise > 0:
        values += rng.normal(0.0, noise, size=values.shape).astype(np.float32)
    return np.clip(np.rint(values), 0, 255).astype(np.uint8)


def photo_rng(seed: int, index: int) -> np.random.Generator:
    """The random stream of photo ``index`` (exposure, noise): independent of the others and of the poses."""
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 1, index]))


def render_capture(twin, out_dir: str | Path, spec: CaptureSpec = CaptureSpec(), progress=None) -> Capture:
    """Photograph ``twin`` (from :func:`phenomvs.synth.make_twin`) as ``spec`` says, writing the capture into ``out_dir``.

    Parameters
    ----------
    twin : a :class:`~phenomvs.synth.twin.Twin` (its mesh in the model frame is photographed)
    out_dir : folder to write (created; files of an earlier capture are overwritten)
    spec : the capture
    progress : optional ``callback(done, total)`` after each photo

    Returns
    -------
    :class:`Capture` with the paths written and the cameras; deterministic for
    a given twin and ``spec`` (``spec.seed`` or the twin's seed).
    """
    spec.validate()
    clock = time.perf_counter()
    timings = {"scene": 0.0, "render": 0.0, "encode": 0.0, "write": 0.0}
    out_dir = Path(out_dir)
    mesh = twin.mesh
    seed = spec.seed if spec.seed is not None else int(twin.truth.get("twin", {}).get("seed", 0))
    floor_z = float(mesh.vertices[:, 2].min())
    pose_rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0]))

    labels = mesh.face_fields.get("label")
    support = mesh.vertices[np.unique(mesh.triangles[labels == Organ.BACKGROUND])] if labels is not None else None
    support_radius = (float(np.linalg.norm(support[:, :2], axis=1).max()) if support is not None and len(support)
                      else 0.1)
    marker_radius = (spec.marker_radius if spec.marker_radius is not None
                     else support_radius + 0.9 * spec.marker_size + 0.03)
    cameras = plan_cameras(mesh, floor_z, spec, pose_rng, marker_radius if spec.marker_ids else None)
    axis, _, _ = plant_extent(mesh)
    markers = layout_markers(spec.marker_ids, spec.marker_size, marker_radius, floor_z, pose_rng)
    farthest = max(float(np.linalg.norm(c.centre[:2])) for c in cameras)
    scene = PhotoScene(mesh, markers, floor_z, backdrop_radius=max(3.0, 2.5 * farthest), salt=seed)

    images_dir = out_dir / "images"
    masks_dir = out_dir / "masks" if spec.masks else None
    exif = exif_bytes(spec)
    cameras = [replace(camera, markers_visible=tuple(scene.markers_in_view(camera.centre, camera.in_frame)))
               for camera in cameras]
    timings["scene"] = time.perf_counter() - clock
    for index, camera in enumerate(cameras):
        clock = time.perf_counter()
        radiance, coverage = render_view(scene, camera, spec.supersample)
        timings["render"] += time.perf_counter() - clock
        clock = time.perf_counter()
        rng = photo_rng(seed, index)
        exposure = 1.0 + spec.exposure_jitter * rng.uniform(-1.0, 1.0)
        path = images_dir / camera.name
        path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(to_8bit(radiance, exposure, spec.noise, rng)).save(
            path, quality=int(spec.jpeg_quality), exif=exif)
        if masks_dir is not None:
            mask_path = masks_dir / f"{camera.name}.png"
            mask_path.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(np.where(coverage >= 0.5, 255, 0).astype(np.uint8)).save(mask_path)
        timings["encode"] += time.perf_counter() - clock
        if progress is not None:
            progress(index + 1, len(cameras))

    clock = time.perf_counter()
    cameras_path = out_dir / "cameras.json"
    cameras_path.write_text(json.dumps({
        "world": "twin model frame: metres, z up, soil surface (ground) at z = 0",
        "convention": "COLMAP: X_cam = R @ X_world + t; camera x right, y down, z forward; "
                      "pixel centres at (column + 0.5, row + 0.5); PINHOLE, no distortion",
        "floor_z": floor_z,
        "plant_axis": axis.tolist(),
        "exif": {"make": spec.make, "model": spec.model, "focal_length_35mm": spec.focal_35mm,
                 "focal_length_mm": spec.focal_35mm / 35.0 * spec.sensor_width_mm,
                 "sensor_width_mm": spec.sensor_width_mm},
        "spec": _spec_json(spec, seed),
        "images": [camera.to_json() for camera in cameras],
    }, indent=1) + "\n")
    markers_path = out_dir / "markers.json"
    markers_path.write_text(json.dumps(markers.to_json(), indent=1) + "\n")
    mesh_path = write_mesh(out_dir / "mesh.ply", mesh)
    truth_path = out_dir / "truth.json"
    truth_path.write_text(json.dumps(twin.truth, indent=1) + "\n")
    timings["write"] = time.perf_counter() - clock
    return Capture(out_dir=out_dir, images_dir=images_dir, masks_dir=masks_dir, cameras_path=cameras_path,
                   markers_path=markers_path, mesh_path=mesh_path, truth_path=truth_path, cameras=cameras,
                   markers=markers, floor_z=floor_z, timings=timings)


def _spec_json(spec: CaptureSpec, seed: int) -> dict:
    data = asdict(spec)
    data["seed"] = seed
    data["height"] = spec.height
    data["focal_px"] = spec.focal_px
    return data


def read_cameras(path: str | Path) -> list[CameraView]:
    """The cameras of a ``cameras.json`` written by :func:`render_capture`."""
    try:
        data = json.loads(Path(path).read_text())
        return [CameraView.from_json(item) for item in data["images"]]
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise PhenoMVSError(f"{path}: not a capture's cameras.json ({error})") from error


def read_markers(path: str | Path) -> tuple[float, dict[int, np.ndarray]]:
    """Marker side (m) and id -> world corners (4, 3) from a ``markers.json``."""
    try:
        data = json.loads(Path(path).read_text())
        return float(data["side"]), {int(k): np.asarray(v, dtype=np.float64) for k, v in data["markers"].items()}
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise PhenoMVSError(f"{path}: not a capture's markers.json ({error})") from error
