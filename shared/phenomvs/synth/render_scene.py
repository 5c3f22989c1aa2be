"""The photo renderer's scene: the twin on a textured floor with ArUco markers, a backdrop, lights; ray-cast shading.

Everything is in the twin's model frame (metres, z up, soil surface z = 0).
The pot (or slab) stands on a floor plane at its bottom, ``floor_z < 0``;
printed markers lie flat on that floor around it; a textured cylindrical wall
far behind closes the view. Open3D's :class:`RaycastingScene` finds the first
hit of every ray; shading is vectorised numpy over the hits:

- albedo: the mesh's vertex colours (interpolated) times solid procedural
  texture keyed to the 3D point (:mod:`render_noise`), so a surface point has
  the same colour in every photo; markers are painted into the floor exactly
  (black and white cells, a white paper margin) and sampled 4 x 4 finer
  inside each ray's pixel, so their edges are anti-aliased;
- light: Lambert with a hemispherical ambient term and three directional
  lights (no shadows, no specular: view-independent, like an overcast day).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from phenomvs.cloud.mesh import TriangleMesh
from phenomvs.labels import Organ
from phenomvs.markers import DICTIONARY_NAME, MARKER_CELLS, marker_cells
from phenomvs.synth.render_noise import fbm, lattice_hash, ridges

GEOMETRY_PLANT, GEOMETRY_FLOOR, GEOMETRY_BACKDROP, MISSED = 0, 1, 2, 3
#: Label of samples that hit no mesh of the twin (floor, backdrop, sky).
NOT_TWIN = -1

PAPER_WHITE = 0.86  # albedo of the printed sheet's white
INK_BLACK = 0.05  # albedo of the printed black
MARKER_SUBSAMPLES = 4  # per ray-pixel side, inside markers

# (direction towards the light, unnormalised; intensity). Key from above front, fill from the other side, top.
LIGHTS = (((0.55, 0.45, 0.80), 0.55), ((-0.70, -0.30, 0.45), 0.25), ((0.0, 0.0, 1.0), 0.12))
AMBIENT = 0.36  # hemispherical: full from above, 60 % from below

FLOOR_COLOR = np.array([0.58, 0.45, 0.33], dtype=np.float32)  # light wood
PLANK_WIDTH = 0.14  # m
BACKDROP_COLOR = np.array([0.62, 0.62, 0.58], dtype=np.float32)
SKY_COLOR = np.array([0.80, 0.84, 0.90], dtype=np.float32)


@dataclass(frozen=True)
class MarkerLayout:
    """Markers lying flat on the floor.

    Attributes
    ----------
    ids : (K,) marker ids
    side : side of each black square, m
    margin : white paper margin around each black square, m
    centres : (K, 3) centres, m
    right, down : (K, 3) unit vectors in the floor plane: the marker image's
        +x (right) and +y (down) directions; right x down points into the floor,
        so the marker reads unmirrored from above
    """

    ids: np.ndarray
    side: float
    margin: float
    centres: np.ndarray
    right: np.ndarray
    down: np.ndarray
    plane_z: float = 0.0

    def corners(self) -> np.ndarray:
        """(K, 4, 3) corner positions in OpenCV's order (top-left, top-right, bottom-right, bottom-left), m."""
        h = 0.5 * self.side
        signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)
        return (self.centres[:, None, :] + h * signs[None, :, 0:1] * self.right[:, None, :]
                + h * signs[None, :, 1:2] * self.down[:, None, :])

    def to_json(self) -> dict:
        """The ``markers.json`` object: dictionary, side (m) and each marker's corners (world, m)."""
        return {
            "dictionary": DICTIONARY_NAME,
            "side": self.side,
            "units": "m",
            "corner_order": "top-left, top-right, bottom-right, bottom-left of the marker image (OpenCV)",
            "plane_z": float(self.plane_z),
            "markers": {str(int(i)): corners.tolist() for i, corners in zip(self.ids, self.corners())},
        }


def layout_markers(ids, side: float, radius: float, floor_z: float, rng: np.random.Generator) -> MarkerLayout:
    """Markers evenly round a circle of ``radius`` m on the floor, each turned a little at random."""
    ids = np.asarray(ids, dtype=np.int64)
    count = len(ids)
    azimuth = 2.0 * np.pi * (np.arange(count) + 0.5) / count + rng.uniform(-0.15, 0.15, count)
    centres = np.column_stack([radius * np.cos(azimuth), radius * np.sin(azimuth), np.full(count, floor_z)])
    # Image "down" points away from the plant, turned by up to +-25 degrees.
    turn = azimuth + rng.uniform(-0.45, 0.45, count)
    down = np.column_stack([np.cos(turn), np.sin(turn), np.zeros(count)])
    right = np.cross([0.0, 0.0, 1.0], down)  # right x down = -z: into the floor
    return MarkerLayout(ids=ids, side=float(side), margin=float(side) / 3.0, centres=centres.reshape(-1, 3),
                        right=right.reshape(-1, 3), down=down.reshape(-1, 3), plane_z=float(floor_z))


def _cylinder(radius: float, bottom: float, top: float, segments: int = 96) -> tuple[np.ndarray, np.ndarray]:
    angle = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])
    vertices = np.vstack([np.column_stack([ring, np.full(segments, bottom)]),
                          np.column_stack([ring, np.full(segments, top)])])
    j = np.arange(segments)
    k = (j + 1) % segments
    triangles = np.vstack([np.column_stack([j, k, j + segments]), np.column_stack([k, k + segments, j + segments])])
    return vertices, triangles


class PhotoScene:
    """The twin's mesh, the floor with markers and a backdrop, ready to be ray-cast and shaded.

    Parameters
    ----------
    mesh : the twin's labelled mesh, model frame (``label`` and ``two_sided`` face fields, vertex colours)
    markers : the printed markers on the floor
    floor_z : height of the floor the pot stands on, m (the pot's bottom)
    backdrop_radius : radius of the cylindrical wall around the scene, m
    salt : picks the procedural textures (one twin seed, one look)
    """

    def __init__(self, mesh: TriangleMesh, markers: MarkerLayout, floor_z: float, backdrop_radius: float,
                 salt: int = 0) -> None:
        self.mesh = mesh
        self.markers = markers
        self.floor_z = float(floor_z)
        self.backdrop_radius = float(backdrop_radius)
        self.salt = int(salt) & 0x7FFFFFFF
        self.labels = mesh.face_fields.get("label", np.zeros(len(mesh.triangles), np.int32)).astype(np.int8)
        self.two_sided = mesh.face_fields.get("two_sided", np.zeros(len(mesh.triangles), np.uint8)).astype(bool)
        colors = mesh.vertex_colors
        self.vertex_colors = (np.full((len(mesh.vertices), 3), 0.5, np.float32) if colors is None
                              else colors.astype(np.float32))
        self.marker_cells = np.stack([marker_cells(i) for i in markers.ids]) if len(markers.ids) else None

        self.raycaster = o3d.t.geometry.RaycastingScene()
        self.raycaster.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                                     o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
        half = 2.0 * self.backdrop_radius
        floor_vertices = np.array([[-half, -half, floor_z], [half, -half, floor_z], [half, half, floor_z],
                                   [-half, half, floor_z]], dtype=np.float32)
        self.raycaster.add_triangles(o3d.core.Tensor(floor_vertices),
                                     o3d.core.Tensor(np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)))
        wall_vertices, wall_triangles = _cylinder(self.backdrop_radius, floor_z, floor_z + 4.0)
        self.raycaster.add_triangles(o3d.core.Tensor(wall_vertices.astype(np.float32)),
                                     o3d.core.Tensor(wall_triangles.astype(np.uint32)))

    # ------------------------------------------------------------ casting

    def shade(self, origin: np.ndarray, directions: np.ndarray, pixel_step: tuple[np.ndarray, np.ndarray],
              footprint_per_t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Colours and labels of rays from one camera.

        Parameters
        ----------
        origin : (3,) camera centre, m
        directions : (N, 3) ray directions (not unit: camera-frame z = 1)
        pixel_step : the change of a direction across one ray-pixel in x and in y, two (3,) vectors
        footprint_per_t : metres an output pixel covers per unit of ray parameter (distance = t |d|)

        Returns
        -------
        rgb : (N, 3) float32 linear-ish radiance (albedo times light, about [0, 1])
        label : (N,) int8, the organ code of the twin's face hit, or :data:`NOT_TWIN`
        surface : (N,) uint8, which surface was hit: :data:`GEOMETRY_PLANT`, ``_FLOOR``, ``_BACKDROP`` or
            :data:`MISSED`
        t : (N,) float32 ray parameter of the hit (the depth along the camera's z), inf where missed
        """
        directions = np.asarray(directions, dtype=np.float32)
        rays = np.empty((len(directions), 6), dtype=np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = directions
        hits = self.raycaster.cast_rays(o3d.core.Tensor(rays))
        t = hits["t_hit"].numpy()
        geometry = hits["geometry_ids"].numpy()
        primitive = hits["primitive_ids"].numpy()
        uv = hits["primitive_uvs"].numpy()
        normals = hits["primitive_normals"].numpy()

        rgb = np.empty((len(directions), 3), dtype=np.float32)
        label = np.full(len(directions), NOT_TWIN, dtype=np.int8)
        missed = ~np.isfinite(t)
        rgb[missed] = sky(directions[missed])

        t_finite = np.where(missed, 0.0, t).astype(np.float32)
        points = origin[None, :] + t_finite[:, None] * directions
        footprint = t_finite * np.float32(footprint_per_t)
        # Face the normal towards the camera: leaves are two-sided, and it costs nothing for closed surfaces.
        flip = np.einsum("ij,ij->i", normals, directions) > 0
        normals[flip] *= -1.0

        for geometry_id, material in ((GEOMETRY_PLANT, self._plant_albedo), (GEOMETRY_FLOOR, None),
                                      (GEOMETRY_BACKDROP, self._backdrop_albedo)):
            rows = np.flatnonzero(geometry == geometry_id)
            if len(rows) == 0:
                continue
            if geometry_id == GEOMETRY_FLOOR:
                albedo = self._floor_albedo(points[rows], footprint[rows], origin, directions[rows], pixel_step)
            elif geometry_id == GEOMETRY_PLANT:
                albedo = material(points[rows], primitive[rows], uv[rows], footprint[rows])
                label[rows] = self.labels[primitive[rows]]
            else:
                albedo = material(points[rows], footprint[rows])
            rgb[rows] = albedo * lambert(normals[rows])[:, None]
        surface = np.where(missed, MISSED, geometry).astype(np.uint8)
        return rgb, label, surface, t

    def visible(self, origin: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(N,) bool: whether each world point (N, 3) is the first surface hit on the ray from ``origin``."""
        directions = (np.asarray(points, dtype=np.float64) - origin).astype(np.float32)
        rays = np.empty((len(points), 6), dtype=np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = directions
        t = self.raycaster.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        return t >= 1.0 - 1e-4  # nothing closer than the point itself (t = 1 at the point)

    def markers_in_view(self, camera_centre: np.ndarray, project) -> list[int]:
        """Ids of the markers a camera sees whole: every point of their paper's outline unoccluded and in the frame.

        ``project(points) -> (inside (N,) bool)`` tells whether points fall inside the image.
        """
        layout = self.markers
        if not len(layout.ids):
            return []
        half = 0.5 * layout.side + layout.margin
        steps = np.linspace(-1.0, 1.0, 9)
        ring = np.array([(a, b) for a in steps for b in steps if abs(a) == 1.0 or abs(b) == 1.0])
        seen = []
        for k, marker_id in enumerate(layout.ids):
            outline = (layout.centres[k][None, :] + half * ring[:, 0:1] * layout.right[k][None, :]
                       + half * ring[:, 1:2] * layout.down[k][None, :])
            points = np.vstack([outline, layout.corners()[k]])
            if project(points).all() and self.visible(camera_centre, points).all():
                seen.append(int(marker_id))
        return seen

    # ----------------------------------------------------------- materials

    def _plant_albedo(self, points: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                      footprint: np.ndarray) -> np.ndarray:
        triangles = self.mesh.triangles[faces]
        u, v = uv[:, 0:1], uv[:, 1:2]
        color = ((1.0 - u - v) * self.vertex_colors[triangles[:, 0]] + u * self.vertex_colors[triangles[:, 1]]
                 + v * self.vertex_colors[triangles[:, 2]])
        labels = self.labels[faces]
        blade = self.two_sided[faces]
        s = self.salt
        out = np.empty_like(color)

        rows = np.flatnonzero(blade)  # leaflet blades: mottling, fine grain and lighter veins
        if len(rows):
            p, f, c = points[rows], footprint[rows], color[rows]
            mottle = fbm(p, 0.016, 4, s + 11, gain=0.7, footprint=f)
            grain = fbm(p, 0.004, 2, s + 12, footprint=f)
            veins = np.maximum(ridges(p, 0.011, s + 13, footprint=f), 0.6 * ridges(p, 0.004, s + 14, footprint=f))
            yellow = np.clip(fbm(p, 0.03, 2, s + 15, footprint=f), 0.0, 1.0)[:, None]
            c = c * (1.0 + 0.45 * mottle + 0.3 * grain)[:, None]
            c = c + 0.35 * yellow * (c * np.array([1.25, 1.15, 0.55], np.float32) - c)
            out[rows] = c + (0.40 * veins)[:, None] * (np.array([0.80, 0.90, 0.55], np.float32) - c)

        rows = np.flatnonzero(~blade & ((labels == Organ.STEM) | (labels == Organ.PEDUNCLE) | (labels == Organ.LEAF)))
        if len(rows):  # stems and stalks: streaks along the axis are hard to key to 3D; use fine speckle
            p, f, c = points[rows], footprint[rows], color[rows]
            out[rows] = c * (1.0 + 0.45 * fbm(p, 0.008, 3, s + 21, gain=0.7, footprint=f)
                             + 0.25 * fbm(p, 0.002, 2, s + 22, footprint=f))[:, None]

        rows = np.flatnonzero(labels == Organ.FRUIT)
        if len(rows):  # fruit: gentle blotches and pale speckles
            p, f, c = points[rows], footprint[rows], color[rows]
            speck = np.clip(3.0 * fbm(p, 0.0025, 2, s + 32, footprint=f) - 1.6, 0.0, 1.0)
            c = c * (1.0 + 0.25 * fbm(p, 0.012, 3, s + 31, gain=0.7, footprint=f))[:, None]
            out[rows] = c + (0.35 * speck)[:, None] * (0.9 - c)

        rows = np.flatnonzero(labels == Organ.BACKGROUND)
        if len(rows):  # soil (the disk at z = 0) is granular, the pot or slab mottled
            p, f, c = points[rows], footprint[rows], color[rows]
            soil = np.abs(p[:, 2]) < 1e-4
            granular = fbm(p, 0.008, 4, s + 41, gain=0.7, footprint=f)
            mottled = fbm(p, 0.03, 5, s + 42, gain=0.7, footprint=f)
            out[rows] = c * np.where(soil, 1.0 + 0.7 * granular, 1.0 + 0.35 * mottled)[:, None]

        rows = np.flatnonzero(~blade & (labels == Organ.FLOWER))
        if len(rows):
            out[rows] = color[rows]
        return np.clip(out, 0.0, 1.0)

    def _floor_base(self, points: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        """Wooden planks along x: a tint per plank, grain, blotches of noise, dark seams (2D noise on the plane)."""
        s = self.salt
        xy = np.ascontiguousarray(points[:, :2], dtype=np.float32)
        plank = np.floor(xy[:, 1] / PLANK_WIDTH).astype(np.int64)
        tint = 1.0 + 0.12 * lattice_hash(plank, plank * 0, plank * 0, s + 51)
        grain = fbm(xy * np.array([0.12, 1.0], np.float32), 0.006, 3, s + 52, footprint=footprint)  # along x
        blotch = fbm(xy, 0.04, 5, s + 53, gain=0.7, footprint=footprint)
        offset = np.abs(xy[:, 1] - (plank + 0.5) * PLANK_WIDTH) / (0.5 * PLANK_WIDTH)
        seam_width = np.maximum(0.012, 1.5 * footprint / PLANK_WIDTH)
        seam = np.clip((offset - (1.0 - seam_width)) / seam_width, 0.0, 1.0)
        shade = tint * (1.0 + 0.2 * grain + 0.4 * blotch) * (1.0 - 0.55 * seam)
        return np.clip(FLOOR_COLOR[None, :] * shade[:, None], 0.0, 1.0)

    def _paper(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For floor points (N, 3): which marker sheet each lies on (-1: none) and the printed albedo there."""
        layout = self.markers
        sheet = np.full(len(points), -1, dtype=np.int64)
        value = np.zeros(len(points), dtype=np.float32)
        if self.marker_cells is None:
            return sheet, value
        half_paper = 0.5 * layout.side + layout.margin
        cell = layout.side / MARKER_CELLS
        for k in range(len(layout.ids)):
            offset = points[:, :2] - layout.centres[k, :2]
            x = offset @ layout.right[k, :2] + 0.5 * layout.side  # from the marker's left edge
            y = offset @ layout.down[k, :2] + 0.5 * layout.side  # from its top edge
            on_paper = (np.abs(x - 0.5 * layout.side) <= half_paper) & (np.abs(y - 0.5 * layout.side) <= half_paper)
            if not on_paper.any():
                continue
            sheet[on_paper] = k
            column = np.floor(x[on_paper] / cell).astype(np.int64)
            row = np.floor(y[on_paper] / cell).astype(np.int64)
            inside = (column >= 0) & (column < MARKER_CELLS) & (row >= 0) & (row < MARKER_CELLS)
            white = np.ones(len(column), dtype=bool)
            white[inside] = self.marker_cells[k][row[inside], column[inside]]
            value[on_paper] = np.where(white, PAPER_WHITE, INK_BLACK)
        return sheet, value

    def _floor_albedo(self, points: np.ndarray, footprint: np.ndarray, origin: np.ndarray, directions: np.ndarray,
                      pixel_step: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        albedo = self._floor_base(points, footprint)
        layout = self.markers
        if self.marker_cells is None:
            return albedo
        # Rays near a sheet: sample the print K x K times across the ray's pixel (the floor is a plane, so no casting).
        reach = np.sqrt(2.0) * (0.5 * layout.side + layout.margin) + 2.0 * footprint
        near = np.zeros(len(points), dtype=bool)
        for centre in layout.centres:
            near |= (points[:, 0] - centre[0]) ** 2 + (points[:, 1] - centre[1]) ** 2 <= reach ** 2
        near = np.flatnonzero(near)
        if len(near) == 0:
            return albedo
        k = MARKER_SUBSAMPLES
        offsets = (np.arange(k) + 0.5) / k - 0.5
        du, dv = pixel_step
        coverage = np.zeros(len(near), dtype=np.float32)
        printed = np.zeros(len(near), dtype=np.float32)
        for a in offsets:
            for b in offsets:
                d = directions[near] + a * du + b * dv
                t = (self.floor_z - origin[2]) / d[:, 2]
                sub = origin[None, :] + t[:, None] * d
                sheet, value = self._paper(sub)
                on = sheet >= 0
                coverage += on
                printed += np.where(on, value, 0.0)
        coverage /= k * k
        printed /= k * k
        gray = np.repeat(printed[:, None], 3, axis=1)
        albedo[near] = gray + (1.0 - coverage)[:, None] * albedo[near]
        return albedo

    def _backdrop_albedo(self, points: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        """A painted wall: large soft colour patches and plaster grain (2D noise on the unrolled cylinder)."""
        s = self.salt
        unrolled = np.column_stack([self.backdrop_radius * np.arctan2(points[:, 1], points[:, 0]),
                                    points[:, 2]]).astype(np.float32)
        patches = np.stack([fbm(unrolled, 0.35, 2, s + 61 + k, footprint=footprint) for k in range(3)], axis=1)
        grain = fbm(unrolled, 0.04, 4, s + 64, gain=0.7, footprint=footprint)
        color = BACKDROP_COLOR[None, :] * (1.0 + 0.2 * patches + 0.4 * grain[:, None])
        return np.clip(color, 0.0, 1.0)


def lambert(normals: np.ndarray) -> np.ndarray:
    """Irradiance factor (N,) for unit normals (N, 3) facing the viewer: hemispherical ambient plus :data:`LIGHTS`."""
    light = AMBIENT * (0.8 + 0.2 * normals[:, 2])
    for direction, intensity in LIGHTS:
        d = np.asarray(direction, dtype=np.float32)
        d = d / np.linalg.norm(d)
        light = light + intensity * np.clip(normals @ d, 0.0, None)
    return light.astype(np.float32)


def sky(directions: np.ndarray) -> np.ndarray:
    """Colour (N, 3) of rays that leave the scene: a pale gradient, brighter upwards."""
    up = directions[:, 2] / np.sqrt(np.einsum("ij,ij->i", directions, directions) + 1e-12)
    return SKY_COLOR[None, :] * (0.85 + 0.15 * up)[:, None]
