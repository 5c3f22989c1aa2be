"""Triangle meshes of the twin: tubes, blades, ellipsoids, the pot or slab, and the whole plant.

:func:`plant_mesh` turns a :class:`~phenomvs.synth.plant.PlantModel` into one
:class:`~phenomvs.cloud.mesh.TriangleMesh` (metres, model frame) with vertex
colours and three face fields:

``label``
    :class:`~phenomvs.labels.Organ` code of the face.
``instance``
    leaf k or fruit k (1-based, bottom up, as the model numbers them); 0 for
    stem, peduncles and background.
``two_sided``
    1 for leaflet blades, which are surfaces of zero thickness seen from both
    sides; 0 for the closed or outward-facing surfaces (tubes, fruit, pot).

Tubes, fruit and pot face outwards (counter-clockwise seen from outside);
blades face their upper side. A stage-7 plant has about 150 000 triangles.
"""

from __future__ import annotations

import numpy as np

from phenomvs.cloud.mesh import TriangleMesh
from phenomvs.labels import Organ
from phenomvs.synth import colors
from phenomvs.synth.curves import Polyline, tube_frames
from phenomvs.synth.params import PotParams, SlabParams
from phenomvs.synth.plant import Blade, FruitGeometry, LeafGeometry, PlantModel, StemGeometry, TrussGeometry

STEM_SIDES = 16
STEM_RING_STEP = 4e-3  # m between rings
BRANCH_SIDES = 8  # petioles, rachises, peduncles, pedicels
BRANCH_RING_STEP = 5e-3
BLADE_GRID = (21, 13)  # vertices along the midrib, across the blade
FRUIT_GRID = (16, 24)  # latitude bands, longitude segments
SUPPORT_SEGMENTS = 72  # around the pot
SUPPORT_CELL = 0.01  # m, largest cell of pot, soil and slab
DOME_RINGS = 5  # extra rings that round a tube's closed end


# -------------------------------------------------------------- primitives


def grid_triangles(rows: int, cols: int, wrap: bool = False) -> np.ndarray:
    """Triangles (F, 3) of a rows x cols vertex grid (index ``i * cols + j``), two per cell.

    With ``wrap`` column ``cols - 1`` joins column 0 (tubes, surfaces of
    revolution). A triangle faces ``d_col x d_row``: for a grid whose rows
    advance along t and columns along c, the normal is ``c x t``.
    """
    i, j = np.meshgrid(np.arange(rows - 1), np.arange(cols if wrap else cols - 1), indexing="ij")
    i, j = i.ravel(), j.ravel()
    j_next = (j + 1) % cols
    a, b = i * cols + j, i * cols + j_next
    c, d = (i + 1) * cols + j, (i + 1) * cols + j_next
    return np.concatenate([np.column_stack([a, b, c]), np.column_stack([b, d, c])])


def tube(centres: np.ndarray, tangents: np.ndarray, radii: np.ndarray, sides: int) -> tuple[np.ndarray, np.ndarray]:
    """A tube of rings around centres (R, 3) with unit tangents (R, 3) and radii (R,).

    Returns vertices (R * sides, 3) and triangles; the ends stay open, and a
    radius of 0 closes a ring to a point.
    """
    normal, binormal = tube_frames(tangents)
    angle = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    around = np.cos(angle)[None, :, None] * normal[:, None, :] + np.sin(angle)[None, :, None] * binormal[:, None, :]
    vertices = centres[:, None, :] + radii[:, None, None] * around
    return vertices.reshape(-1, 3), grid_triangles(len(centres), sides, wrap=True)


def ring_arcs(start: float, stop: float, step: float, dome: float = 0.0) -> np.ndarray:
    """Arc positions of a tube's rings: every ``step`` or closer, and denser over a closing dome of length ``dome``."""
    count = max(2, int(np.ceil((stop - start) / step)) + 1)
    arcs = np.linspace(start, stop, count)
    if dome > 0.0:
        # Rings where a quarter circle of radius ``dome`` has equal angular steps.
        angle = np.linspace(0.0, 0.5 * np.pi, DOME_RINGS + 2)[1:-1]
        arcs = np.union1d(arcs, stop - dome + dome * np.sin(angle))
    return arcs


def axis_tube(axis: Polyline, arcs: np.ndarray, radii: np.ndarray, sides: int) -> tuple[np.ndarray, np.ndarray]:
    """A tube along ``axis`` with rings at arc positions ``arcs`` and radii ``radii``."""
    return tube(axis.at(arcs), axis.tangent_at(arcs), radii, sides)


def blade_mesh(blade: Blade, grid: tuple[int, int] = BLADE_GRID) -> tuple[np.ndarray, np.ndarray]:
    """A leaflet blade on a (u, v) grid; the tip and base rows collapse to points (their slivers are dropped later)."""
    along, across = grid
    u, v = np.meshgrid(np.linspace(0.0, 1.0, along), np.linspace(1.0, -1.0, across), indexing="ij")
    return blade.surface(u, v).reshape(-1, 3), grid_triangles(along, across)


def ellipsoid_mesh(fruit: FruitGeometry, grid: tuple[int, int] = FRUIT_GRID) -> tuple[np.ndarray, np.ndarray]:
    """A closed ellipsoid; the poles and the equator's ends of the first transverse axis are vertices.

    Rows run from the pedicel end to the blossom end (along ``axes[2]``), so
    the faces point outwards.
    """
    bands, segments = grid
    polar = np.linspace(np.pi, 0.0, bands + 1)[:, None]  # from -axes[2] to +axes[2]
    azimuth = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)[None, :]
    a, b, c = fruit.semi_axes
    local = np.stack(np.broadcast_arrays(a * np.sin(polar) * np.cos(azimuth), b * np.sin(polar) * np.sin(azimuth),
                                         c * np.cos(polar)), axis=-1)
    vertices = fruit.center + local.reshape(-1, 3) @ fruit.axes
    return vertices, grid_triangles(bands + 1, segments, wrap=True)


def revolve(profile: np.ndarray, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Surface of revolution about the z axis of a profile (P, 2) of (radius, z) points.

    The surface faces to the profile's right: outwards where the profile
    climbs, up where it runs towards the axis.
    """
    angle = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    r, z = profile[:, 0:1], profile[:, 1:2]
    vertices = np.stack(np.broadcast_arrays(r * np.cos(angle), r * np.sin(angle), z), axis=-1)
    return vertices.reshape(-1, 3), grid_triangles(len(profile), segments, wrap=True)


def rectangle(corner: np.ndarray, edge_t: np.ndarray, edge_c: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """A flat grid on the parallelogram ``corner + s * edge_t + t * edge_c``; faces ``edge_c x edge_t``."""
    rows = max(2, int(np.ceil(np.linalg.norm(edge_t) / cell)) + 1)
    cols = max(2, int(np.ceil(np.linalg.norm(edge_c) / cell)) + 1)
    s, t = np.meshgrid(np.linspace(0.0, 1.0, rows), np.linspace(0.0, 1.0, cols), indexing="ij")
    vertices = corner + s[..., None] * edge_t + t[..., None] * edge_c
    return vertices.reshape(-1, 3), grid_triangles(rows, cols)


def polyline_between(points: np.ndarray, cell: float) -> np.ndarray:
    """The polyline through (P, 2) ``points`` with extra vertices so no step exceeds ``cell``."""
    pieces = []
    for start, stop in zip(points[:-1], points[1:]):
        count = max(1, int(np.ceil(np.linalg.norm(stop - start) / cell)))
        pieces.append(start + np.linspace(0.0, 1.0, count, endpoint=False)[:, None] * (stop - start))
    return np.vstack(pieces + [points[-1:]])


# ------------------------------------------------------------- assembling


class MeshParts:
    """Collects labelled pieces and joins them into one mesh."""

    def __init__(self) -> None:
        self._vertices: list[np.ndarray] = []
        self._triangles: list[np.ndarray] = []
        self._colors: list[np.ndarray] = []
        self._faces: list[tuple[int, int, int, int]] = []  # (count, label, instance, two_sided)
        self._count = 0

    def add(self, vertices: np.ndarray, triangles: np.ndarray, colors: np.ndarray, label: Organ,
            instance: int = 0, two_sided: bool = False) -> None:
        """Add a piece; ``colors`` is (V, 3) or one (3,) colour for all its vertices."""
        colors = np.broadcast_to(np.asarray(colors, dtype=np.float64), vertices.shape)
        self._vertices.append(vertices)
        self._triangles.append(triangles + self._count)
        self._colors.append(colors)
        self._faces.append((len(triangles), int(label), int(instance), int(two_sided)))
        self._count += len(vertices)

    def build(self) -> TriangleMesh:
        """The joined mesh, without zero-area slivers (collapsed rings and tips) or unused vertices."""
        counts, labels, instances, two_sided = (np.array(column) for column in zip(*self._faces))
        mesh = TriangleMesh(
            vertices=np.vstack(self._vertices),
            triangles=np.vstack(self._triangles),
            vertex_colors=np.vstack(self._colors),
            face_fields={
                "label": np.repeat(labels, counts).astype(np.int32),
                "instance": np.repeat(instances, counts).astype(np.int32),
                "two_sided": np.repeat(two_sided, counts).astype(np.uint8),
            },
        )
        return mesh.select_faces(mesh.triangle_areas() > 0.0)


def plant_mesh(model: PlantModel) -> TriangleMesh:
    """The plant and its pot or slab as one labelled, coloured triangle mesh in the model frame."""
    parts = MeshParts()
    add_support(parts, model.support)
    add_stem(parts, model.stem)
    for leaf in model.leaves:
        add_leaf(parts, leaf)
    for truss in model.trusses:
        add_truss(parts, truss)
    return parts.build()


def add_stem(parts: MeshParts, stem: StemGeometry) -> None:
    """The main stem from the soil to its domed tip."""
    arcs = ring_arcs(0.0, stem.axis.length, STEM_RING_STEP, dome=stem.dome_length)
    # The exact tangent keeps the base ring flat on the soil.
    vertices, triangles = tube(stem.axis.at(arcs), stem.tangent_at(arcs), stem.radius_at(arcs), STEM_SIDES)
    parts.add(vertices, triangles, colors.textured(colors.STEM, vertices, 0.05, 0.05), Organ.STEM)


def add_leaf(parts: MeshParts, leaf: LeafGeometry) -> None:
    """Petiole and rachis as one tube from inside the stem, then the blades; all carry the leaf's id."""
    start = 0.5 * leaf.exit_arc  # sunk halfway into the stem, so no seam shows
    arcs = ring_arcs(start, leaf.axis.length, BRANCH_RING_STEP, dome=leaf.dome_length)
    vertices, triangles = axis_tube(leaf.axis, arcs, leaf.radius_at(arcs), BRANCH_SIDES)
    axis_color = 0.5 * (np.asarray(leaf.color) + np.asarray(colors.STEM))
    parts.add(vertices, triangles, axis_color, Organ.LEAF, leaf.id)
    for blade in leaf.blades:
        vertices, triangles = blade_mesh(blade)
        parts.add(vertices, triangles, colors.textured(leaf.color, vertices, 0.07, 0.02), Organ.LEAF, leaf.id,
                  two_sided=True)


def add_truss(parts: MeshParts, truss: TrussGeometry) -> None:
    """Peduncle and pedicels (label PEDUNCLE, instance 0), then each fruit with its id."""
    arcs = ring_arcs(0.0, truss.axis.length, BRANCH_RING_STEP, dome=truss.dome_length)
    vertices, triangles = axis_tube(truss.axis, arcs, truss.radius_at(arcs), BRANCH_SIDES)
    parts.add(vertices, triangles, colors.PEDUNCLE, Organ.PEDUNCLE)
    for pedicel, fruit in zip(truss.pedicels, truss.fruits):
        arcs = ring_arcs(0.0, pedicel.length, BRANCH_RING_STEP)
        vertices, triangles = axis_tube(pedicel, arcs, np.full(len(arcs), truss.pedicel_radius), BRANCH_SIDES)
        parts.add(vertices, triangles, colors.PEDUNCLE, Organ.PEDUNCLE)
        vertices, triangles = ellipsoid_mesh(fruit)
        parts.add(vertices, triangles, colors.textured(colors.fruit_color(fruit.ripeness), vertices, 0.04, 0.03),
                  Organ.FRUIT, fruit.id)


def add_support(parts: MeshParts, support: PotParams | SlabParams) -> None:
    """The pot or the slab, label BACKGROUND."""
    if isinstance(support, PotParams):
        add_pot(parts, support)
    else:
        add_slab(parts, support)


def add_pot(parts: MeshParts, pot: PotParams) -> None:
    """Outer wall, rim and inner wall down to the soil, then the soil disk at z = 0; no bottom (never seen)."""
    taper = (pot.top_radius - pot.bottom_radius) / (pot.depth + pot.rim_height)
    inner_at_soil = pot.top_radius - pot.wall - taper * pot.rim_height
    profile = np.array([
        [pot.bottom_radius, -pot.depth],
        [pot.top_radius, pot.rim_height],
        [pot.top_radius - pot.wall, pot.rim_height],
        [inner_at_soil, 0.0],
    ])
    vertices, triangles = revolve(polyline_between(profile, SUPPORT_CELL), SUPPORT_SEGMENTS)
    parts.add(vertices, triangles, colors.textured(pot.color, vertices, 0.03, 0.05), Organ.BACKGROUND)
    soil = polyline_between(np.array([[inner_at_soil, 0.0], [0.0, 0.0]]), SUPPORT_CELL)
    vertices, triangles = revolve(soil, SUPPORT_SEGMENTS)
    parts.add(vertices, triangles, colors.textured(colors.SOIL, vertices, 0.25, 0.01), Organ.BACKGROUND)


def add_slab(parts: MeshParts, slab: SlabParams) -> None:
    """The top (z = 0) and four sides of the slab, each facing away from its centre; no bottom."""
    size = np.array([slab.length, slab.width, slab.height])
    low = np.array([-0.5 * slab.length, -0.5 * slab.width, -slab.height])
    centre = low + 0.5 * size
    x, y, z = np.eye(3) * size  # the box's edges
    for corner, edge_t, edge_c in [(low + z, x, y), (low, x, z), (low + y, x, z), (low, y, z), (low + x, y, z)]:
        if np.cross(edge_c, edge_t) @ (corner + 0.5 * (edge_t + edge_c) - centre) < 0:
            edge_t, edge_c = edge_c, edge_t
        vertices, triangles = rectangle(corner, edge_t, edge_c, SUPPORT_CELL)
        parts.add(vertices, triangles, colors.textured(slab.color, vertices, 0.03, 0.05), Organ.BACKGROUND)
