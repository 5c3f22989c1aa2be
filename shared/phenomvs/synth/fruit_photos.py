"""Photo captures of a twin fruit: a picked tomato on a textured table, photographed in the paper's two poses.

:func:`render_fruit_photos` places a twin fruit (:func:`phenomvs.synth.fruit.make_fruit_twin`, or
any :class:`~phenomvs.synth.fruit.FruitParams`) on the photo renderer's wooden table with printed
ArUco markers round it, once pedicle up (pose ``A``) and once pedicle to the front (pose ``B``),
and photographs each pose from two rings of cameras looking down at it
(:func:`phenomvs.synth.photos.render_capture` does the ray casting). It writes, into ``out``::

    A/*.jpg, B/*.jpg          one folder (image group) a pose, in the order the fruit stage reads them
    A.cameras.json, ...       the true cameras of each pose (the renderer's cameras.json)
    A.markers.json, ...       the markers of each pose: dictionary, side (m), world corners
    truth.json                the fruit's true traits (:func:`phenomvs.synth.fruit.fruit_truth`) and the poses

so ``out`` is laid out like a fruit photo capture's uploads: one sub-folder a pose, nothing
else a folder, no point-cloud file beside the photos.

Frames: each pose's *table frame* has the table at ``z = 0`` (z up, metres) and the centre of
the fruit's footprint on the z axis; ``truth.json``'s ``poses.<name>.pose`` (4, 4) maps the fruit
frame of :mod:`phenomvs.synth.fruit` (origin mid-axis, z towards the pedicle) into it.

The renderer shades fruit faces with soft blotches and sparse pale specks only; stereo needs
more, so the fruit's vertex colours here carry the fine colour variation of a real tomato skin
(millimetre speckle, a mottle, a green calyx star round the pedicle).
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from phenomvs.cloud.mesh import TriangleMesh
from phenomvs.errors import PhenoMVSError
from phenomvs.labels import Organ
from phenomvs.synth.colors import PEDUNCLE, fruit_color, texture
from phenomvs.synth.fruit import FruitParams, calyx_mask, fruit_body_mesh, fruit_truth
from phenomvs.synth.photos import CaptureSpec, look_at, render_capture

#: The poses, in capture order: pedicle up, then pedicle to the front.
POSES = ("A", "B")
#: Green of the calyx painted round the pedicle.
CALYX_GREEN = np.array([0.30, 0.50, 0.20])


@dataclass(frozen=True)
class FruitPhotoSpec:
    """How a fruit is photographed, per pose. Lengths in metres, angles in degrees.

    Attributes
    ----------
    photos_per_pose : photos of each pose, split evenly over the rings
    width : image width, pixels (4:3 landscape)
    elevations : the rings' elevations above the table, seen from the fruit's centre (degrees);
        each ring is as close as keeps the fruit and every marker sheet in every photo
    focal_35mm : 35 mm-equivalent focal length (EXIF), mm. 50 mm (a phone's 2x lens): the fruit fills the
        same pixels as at 28 mm, from 1.8 x farther, so with less perspective; the plant-tuned dense region of
        interest (1.15 x the subject's reach + 2 % of the camera ring's radius) then keeps a band of table
        round the fruit wide enough for the fruit stage's table check (at 28 mm it does not, above ~40 mm)
    marker_ids : ArUco ids (``DICT_4X4_50``) of the markers on the table, at least 4
    marker_size : side of each marker's black square, m (20-30 mm suits a fruit: at 640 px and
        the distance a 50 mm fruit is framed from, 25 mm is 40-60 px, enough to detect)
    marker_gap : clearance between the fruit's footprint and the nearest marker sheet, m
    frame_margin : part of each half-side of the frame kept free round what must be seen
    jitter : the renderer's hand-held wobble (its absolute target wobble of 15 mm x jitter is
        large beside a fruit: keep it small)
    speckle : relative amplitude of the per-vertex brightness speckle of the skin
    max_tilt : the fruit's tilt off its nominal pose, degrees (a fruit never rests exactly upright)
    noise, jpeg_quality, supersample : passed to :class:`~phenomvs.synth.photos.CaptureSpec`
    seed : random stream of placement, cameras and skin (None: the twin's seed)
    """

    photos_per_pose: int = 20
    width: int = 640
    elevations: tuple[float, ...] = (30.0, 55.0)
    focal_35mm: int = 50
    marker_ids: tuple[int, ...] = (0, 1, 2, 3, 4, 5)
    marker_size: float = 0.025
    marker_gap: float = 0.006
    frame_margin: float = 0.08
    jitter: float = 0.3
    speckle: float = 0.18
    max_tilt: float = 3.0
    noise: float = 0.8
    jpeg_quality: int = 92
    supersample: int = 2
    seed: int | None = None

    def validate(self) -> None:
        """Raise :class:`PhenoMVSError` on a spec that cannot give a fruit capture."""
        if not self.elevations or not all(5.0 <= e <= 80.0 for e in self.elevations):
            raise PhenoMVSError(f"ring elevations are degrees, 5 to 80; got {self.elevations}")
        if self.photos_per_pose < 3 * len(self.elevations):
            raise PhenoMVSError(f"{self.photos_per_pose} photos a pose are too few for "
                                f"{len(self.elevations)} ring(s): give at least 3 a ring")
        if not 0.0 <= self.frame_margin < 0.5:
            raise PhenoMVSError(f"frame_margin is a fraction of the half-frame, 0 to 0.5; got {self.frame_margin}")


@dataclass(frozen=True)
class PosedFruit:
    """One pose of the fruit as the photo renderer takes it: ``mesh`` (table frame, labelled) and ``truth``."""

    name: str
    mesh: TriangleMesh
    truth: dict
    pose: np.ndarray  # (4, 4) fruit frame -> table frame


@dataclass(frozen=True)
class FruitPhotoCapture:
    """What :func:`render_fruit_photos` wrote: the capture folder, each pose's photo folder, the truth."""

    out_dir: Path
    pose_dirs: dict[str, Path]
    truth_path: Path
    truth: dict
    photos: dict[str, int] = field(default_factory=dict)  # photos written per pose
    timings: dict[str, float] = field(default_factory=dict)  # render seconds per pose


# -- the fruit's surface ----------------------------------------------------------------------

def skin_colors(params: FruitParams, vertices: np.ndarray, rng: np.random.Generator,
                speckle: float = 0.18) -> np.ndarray:
    """Vertex colours (V, 3) of a tomato skin over the vertices (V, 3) of :func:`fruit_body_mesh` (fruit frame, m;
    vertex 0 is the pedicle's pole).

    The ripeness colour times a mottle (about 10 mm) and an independent speckle per vertex (the
    mesh's ~1 mm spacing: interpolated across faces it is a fine, view-independent texture stereo
    can match), a little yellow-green variation in hue, and the calyx: a green star of sepals
    round the pedicle on the upper shoulder.
    """
    base = fruit_color(params.ripeness)
    mottle = 0.10 * texture(vertices, 0.010) + 0.06 * texture(vertices, 0.0037)
    grain = speckle * np.clip(rng.normal(0.0, 1.0, len(vertices)), -2.0, 2.0)
    colors = base[None, :] * (1.0 + mottle + grain)[:, None]
    tint = 0.12 * np.clip(texture(vertices * 1.7, 0.016), 0.0, 1.0)[:, None]  # yellowish patches
    colors = colors + tint * (np.array([0.85, 0.75, 0.20]) - colors)
    calyx = calyx_mask(params, vertices, vertices[0])
    colors[calyx] = CALYX_GREEN[None, :] * (1.0 + 0.5 * grain[calyx, None])
    return np.clip(colors, 0.0, 1.0).astype(np.float32)


def pedicle_mesh(params: FruitParams, body: TriangleMesh, segments: int = 16) -> TriangleMesh | None:
    """The cut stalk: a capped cylinder (fruit frame, m) rising from the top of the body, or None."""
    if params.pedicle_length <= 0:
        return None
    base = float(body.vertices[0, 2])  # the pedicle's pole (in the dip, below the shoulders)
    ends = (base - 0.001, base + params.pedicle_length)  # sunk 1 mm into the skin: no gap at the dip
    angle = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = params.pedicle_radius * np.column_stack([np.cos(angle), np.sin(angle)])
    vertices = np.vstack([np.column_stack([ring, np.full(segments, z)]) for z in ends] + [[[0.0, 0.0, ends[1]]]])
    j = np.arange(segments)
    k = (j + 1) % segments
    cap = 2 * segments
    triangles = np.vstack([np.column_stack([j, k, j + segments]), np.column_stack([k, k + segments, j + segments]),
                           np.column_stack([j + segments, k + segments, np.full(segments, cap)])])
    green = np.tile(np.asarray(PEDUNCLE, dtype=np.float32), (len(vertices), 1))
    return TriangleMesh(vertices=vertices, triangles=triangles, vertex_colors=green)


def fruit_scene_mesh(params: FruitParams, rng: np.random.Generator, speckle: float = 0.18) -> TriangleMesh:
    """The fruit in its own frame as the renderer draws it: textured body (``label`` FRUIT) and pedicle (PEDUNCLE)."""
    body = fruit_body_mesh(params)
    body = TriangleMesh(vertices=body.vertices, triangles=body.triangles,
                        vertex_colors=skin_colors(params, body.vertices, rng, speckle),
                        face_fields={"label": np.full(len(body.triangles), int(Organ.FRUIT), dtype=np.int32)})
    stalk = pedicle_mesh(params, body)
    if stalk is None:
        return body
    return TriangleMesh(
        vertices=np.vstack([body.vertices, stalk.vertices]),
        triangles=np.vstack([body.triangles, stalk.triangles + len(body.vertices)]),
        vertex_colors=np.vstack([body.vertex_colors, stalk.vertex_colors]).astype(np.float32),
        face_fields={"label": np.concatenate([body.face_fields["label"],
                                              np.full(len(stalk.triangles), int(Organ.PEDUNCLE), np.int32)])})


# -- the poses --------------------------------------------------------------------------------

def pose_rotation(pose: str, rng: np.random.Generator, max_tilt: float = 3.0) -> np.ndarray:
    """(3, 3) fruit frame -> table frame rotation of pose ``A`` (axis up) or ``B`` (axis along the table).

    Both are spun about the vertical at random and tilted up to ``max_tilt`` degrees; B is also
    rolled about the fruit's own axis, as a fruit laid on its side rests on whichever flank.
    """
    if pose not in POSES:
        raise PhenoMVSError(f"pose must be 'A' (pedicle up) or 'B' (pedicle to the front), got {pose!r}")
    angle = rng.uniform(0.0, 2.0 * np.pi)
    horizontal = np.array([np.cos(angle), np.sin(angle), 0.0])
    tilt = Rotation.from_rotvec(horizontal * np.radians(rng.uniform(0.0, max_tilt))).as_matrix()
    spin = Rotation.from_euler("z", rng.uniform(0.0, 2.0 * np.pi)).as_matrix()
    if pose == "A":
        return spin @ tilt
    roll = Rotation.from_euler("z", rng.uniform(0.0, 2.0 * np.pi)).as_matrix()
    return spin @ tilt @ Rotation.from_euler("x", 90.0, degrees=True).as_matrix() @ roll


def place_on_table(mesh: TriangleMesh, rotation: np.ndarray) -> tuple[TriangleMesh, np.ndarray]:
    """The mesh turned by ``rotation`` (3, 3) and moved so its lowest vertex touches ``z = 0`` with its
    footprint's box centred on the z axis (the renderer's camera axis and the markers' centre).

    Returns the placed mesh and the (4, 4) transform applied.
    """
    turned = mesh.vertices @ rotation.T
    low, high = turned.min(axis=0), turned.max(axis=0)
    shift = np.array([-0.5 * (low[0] + high[0]), -0.5 * (low[1] + high[1]), -low[2]])
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = shift
    placed = TriangleMesh(vertices=turned + shift, triangles=mesh.triangles, vertex_colors=mesh.vertex_colors,
                          face_fields=dict(mesh.face_fields))
    return placed, transform


# -- the cameras and markers ------------------------------------------------------------------

def marker_radius(mesh: TriangleMesh, spec: FruitPhotoSpec) -> float:
    """Distance (m) of the marker centres from the fruit's axis: clear of its footprint and of each other.

    A sheet is the black square and a third of its side of white paper each side (1.67 sides
    square, turned at random): its centre must be a half-diagonal beyond the footprint's reach, and
    the sheets round the circle must not overlap.
    """
    reach = float(np.linalg.norm(mesh.vertices[:, :2], axis=1).max())
    half_diagonal = 0.5 * math.sqrt(2.0) * (5.0 / 3.0) * spec.marker_size
    clear_of_fruit = reach + spec.marker_gap + half_diagonal
    clear_of_each_other = 1.1 * len(spec.marker_ids) * 2.0 * half_diagonal / (2.0 * math.pi)
    return max(clear_of_fruit, clear_of_each_other)


def _fits(points: np.ndarray, centre: np.ndarray, target: np.ndarray, capture: CaptureSpec, margin: float) -> bool:
    """Whether world points (N, 3) all project inside the frame of a camera at ``centre`` looking at ``target``."""
    camera = (points - centre) @ look_at(centre, target).T
    if (camera[:, 2] <= 1e-3).any():
        return False
    limit_x = (1.0 - margin) * 0.5 * capture.width / capture.focal_px
    limit_y = (1.0 - margin) * 0.5 * capture.height / capture.focal_px
    return bool((np.abs(camera[:, 0] / camera[:, 2]) <= limit_x).all()
                and (np.abs(camera[:, 1] / camera[:, 2]) <= limit_y).all())


def fruit_rings(mesh: TriangleMesh, radius: float, spec: FruitPhotoSpec,
                capture: CaptureSpec) -> tuple[tuple[float, float, float], ...]:
    """Rings ``(radius, height, target height)`` (m) as close as keeps fruit and marker sheets in frame.

    What must be seen: the fruit's vertices and the outer corners of every marker sheet's possible
    position (a circle of ``radius`` plus a sheet's half-diagonal). Seen from above at an angle, the
    near sheets sit low in the frame and the far ones just behind the fruit, so aiming at the fruit
    wastes the top of the frame: for each elevation, the cameras aim at the point of the axis
    (from below the table to the fruit's top) that lets them come closest.
    """
    top = float(mesh.vertices[:, 2].max())
    fruit = mesh.vertices[np.linspace(0, len(mesh.vertices) - 1, min(len(mesh.vertices), 2000)).astype(int)]
    sheet = 0.5 * math.sqrt(2.0) * (5.0 / 3.0) * spec.marker_size
    around = np.linspace(0.0, 2.0 * np.pi, 32, endpoint=False)
    circle = np.column_stack([np.cos(around), np.sin(around), np.zeros(len(around))])
    points = np.vstack([fruit, (radius + sheet) * circle])
    rings = []
    for elevation in spec.elevations:
        candidates = [(ring_distance(points, target_z, elevation, spec.frame_margin, capture), target_z)
                      for target_z in np.linspace(-radius, top, 9)]
        distance, target_z = min(candidates)
        e = math.radians(elevation)
        rings.append((distance * math.cos(e), float(target_z) + distance * math.sin(e), float(target_z)))
    return tuple(rings)


def ring_distance(points: np.ndarray, target_z: float, elevation: float, margin: float,
                  capture: CaptureSpec) -> float:
    """Smallest distance (m) from the axis point at ``target_z`` at which cameras at ``elevation`` degrees
    see all ``points`` (N, 3) inside the frame, ``margin`` from its edges, from 16 directions (bisection)."""
    e = math.radians(elevation)
    target = np.array([0.0, 0.0, target_z])
    directions = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
    low, high = 0.01, 5.0
    for _ in range(30):
        distance = 0.5 * (low + high)
        fits = all(_fits(points, target + distance * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a),
                                                               math.sin(e)]), target, capture, margin)
                   for a in directions)
        low, high = (low, distance) if fits else (distance, high)
    return high


def capture_spec(spec: FruitPhotoSpec, seed: int) -> CaptureSpec:
    """The renderer's spec for one pose, before its rings are framed."""
    return CaptureSpec(n_photos=spec.photos_per_pose, width=spec.width, focal_35mm=spec.focal_35mm,
                       marker_ids=tuple(spec.marker_ids), marker_size=spec.marker_size, jitter=spec.jitter,
                       noise=spec.noise, jpeg_quality=spec.jpeg_quality, supersample=spec.supersample,
                       masks=False, seed=seed, model="Twin camera (fruit)")


# -- the capture ------------------------------------------------------------------------------

def pose_fruit(params: FruitParams, pose: str, rng: np.random.Generator, spec: FruitPhotoSpec,
               truth: dict) -> PosedFruit:
    """The fruit (textured, with its pedicle) lying on the table in ``pose``, as the renderer takes it."""
    mesh, transform = place_on_table(fruit_scene_mesh(params, rng, spec.speckle),
                                     pose_rotation(pose, rng, spec.max_tilt))
    return PosedFruit(name=pose, mesh=mesh, truth=truth, pose=transform)


def render_fruit_photos(params: FruitParams, out: str | Path, spec: FruitPhotoSpec = FruitPhotoSpec(),
                        seed: int = 0, poses: tuple[str, ...] = POSES) -> FruitPhotoCapture:
    """Photograph a twin fruit in ``poses`` (pose A pedicle up, B pedicle to the front) into ``out``.

    Parameters
    ----------
    params : the fruit's shape (``make_fruit_twin(seed, poses=()).params``, or any)
    out : the capture folder (created; its pose folders are replaced)
    spec : how each pose is photographed
    seed : the random stream of placement, skin speckle and cameras (``spec.seed`` overrides it)
    poses : which poses, in capture order

    Returns
    -------
    :class:`FruitPhotoCapture`; the same params, spec and seed give the same photos.
    """
    spec.validate()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    seed = int(spec.seed if spec.seed is not None else seed)
    body = fruit_body_mesh(params)
    truth = fruit_truth(params, body)  # the body alone: no pedicle, no calyx (as TRAITS.md measures a fruit)
    truth["seed"] = seed
    truth["poses"] = {}
    pose_dirs, photos, timings = {}, {}, {}
    for index, pose in enumerate(poses):
        rng = np.random.default_rng(np.random.SeedSequence([seed & 0xFFFFFFFF, 7, index]))
        posed = pose_fruit(params, pose, rng, spec, truth)
        radius = marker_radius(posed.mesh, spec)
        render = capture_spec(spec, seed * 7 + index)
        render = replace(render, rings=fruit_rings(posed.mesh, radius, spec, render), marker_radius=radius)
        # Rendered beside the pose folders (same file system: the photos are moved, not copied), then removed.
        with tempfile.TemporaryDirectory(prefix=f".render_{pose}_", dir=out) as scratch:
            capture = render_capture(posed, Path(scratch), render)
            pose_dirs[pose] = _collect_photos(capture.images_dir, out / pose)
            shutil.copyfile(capture.cameras_path, out / f"{pose}.cameras.json")
            shutil.copyfile(capture.markers_path, out / f"{pose}.markers.json")
        photos[pose] = len(capture.cameras)
        timings[pose] = round(sum(capture.timings.values()), 3)
        truth["poses"][pose] = {"pose": posed.pose.tolist(), "photos": f"{pose}/", "pedicle_up": pose == "A",
                                "rings": [list(ring) for ring in render.rings], "marker_radius": radius,
                                "marker_size": spec.marker_size}
    truth_path = out / "truth.json"
    truth_path.write_text(json.dumps(truth, indent=1) + "\n")
    return FruitPhotoCapture(out_dir=out, pose_dirs=pose_dirs, truth_path=truth_path, truth=truth, photos=photos,
                             timings=timings)


def _collect_photos(images_dir: Path, folder: Path) -> Path:
    """The renderer's photos (one sub-folder a ring) moved flat into ``folder``, named ``<ring group>_<name>``."""
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    for photo in sorted(images_dir.rglob("*.jpg")):
        relative = photo.relative_to(images_dir)
        photo.replace(folder / "_".join(relative.parts))
    return folder
