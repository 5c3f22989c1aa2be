"""Digital-twin fruit captures: a picked tomato on a textured table, in the paper's two poses.

A fruit is a closed surface of revolution about its vertical (pedicle to blossom end) axis, made
less ideal by a superelliptic profile (round to boxy), wider shoulders, a dip around the pedicle,
shallow lobes and an oval cross-section; on top sit the calyx (green sepals lying on the shoulder)
and, on most fruits, a cut pedicle. Sizes and shapes span real tomatoes: transverse diameter
20-80 mm, shape index (vertical / transverse diameter) 0.7-1.3, colour green to red.

Each capture is the fruit resting on a table (its lowest point touching the plane ``z = 0``):

* ``A``, pedicle up: the fruit's axis within a few degrees of the table normal;
* ``B``, pedicle to the front: the axis lying along the table, the fruit rolled to a random side;

sampled as a multi-view-stereo cloud from a ring of cameras above the table (Open3D ray casting):
only surface seen by two cameras is kept, so nothing under the contact and little near it; uneven
density, noise along the normal and across it, floating outliers; the table textured and missing
where the fruit hides it; the whole capture in a random rigid pose (metres).

Truth (:func:`fruit_truth`) comes from the body mesh alone (no calyx, no pedicle): enclosed volume,
convex-hull volume (the definition of ``fruit_volume``), area, vertical diameter (extent along the
axis), transverse diameter (largest diameter of the projection on the plane across the axis).

Frames: the *fruit frame* has its origin at the body's centre of its axial extent, ``z`` along the
axis towards the pedicle. ``FruitCapture.pose`` maps fruit-frame points into the capture's cloud
frame; ``FruitCapture.table_pose`` maps the table frame (table ``z = 0``, ``z`` up) into it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from phenomvs.cloud.mesh import TriangleMesh
from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.synth.colors import fruit_color, textured
from phenomvs.synth.visibility import camera_rings, raycasting_scene, view_counts

#: Per-point ``part`` codes of a twin capture.
PART_TABLE, PART_BODY, PART_CALYX, PART_PEDICLE, PART_OUTLIER = 0, 1, 2, 3, 4

#: Table colours: light wood, white board, grey, blue cloth, green mat (green fruit on green happens).
TABLE_COLORS = ((0.72, 0.56, 0.38), (0.88, 0.87, 0.84), (0.55, 0.55, 0.56), (0.25, 0.35, 0.62), (0.30, 0.52, 0.30))


@dataclass(frozen=True)
class FruitParams:
    """Shape of one twin fruit. Lengths in metres, angles in radians.

    Attributes
    ----------
    transverse : nominal transverse diameter (the profile's width before lobes and shoulders)
    shape_index : nominal vertical / transverse diameter
    squareness : superellipse exponent of the profile (2 ellipse, larger boxier)
    shoulder : relative widening towards the top (0 none)
    dip_depth, dip_width : the hollow around the pedicle, depth as a fraction of the
        half-height, width in radians of polar angle
    lobes, lobe_amplitude, lobe_phase : ribbing around the axis
    ovality, oval_angle : cross-section elongation and its direction
    ripeness : 0 green to 1 red
    sepals : number of calyx sepals (0 none), sepal_length as a fraction of the half-width
    pedicle_length, pedicle_radius : the cut stalk (length 0: none)
    """

    transverse: float
    shape_index: float
    squareness: float = 2.0
    shoulder: float = 0.0
    dip_depth: float = 0.0
    dip_width: float = 0.3
    lobes: int = 5
    lobe_amplitude: float = 0.0
    lobe_phase: float = 0.0
    ovality: float = 0.0
    oval_angle: float = 0.0
    ripeness: float = 1.0
    sepals: int = 5
    sepal_length: float = 0.4
    pedicle_length: float = 0.008
    pedicle_radius: float = 0.0015

    @staticmethod
    def random(rng: np.random.Generator) -> "FruitParams":
        """Parameters drawn over the span of real tomatoes (cherry to beefsteak, round to plum)."""
        has_pedicle = rng.random() < 0.7
        return FruitParams(
            transverse=float(rng.uniform(0.020, 0.080)),
            shape_index=float(rng.uniform(0.7, 1.3)),
            squareness=float(rng.uniform(2.0, 2.6)),
            shoulder=float(rng.uniform(0.0, 0.06)),
            dip_depth=float(rng.uniform(0.02, 0.08)),
            dip_width=float(rng.uniform(0.2, 0.35)),
            lobes=int(rng.integers(4, 8)),
            lobe_amplitude=float(rng.uniform(0.0, 0.03)),
            lobe_phase=float(rng.uniform(0, 2 * np.pi)),
            ovality=float(rng.uniform(0.0, 0.04)),
            oval_angle=float(rng.uniform(0, np.pi)),
            ripeness=float(rng.uniform(0.0, 1.0)),
            sepals=int(rng.integers(5, 7)),
            sepal_length=float(rng.uniform(0.25, 0.5)),
            pedicle_length=float(rng.uniform(0.004, 0.015)) if has_pedicle else 0.0,
            pedicle_radius=float(rng.uniform(0.0012, 0.002)),
        )


@dataclass(frozen=True)
class CaptureOptions:
    """How a capture is photographed and reconstructed. Lengths in metres, angles in degrees.

    ``noise_sigma`` None draws it per capture in [0.1, 0.3] mm (close-range MVS of a fruit).
    """

    fruit_points: int = 12_000
    table_points: int = 6_000
    table_size: float = 4.0  # table side in fruit diameters
    cameras: int = 36
    camera_elevations: tuple[float, ...] = (20.0, 45.0, 70.0)
    max_view_angle: float = 75.0
    noise_sigma: float | None = None
    noise_tangential: float = 0.5
    density_variation: float = 0.35
    outlier_fraction: float = 0.004
    halo_fraction: float = 0.004
    max_tilt: float = 3.0
    random_pose: bool = True


@dataclass
class FruitCapture:
    """One capture: the cloud (``part`` field: table 0, body 1, calyx 2, pedicle 3, outlier 4) and its frames.

    ``pose`` (4, 4) maps fruit-frame points into the cloud frame; ``table_pose`` (4, 4) maps the
    table frame (table at ``z = 0``, ``z`` up) into it; ``table_normal`` (3,) is the table's up
    direction in the cloud frame.
    """

    name: str
    cloud: PointCloud
    pose: np.ndarray
    table_pose: np.ndarray
    noise_sigma: float

    @property
    def table_normal(self) -> np.ndarray:
        return self.table_pose[:3, 2].copy()


@dataclass
class FruitTwin:
    """A twin fruit: its parameters, body mesh (fruit frame), truth and the two captures."""

    params: FruitParams
    mesh: TriangleMesh
    truth: dict
    captures: dict[str, FruitCapture] = field(default_factory=dict)

    def to_fruit_frame(self, capture: str) -> np.ndarray:
        """(4, 4) mapping capture ``capture``'s cloud frame into the fruit frame."""
        return np.linalg.inv(self.captures[capture].pose)


def fruit_body_mesh(params: FruitParams, n_theta: int = 96, n_phi: int = 144) -> TriangleMesh:
    """The closed body surface (no calyx, no pedicle) in a frame with ``z`` along the axis.

    A (theta, phi) grid with one vertex at each pole: theta is the polar angle from the
    pedicle end, phi the azimuth. The result is recentred on the middle of its axial extent.
    """
    theta = np.linspace(0.0, np.pi, n_theta + 1)[1:-1]
    phi = np.linspace(0.0, 2.0 * np.pi, n_phi, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring = _body_points(params, t, p).reshape(-1, 3)
    poles = _body_points(params, np.array([0.0, np.pi]), np.zeros(2))
    vertices = np.vstack([poles[:1], ring, poles[1:]])
    triangles = []
    index = (np.arange(n_theta - 1)[:, None] * n_phi + np.arange(n_phi)[None, :]) + 1
    nxt = np.roll(index, -1, axis=1)
    triangles.append(np.column_stack([np.zeros(n_phi, int), index[0], nxt[0]]))
    for i in range(n_theta - 2):
        triangles.append(np.column_stack([index[i], index[i + 1], nxt[i + 1]]))
        triangles.append(np.column_stack([index[i], nxt[i + 1], nxt[i]]))
    bottom = len(vertices) - 1
    triangles.append(np.column_stack([np.full(n_phi, bottom), nxt[-1], index[-1]]))
    vertices = vertices - [0.0, 0.0, _mesh_offset(params)]
    return TriangleMesh(vertices=vertices, triangles=np.vstack(triangles))


def fruit_truth(params: FruitParams, mesh: TriangleMesh) -> dict:
    """True traits of the body mesh (fruit frame), SI units."""
    vertices = mesh.vertices
    a, b, c = (vertices[mesh.triangles[:, i]] for i in range(3))
    volume = float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)
    area = float(mesh.triangle_areas().sum())
    vertical = float(np.ptp(vertices[:, 2]))
    hull_xy = vertices[ConvexHull(vertices[:, :2]).vertices, :2]
    transverse = float(np.max(np.linalg.norm(hull_xy[:, None] - hull_xy[None], axis=2)))
    top = _pedicle_base(params)
    return {
        "fruit_volume": float(ConvexHull(vertices).volume),
        "enclosed_volume": volume,
        "fruit_area": area,
        "vertical_diameter": vertical,
        "transverse_diameter": transverse,
        "fruit_shape_index": vertical / transverse,
        "pedicle": None if params.pedicle_length <= 0 else {
            "base": (top - [0, 0, _mesh_offset(params)]).tolist(),
            "tip": (top + [0, 0, params.pedicle_length] - [0, 0, _mesh_offset(params)]).tolist()},
        "params": {k: (float(v) if isinstance(v, float) else v) for k, v in params.__dict__.items()},
    }


def make_fruit_twin(seed: int, params: FruitParams | None = None, options: CaptureOptions = CaptureOptions(),
                    poses: tuple[str, ...] = ("A", "B")) -> FruitTwin:
    """One twin fruit and its captures; the same seed gives the same fruit and the same clouds."""
    shape_rng, *capture_rngs = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(1 + len(poses)))
    params = params or FruitParams.random(shape_rng)
    mesh = fruit_body_mesh(params)
    truth = fruit_truth(params, mesh)
    truth["seed"] = int(seed)
    twin = FruitTwin(params=params, mesh=mesh, truth=truth)
    table_color = TABLE_COLORS[int(shape_rng.integers(len(TABLE_COLORS)))]
    for name, rng in zip(poses, capture_rngs):
        twin.captures[name] = capture_fruit(params, mesh, name, rng, options, table_color)
    return twin


def capture_fruit(params: FruitParams, mesh: TriangleMesh, pose_name: str, rng: np.random.Generator,
                  options: CaptureOptions = CaptureOptions(), table_color=TABLE_COLORS[0]) -> FruitCapture:
    """Sample one capture of the fruit (pose ``"A"`` pedicle up or ``"B"`` pedicle to the front)."""
    if pose_name not in ("A", "B"):
        raise ValueError(f"pose must be 'A' (pedicle up) or 'B' (pedicle to the front), got {pose_name!r}")
    # Fruit frame -> table frame: orient, then rest the lowest point of the fruit on z = 0.
    tilt = Rotation.from_rotvec(_horizontal(rng) * np.radians(rng.uniform(0, options.max_tilt))).as_matrix()
    spin = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_matrix()
    if pose_name == "A":
        orient = spin @ tilt
    else:  # axis along -y (to the front), rolled about the axis by a random angle
        roll = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_matrix()
        orient = spin @ tilt @ Rotation.from_euler("x", 90, degrees=True).as_matrix() @ roll
    surface = _sample_surface(params, mesh, options.fruit_points * 3, rng)
    placed = surface["points"] @ orient.T
    lift = -float((mesh.vertices @ orient.T)[:, 2].min())
    to_table = np.eye(4)
    to_table[:3, :3] = orient
    to_table[:3, 3] = [0.0, 0.0, lift]
    fruit_pts = placed + [0.0, 0.0, lift]
    fruit_nrm = surface["normals"] @ orient.T

    diameter = max(params.transverse, params.transverse * params.shape_index)
    half = 0.5 * options.table_size * diameter * rng.uniform(0.9, 1.1, 2)
    table_pts = np.column_stack([rng.uniform(-half[0], half[0], options.table_points * 2),
                                 rng.uniform(-half[1], half[1], options.table_points * 2),
                                 np.zeros(options.table_points * 2)])
    table_pts[:, :2] += fruit_pts[:, :2].mean(axis=0)
    table_nrm = np.tile([0.0, 0.0, 1.0], (len(table_pts), 1))

    # Visibility from a ring of cameras above the table, through the fruit and the table.
    scene_mesh = _scene_mesh(mesh, to_table, table_pts)
    scene = raycasting_scene(scene_mesh)
    low, high = fruit_pts.min(axis=0), fruit_pts.max(axis=0)
    cameras = camera_rings(low, high, options.cameras, options.camera_elevations, 4.0, rng)
    points = np.vstack([fruit_pts, table_pts])
    normals = np.vstack([fruit_nrm, table_nrm])
    parts = np.concatenate([surface["parts"], np.full(len(table_pts), PART_TABLE)])
    views = view_counts(scene, points, normals, parts == PART_CALYX, cameras,
                        max_view_angle=options.max_view_angle, saturation=8)
    chance = np.clip((views - 1) / 5.0, 0.0, 1.0)  # two views to be matched at all, more for a full density
    chance *= _density_field(points, diameter, options.density_variation, rng)
    kept = rng.random(len(points)) < chance
    fruit_kept = np.flatnonzero(kept & (parts != PART_TABLE))
    table_kept = np.flatnonzero(kept & (parts == PART_TABLE))
    fruit_kept = rng.permutation(fruit_kept)[: options.fruit_points]
    table_kept = rng.permutation(table_kept)[: options.table_points]
    chosen = np.concatenate([fruit_kept, table_kept])
    points, normals, parts = points[chosen], normals[chosen], parts[chosen]

    sigma = float(options.noise_sigma if options.noise_sigma is not None else rng.uniform(0.0001, 0.0003))
    tangent = np.cross(normals, _horizontal(rng))
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    points = (points + normals * rng.normal(0, sigma, (len(points), 1))
              + tangent * rng.normal(0, sigma * options.noise_tangential, (len(points), 1)))

    colors = _colors(params, points, parts, table_color, rng, fruit_pts[:, 2].max())
    # Outliers: a few points anywhere over the table, and a halo hugging the fruit.
    n_out = int(options.outlier_fraction * len(points))
    n_halo = int(options.halo_fraction * len(points))
    box_low, box_high = points.min(axis=0), points.max(axis=0) + [0, 0, 0.5 * diameter]
    outliers = rng.uniform(box_low, box_high, (n_out, 3))
    body = np.flatnonzero(parts != PART_TABLE)
    pick = rng.choice(body, n_halo)
    halo = points[pick] + normals[pick] * rng.uniform(0.002, 0.006, (n_halo, 1))
    points = np.vstack([points, outliers, halo])
    colors = np.vstack([colors, rng.uniform(0, 1, (n_out, 3)), colors[pick] * 0.8])
    parts = np.concatenate([parts, np.full(n_out + n_halo, PART_OUTLIER)])

    capture_pose = np.eye(4)
    if options.random_pose:
        capture_pose[:3, :3] = Rotation.random(random_state=rng.integers(2**31)).as_matrix()
        capture_pose[:3, 3] = rng.uniform(-0.5, 0.5, 3)
    order = rng.permutation(len(points))
    cloud = PointCloud(points[order] @ capture_pose[:3, :3].T + capture_pose[:3, 3], colors=colors[order],
                       fields={"part": parts[order].astype(np.int32)})
    return FruitCapture(name=pose_name, cloud=cloud, pose=capture_pose @ to_table, table_pose=capture_pose,
                        noise_sigma=sigma)


def write_fruit_twins(out_dir: str | Path, count: int, seed: int, options: CaptureOptions = CaptureOptions()
                      ) -> list[Path]:
    """Write ``count`` twin fruits: ``fruit_{i:03d}_A.ply``, ``_B.ply`` (captures, with the ``part``
    field) and ``_truth.json`` (true traits; ``captures.<pose>.pose`` maps the fruit frame into
    that cloud's frame). Returns the paths written."""
    from phenomvs.cloud.io import write_cloud

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for index in range(count):
        twin = make_fruit_twin(int(np.random.SeedSequence([seed, index]).generate_state(1)[0]), options=options)
        stem = out_dir / f"fruit_{index:03d}"
        truth = dict(twin.truth)
        truth["captures"] = {}
        for name, capture in twin.captures.items():
            path = write_cloud(f"{stem}_{name}.ply", capture.cloud)
            written.append(path)
            truth["captures"][name] = {"file": path.name, "pose": capture.pose.tolist(),
                                       "table_normal": capture.table_normal.tolist(),
                                       "noise_sigma": capture.noise_sigma}
        truth_path = Path(f"{stem}_truth.json")
        truth_path.write_text(json.dumps(truth, indent=1) + "\n")
        written.append(truth_path)
    return written


# -- shape -----------------------------------------------------------------------------------------

def _profile(params: FruitParams, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axial height z and radial scale of the body at polar angle theta (before azimuthal terms)."""
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    n = params.squareness
    half_height = 0.5 * params.transverse * params.shape_index
    # Superellipse |z/c|^n + |r/a|^n = 1 parametrised by theta.
    z = half_height * np.sign(cos_t) * np.abs(cos_t) ** (2.0 / n)
    radial = 0.5 * params.transverse * np.abs(sin_t) ** (2.0 / n)
    radial = radial * (1.0 + params.shoulder * cos_t)
    dip = params.dip_depth * half_height * np.exp(-(sin_t / params.dip_width) ** 2) * (cos_t > 0)
    return z - dip, radial


def _body_points(params: FruitParams, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    z, radial = _profile(params, theta)
    radial = radial * (1.0 + params.lobe_amplitude * np.sin(theta) ** 2
                       * np.cos(params.lobes * phi + params.lobe_phase))
    radial = radial * (1.0 + params.ovality * np.cos(2.0 * (phi - params.oval_angle)))
    return np.stack([radial * np.cos(phi), radial * np.sin(phi), z], axis=-1)


def _mesh_offset(params: FruitParams) -> float:
    """The z shift that puts the middle of the body's axial extent at the origin (z depends on theta only)."""
    z = _profile(params, np.linspace(0.0, np.pi, 4001))[0]
    return float(0.5 * (z.max() + z.min()))


def _pedicle_base(params: FruitParams) -> np.ndarray:
    z, _ = _profile(params, np.array([0.0]))
    return np.array([0.0, 0.0, float(z[0])])


def calyx_mask(params: FruitParams, vertices: np.ndarray, pole: np.ndarray) -> np.ndarray:
    """(V,) bool: body vertices (V, 3) (fruit frame, m) under the calyx's sepals, a star round ``pole`` (3,)."""
    if params.sepals <= 0:
        return np.zeros(len(vertices), dtype=bool)
    rel = vertices - pole
    reach = np.hypot(rel[:, 0], rel[:, 1])
    angle = np.arctan2(rel[:, 1], rel[:, 0])
    sector = np.mod(angle * params.sepals / (2 * np.pi), 1.0) - 0.5  # -0.5..0.5 across a sepal
    length = params.sepal_length * 0.5 * params.transverse
    width = 0.45 * (1.0 - reach / length)  # sepals taper towards their tips
    return (vertices[:, 2] > 0) & (reach < length) & (np.abs(sector) < width)


def _sample_surface(params: FruitParams, mesh: TriangleMesh, count: int, rng: np.random.Generator) -> dict:
    """Area-uniform points of body (with calyx) and pedicle in the fruit frame: points, normals, parts."""
    areas = mesh.triangle_areas()
    pedicle_area = 2 * np.pi * params.pedicle_radius * params.pedicle_length
    n_pedicle = int(count * pedicle_area / (areas.sum() + pedicle_area))
    n_body = count - n_pedicle
    faces = rng.choice(len(areas), n_body, p=areas / areas.sum())
    u, v = rng.random(n_body), rng.random(n_body)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    a, b, c = (mesh.vertices[mesh.triangles[faces, i]] for i in range(3))
    points = a + u[:, None] * (b - a) + v[:, None] * (c - a)
    normals = np.cross(b - a, c - a)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-15)
    parts = np.full(n_body, PART_BODY)

    offset = _mesh_offset(params)
    top = _pedicle_base(params) - [0, 0, offset]
    # Calyx: star-shaped sepals lying on the shoulder, a fraction of a millimetre proud of it.
    calyx = calyx_mask(params, points, top)
    if calyx.any():
        points[calyx] += normals[calyx] * 0.0004
        parts[calyx] = PART_CALYX
    if n_pedicle > 0:
        height = rng.uniform(-0.001, params.pedicle_length, n_pedicle)
        around = rng.uniform(0, 2 * np.pi, n_pedicle)
        radial = np.column_stack([np.cos(around), np.sin(around), np.zeros(n_pedicle)])
        stalk = top + radial * params.pedicle_radius + np.column_stack([np.zeros((n_pedicle, 2)), height])
        points = np.vstack([points, stalk])
        normals = np.vstack([normals, radial])
        parts = np.concatenate([parts, np.full(n_pedicle, PART_PEDICLE)])
    return {"points": points, "normals": normals, "parts": parts}


def _scene_mesh(mesh: TriangleMesh, to_table: np.ndarray, table_pts: np.ndarray) -> TriangleMesh:
    """The fruit body (in the table frame) and a table quad, for the visibility rays."""
    body = mesh.vertices @ to_table[:3, :3].T + to_table[:3, 3]
    low, high = table_pts.min(axis=0) - 0.01, table_pts.max(axis=0) + 0.01
    quad = np.array([[low[0], low[1], -1e-4], [high[0], low[1], -1e-4], [high[0], high[1], -1e-4],
                     [low[0], high[1], -1e-4]])
    n = len(body)
    triangles = np.vstack([mesh.triangles, [[n, n + 1, n + 2], [n, n + 2, n + 3]]])
    return TriangleMesh(vertices=np.vstack([body, quad]), triangles=triangles)


def _density_field(points: np.ndarray, diameter: float, variation: float, rng: np.random.Generator) -> np.ndarray:
    """A smooth random keep-probability factor (N,) in (0, 1]: MVS density follows texture and light."""
    if variation <= 0:
        return np.ones(len(points))
    waves = rng.normal(size=(4, 3))
    waves /= np.linalg.norm(waves, axis=1, keepdims=True)
    phase = rng.uniform(0, 2 * np.pi, 4)
    field = np.sin(points @ waves.T * (2 * np.pi / (0.7 * diameter)) + phase).mean(axis=1)
    factor = np.exp(variation * 2.0 * field)
    return factor / factor.max()


def _colors(params: FruitParams, points: np.ndarray, parts: np.ndarray, table_color, rng: np.random.Generator,
            top: float) -> np.ndarray:
    colors = np.empty((len(points), 3))
    fruit = (parts == PART_BODY)
    colors[fruit] = textured(fruit_color(params.ripeness), points[fruit], 0.08, 0.01)
    green = (parts == PART_CALYX) | (parts == PART_PEDICLE)
    colors[green] = textured((0.30, 0.50, 0.20), points[green], 0.1, 0.004)
    table = parts == PART_TABLE
    colors[table] = textured(table_color, points[table], 0.25, 0.006)
    # Soft light from above: surfaces low on the fruit are darker.
    shade = np.clip(0.65 + 0.35 * points[:, 2] / max(top, 1e-6), 0.5, 1.0)
    colors[~table] *= shade[~table, None]
    colors *= rng.normal(1.0, 0.03, (len(points), 1))
    return np.clip(colors, 0.0, 1.0)


def _horizontal(rng: np.random.Generator) -> np.ndarray:
    angle = rng.uniform(0, 2 * np.pi)
    return np.array([np.cos(angle), np.sin(angle), 0.0])
