"""The geometry of a plant: axes, blades and fruit built from :class:`~phenomvs.synth.params.PlantParams`.

This is the *model* the ground truth is measured on. Axes are dense
polylines, leaflet blades and fruit are analytic surfaces (meshing only
samples them). Model frame: metres, z up, the soil surface (or the slab's
top) is z = 0 and the stem leaves it at the origin.

Definitions the traits rely on
------------------------------
node
    where a petiole's axis meets the main stem's axis: the first point of
    the leaf's axis. The stem base (z = 0) is not a node; there is one leaf
    per node, leaf k at node k, bottom up. Trusses leave the stem between
    nodes and make no node.
leaf base
    where the leaf's axis leaves the stem's surface (``exit_arc`` along it);
    the leaf's length and its inclination are measured from there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phenomvs.synth.curves import Polyline, direction_from_angles, integrate_directions, unit
from phenomvs.synth.params import (
    FruitParams,
    LeafletParams,
    LeafParams,
    PlantParams,
    PotParams,
    SlabParams,
    StemParams,
    TrussParams,
)

UP = np.array([0.0, 0.0, 1.0])
#: Vertex spacing of the dense axes, m.
AXIS_STEP = 1e-3
#: Leaves keep this far above the support's top (pot rim or slab), m: their droop eases where needed.
FLOOR_CLEARANCE = 0.01
#: How far pedicels hang out from the vertical, degrees.
PEDICEL_ANGLE = 40.0
#: The petiole's first stretch, whose chord gives the leaf's inclination and azimuth, m.
INCLINATION_CHORD = 0.05


# ------------------------------------------------------------------- stem


@dataclass(frozen=True)
class StemGeometry:
    """The main stem: its axis from the soil to the shoot tip and its radius along it.

    Attributes
    ----------
    axis : Polyline from (0, 0, 0) to the shoot tip, vertices about 0.5 mm apart
    node_arcs : (n,) arc position of each node on the axis, m, bottom up
    params : the stem's parameters (for the axis' exact tangent)
    """

    axis: Polyline
    node_arcs: np.ndarray
    params: StemParams

    @property
    def radius_base(self) -> float:
        return self.params.radius_base

    @property
    def radius_top(self) -> float:
        return self.params.radius_top

    @property
    def dome_length(self) -> float:
        """Length of the round cap that closes the shoot tip, m."""
        return 0.6 * self.radius_top

    @property
    def nodes(self) -> np.ndarray:
        """(n, 3) node positions on the stem axis, bottom up."""
        return self.axis.at(self.node_arcs)

    def tangent_at(self, s: np.ndarray | float) -> np.ndarray:
        """Exact unit tangents (..., 3) of the stem axis at arc positions ``s``; vertical at the soil."""
        s = np.asarray(s, dtype=np.float64)
        z = np.interp(s.ravel(), self.axis.arc, self.axis.points[:, 2])
        tangent = np.column_stack([_stem_slope(self.params, z), np.ones_like(z)])
        return (tangent / np.linalg.norm(tangent, axis=1, keepdims=True)).reshape(s.shape + (3,))

    def radius_at(self, s: np.ndarray | float) -> np.ndarray:
        """Stem radius (m) at arc positions ``s``.

        Tapers from the base to the top node, narrows a little more up to the
        shoot tip and closes there in a round dome.
        """
        s = np.asarray(s, dtype=np.float64)
        top, tip = self.node_arcs[-1], self.axis.length
        lower = self.radius_top + (self.radius_base - self.radius_top) * np.clip(1.0 - s / top, 0.0, 1.0) ** 1.5
        upper = self.radius_top * (1.0 - 0.4 * np.clip((s - top) / (tip - top), 0.0, 1.0))
        radius = np.where(s <= top, lower, upper)
        dome = self.dome_length
        into_dome = np.clip((s - (tip - dome)) / dome, 0.0, 1.0)
        return radius * np.sqrt(1.0 - into_dome**2)


def build_stem(params: StemParams) -> StemGeometry:
    """The stem axis ``(x(z), y(z), z)``, cut at the arc length the parameters add up to."""
    node_arcs = params.hypocotyl + np.concatenate([[0.0], np.cumsum(params.internodes)])
    total = node_arcs[-1] + params.apex
    z = np.arange(0.0, total + 1e-3, 5e-4)  # the axis rises at least as fast as its arc grows
    centre = np.column_stack([_stem_offset(params, z), z])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centre, axis=0), axis=1))])
    keep = arc < total
    tip = np.array([np.interp(total, arc, centre[:, i]) for i in range(3)])
    axis = Polyline(np.vstack([centre[keep], tip]))
    return StemGeometry(axis=axis, node_arcs=node_arcs, params=params)


_LEAN_ONSET = 0.05  # m: the lean builds up over the first few centimetres


def _stem_offset(params: StemParams, z: np.ndarray) -> np.ndarray:
    """Sideways offset (K, 2) of the stem axis at heights z (K,): a lean plus gentle bends, flat at z = 0."""
    lean = np.asarray(params.lean)[None, :] * (z**2 / (z + _LEAN_ONSET))[:, None]
    phase = 2.0 * np.pi * z[:, None] / params.bend_wavelengths[None, :]
    bends = params.bend_amplitudes[None, :] * (1.0 - np.cos(phase))
    return lean + bends @ _bend_directions(params)


def _stem_slope(params: StemParams, z: np.ndarray) -> np.ndarray:
    """Derivative (K, 2) of :func:`_stem_offset` with respect to z; zero at z = 0."""
    lean = np.asarray(params.lean)[None, :] * ((z**2 + 2.0 * z * _LEAN_ONSET) / (z + _LEAN_ONSET) ** 2)[:, None]
    wavenumber = 2.0 * np.pi / params.bend_wavelengths[None, :]
    bends = params.bend_amplitudes[None, :] * wavenumber * np.sin(wavenumber * z[:, None])
    return lean + bends @ _bend_directions(params)


def _bend_directions(params: StemParams) -> np.ndarray:
    """(B, 2) unit vectors of the bends' directions."""
    directions = np.radians(params.bend_directions)
    return np.column_stack([np.cos(directions), np.sin(directions)])


# ------------------------------------------------------------------ leaves


@dataclass(frozen=True)
class Blade:
    """A leaflet blade: a curved ovate surface, zero thickness.

    ``surface(u, v)`` maps u in [0, 1] (base to tip along the midrib) and
    v in [-1, 1] (across) to points. The midrib runs along ``direction``,
    curls down along ``-normal``; the blade is widest at a third of its
    length, pointed at the tip, and its edges bend by ``cupping``.
    """

    origin: np.ndarray  #: (3,) base of the midrib
    direction: np.ndarray  #: (3,) unit, along the midrib at the base
    lateral: np.ndarray  #: (3,) unit, across the blade
    normal: np.ndarray  #: (3,) unit, the upper (adaxial) side
    length: float
    width: float
    curl: float
    cupping: float

    def half_width(self, u: np.ndarray) -> np.ndarray:
        """Half the blade's width (m) at u: ovate, ``u^0.6 (1 - u)^1.2`` scaled to peak at width/2."""
        u = np.clip(u, 0.0, 1.0)
        peak_u = 0.6 / 1.8
        peak = peak_u**0.6 * (1.0 - peak_u) ** 1.2
        return 0.5 * self.width * u**0.6 * (1.0 - u) ** 1.2 / peak

    def surface(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Points (..., 3) of the blade at parameters u, v (broadcast)."""
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        across = v * self.half_width(u)
        along = self.length * u
        drop = self.curl * self.length * u**2 + self.cupping * np.abs(across) * np.abs(v)
        return (self.origin + along[..., None] * self.direction + across[..., None] * self.lateral
                - drop[..., None] * self.normal)

    def midrib(self, samples: int = 400) -> Polyline:
        return Polyline(self.surface(np.linspace(0.0, 1.0, samples), 0.0))


@dataclass(frozen=True)
class LeafGeometry:
    """A compound leaf as built.

    Attributes
    ----------
    id : 1-based, bottom up (= its node)
    axis : Polyline of petiole + rachis from the node (on the stem axis) to the terminal leaflet's base
    exit_arc : arc position on ``axis`` where it leaves the stem's surface, m
    axis_radius : radius of the petiole at the stem, m
    blades : lateral leaflets, then the terminal one last
    color : (3,) RGB of the blades
    """

    id: int
    axis: Polyline
    exit_arc: float
    axis_radius: float
    blades: tuple[Blade, ...]
    color: tuple[float, float, float]

    @property
    def node(self) -> int:
        return self.id

    @property
    def dome_length(self) -> float:
        """Length of the round cap that closes the rachis at its end, m."""
        return 0.4 * self.axis_radius

    def radius_at(self, s: np.ndarray | float) -> np.ndarray:
        """Petiole/rachis radius (m) at arc positions ``s``: tapers to 40 % at the end, closed in a dome."""
        return _axis_radius(np.asarray(s, dtype=np.float64), self.axis.length, self.axis_radius)

    @property
    def tip(self) -> np.ndarray:
        """(3,) tip of the terminal leaflet."""
        return self.blades[-1].surface(1.0, 0.0)

    @property
    def length(self) -> float:
        """Arc length from the leaf base on the stem surface to the terminal leaflet's tip, m."""
        return self.axis.length - self.exit_arc + self.blades[-1].midrib().length

    def base_chord(self) -> np.ndarray:
        """The petiole's first 5 cm from the stem surface (or all of the axis if shorter), as a (3,) vector."""
        start = self.exit_arc
        stop = min(start + INCLINATION_CHORD, self.axis.length)
        return self.axis.at(stop) - self.axis.at(start)


def build_leaf(leaf_id: int, params: LeafParams, stem: StemGeometry, floor: float) -> LeafGeometry:
    """The leaf at node ``leaf_id``, its droop eased where it would sink below ``floor`` (m)."""
    node_arc = stem.node_arcs[leaf_id - 1]
    node, stem_tangent = stem.axis.at(node_arc), stem.tangent_at(node_arc)
    stem_radius = float(stem.radius_at(node_arc))
    for ease in (1.0, 0.75, 0.5, 0.25, 0.0):
        axis = _leaf_axis(node, params, params.droop * ease)
        blades = tuple(_blade(axis, params.axis_radius, leaflet) for leaflet in params.leaflets)
        if _lowest_point(axis, blades) >= floor:
            break
    return LeafGeometry(
        id=leaf_id,
        axis=axis,
        exit_arc=_exit_arc(axis, node, stem_tangent, stem_radius),
        axis_radius=params.axis_radius,
        blades=blades,
        color=params.color,
    )


def _leaf_axis(node: np.ndarray, params: LeafParams, droop: float) -> Polyline:
    """Petiole and rachis: leaves the node at the inclination, bends down (gravity) and a little sideways."""
    count = max(20, int(np.ceil(params.axis_length / AXIS_STEP)) + 1)
    t = np.linspace(0.0, 1.0, count)
    elevation = np.radians(90.0 - params.inclination - droop * t**1.6)
    azimuth = np.radians(params.azimuth + params.lateral_bend * t)
    return integrate_directions(node, direction_from_angles(azimuth, elevation), params.axis_length / (count - 1))


def _axis_radius(s: np.ndarray, length: float, base_radius: float) -> np.ndarray:
    """Petiole radius at arc s, tapering to 40 % at the rachis end and closed there in a short dome."""
    radius = base_radius * (1.0 - 0.6 * np.clip(s / length, 0.0, 1.0))
    dome = 0.4 * base_radius
    into_dome = np.clip((s - (length - dome)) / dome, 0.0, 1.0)
    return radius * np.sqrt(1.0 - into_dome**2)


def _exit_arc(axis: Polyline, node: np.ndarray, stem_tangent: np.ndarray, stem_radius: float) -> float:
    """Arc position where the leaf axis gets ``stem_radius`` away from the stem's (locally straight) axis."""
    distance = np.linalg.norm(np.cross(axis.points - node, stem_tangent), axis=1)
    outside = int(np.argmax(distance >= stem_radius))
    if outside == 0:
        return 0.0
    d0, d1 = distance[outside - 1], distance[outside]
    s0, s1 = axis.arc[outside - 1], axis.arc[outside]
    return float(s0 + (stem_radius - d0) / (d1 - d0) * (s1 - s0))


def _blade(axis: Polyline, axis_radius: float, leaflet: LeafletParams) -> Blade:
    """Place a leaflet on the rachis: its midrib at ``angle`` to the rachis, in the leaf's plane, tilted down."""
    s = leaflet.position * axis.length
    tangent = axis.tangent_at(s)
    # The leaf's plane holds the rachis and the horizontal; its upper side faces up.
    up = UP - (UP @ tangent) * tangent
    up = unit(up) if np.linalg.norm(up) > 1e-6 else unit(np.cross(tangent, [1.0, 0.0, 0.0]))
    left = np.cross(up, tangent)
    angle, tilt = np.radians(leaflet.angle), np.radians(leaflet.tilt)
    direction = unit(np.cos(angle) * tangent + leaflet.side * np.sin(angle) * left - np.sin(tilt) * up)
    lateral = unit(np.cross(up, direction))
    normal = np.cross(direction, lateral)
    roll = np.radians(leaflet.roll)
    lateral, normal = np.cos(roll) * lateral + np.sin(roll) * normal, np.cos(roll) * normal - np.sin(roll) * lateral
    # Lateral leaflets start on the rachis surface; the terminal one where the rachis ends.
    offset = 0.0 if leaflet.side == 0 else float(_axis_radius(np.asarray(s), axis.length, axis_radius))
    return Blade(
        origin=axis.at(s) + offset * direction,
        direction=direction,
        lateral=lateral,
        normal=normal,
        length=leaflet.length,
        width=leaflet.width,
        curl=leaflet.curl,
        cupping=leaflet.cupping,
    )


def _lowest_point(axis: Polyline, blades: tuple[Blade, ...]) -> float:
    u, v = np.meshgrid(np.linspace(0.0, 1.0, 9), np.linspace(-1.0, 1.0, 5), indexing="ij")
    lowest_blade = min(float(blade.surface(u, v)[..., 2].min()) for blade in blades)
    return min(float(axis.points[:, 2].min()), lowest_blade)


# ------------------------------------------------------------------ fruit


@dataclass(frozen=True)
class FruitGeometry:
    """A tomato: an ellipsoid hanging from its pedicel.

    Attributes
    ----------
    id : 1-based; trusses bottom up, within a truss from the stem outwards
    center : (3,) m
    axes : (3, 3) rows are unit axes: two transverse ones, then the vertical
        axis (pointing from the pedicel to the blossom end)
    semi_axes : (3,) semi-axis lengths along ``axes``, m
    ripeness : 0 green .. 1 red
    """

    id: int
    center: np.ndarray
    axes: np.ndarray
    semi_axes: np.ndarray
    ripeness: float

    @property
    def vertical_diameter(self) -> float:
        return float(2.0 * self.semi_axes[2])

    @property
    def transverse_diameter(self) -> float:
        return float(2.0 * self.semi_axes[:2].max())


@dataclass(frozen=True)
class TrussGeometry:
    """A truss as built: its axis from the stem axis, straight pedicels, the fruit.

    Attributes
    ----------
    axis : Polyline of the peduncle and the truss' rachis, from the stem axis
    radius : peduncle radius at the stem, m (tapers to 60 % at the end)
    pedicels : straight, from the axis to each fruit's top
    fruits : proximal to distal
    """

    axis: Polyline
    radius: float
    pedicels: tuple[Polyline, ...]
    fruits: tuple[FruitGeometry, ...]

    @property
    def pedicel_radius(self) -> float:
        return 0.45 * self.radius

    @property
    def dome_length(self) -> float:
        """Length of the round cap that closes the truss' end, m."""
        return 0.6 * self.radius

    def radius_at(self, s: np.ndarray | float) -> np.ndarray:
        """Radius (m) of the truss axis at arc positions ``s``."""
        s = np.asarray(s, dtype=np.float64)
        length = self.axis.length
        into_dome = np.clip((s - (length - self.dome_length)) / self.dome_length, 0.0, 1.0)
        return self.radius * (1.0 - 0.4 * np.clip(s / length, 0.0, 1.0)) * np.sqrt(1.0 - into_dome**2)


def build_truss(params: TrussParams, stem: StemGeometry, first_fruit_id: int) -> TrussGeometry:
    """The truss leaves the internode above ``params.node``; it arches out and hangs under its fruit."""
    lower, upper = stem.node_arcs[params.node - 1], stem.node_arcs[params.node]
    origin = stem.axis.at(lower + params.position * (upper - lower))
    diameters = np.array([fruit.transverse_diameter for fruit in params.fruits])
    spacing = 0.55 * (diameters[1:] + diameters[:-1])  # alternate sides give the fruit room
    attach_arcs = params.peduncle_length + np.concatenate([[0.0], np.cumsum(spacing)])
    length = attach_arcs[-1] + 0.005

    count = int(np.ceil(length / AXIS_STEP)) + 1
    t = np.linspace(0.0, 1.0, count)
    directions = direction_from_angles(np.radians(params.azimuth), np.radians(35.0 - 75.0 * t))
    axis = integrate_directions(origin, directions, length / (count - 1))

    pedicels, fruits = [], []
    for index, (fruit, arc) in enumerate(zip(params.fruits, attach_arcs)):
        pedicel, geometry = _hang_fruit(axis, arc, fruit, first_fruit_id + index)
        pedicels.append(pedicel)
        fruits.append(geometry)
    return TrussGeometry(axis=axis, radius=params.radius, pedicels=tuple(pedicels), fruits=tuple(fruits))


def _hang_fruit(axis: Polyline, arc: float, fruit: FruitParams, fruit_id: int) -> tuple[Polyline, FruitGeometry]:
    attach, tangent = axis.at(arc), axis.tangent_at(arc)
    side = unit(np.cross(UP, tangent))
    angle = np.radians(PEDICEL_ANGLE)
    hang = unit(-np.cos(angle) * UP + fruit.side * np.sin(angle) * side)
    pedicel_end = attach + fruit.pedicel_length * hang
    # Transverse axes: any orthonormal pair across ``hang``, turned by the fruit's spin.
    first = unit(np.cross(hang, tangent))
    second = np.cross(hang, first)
    spin = np.radians(fruit.spin)
    first, second = np.cos(spin) * first + np.sin(spin) * second, np.cos(spin) * second - np.sin(spin) * first
    radius = 0.5 * fruit.transverse_diameter
    semi_axes = np.array([radius, radius * fruit.eccentricity, 0.5 * fruit.vertical_diameter])
    geometry = FruitGeometry(
        id=fruit_id,
        center=pedicel_end + semi_axes[2] * hang,
        axes=np.vstack([first, second, hang]),
        semi_axes=semi_axes,
        ripeness=fruit.ripeness,
    )
    return Polyline(np.vstack([attach, pedicel_end])), geometry


# ------------------------------------------------------------------ plant


@dataclass(frozen=True)
class PlantModel:
    """A built plant: parameters and geometry."""

    params: PlantParams
    stem: StemGeometry
    leaves: tuple[LeafGeometry, ...]
    trusses: tuple[TrussGeometry, ...]

    @property
    def support(self) -> PotParams | SlabParams:
        return self.params.support

    @property
    def fruits(self) -> tuple[FruitGeometry, ...]:
        return tuple(fruit for truss in self.trusses for fruit in truss.fruits)


def build_plant(params: PlantParams) -> PlantModel:
    """Build the geometry of a plant; deterministic."""
    stem = build_stem(params.stem)
    floor = params.support.top + FLOOR_CLEARANCE
    leaves = tuple(build_leaf(k, leaf, stem, floor) for k, leaf in enumerate(params.leaves, start=1))
    trusses, next_id = [], 1
    for truss in params.trusses:
        trusses.append(build_truss(truss, stem, next_id))
        next_id += len(truss.fruits)
    return PlantModel(params=params, stem=stem, leaves=leaves, trusses=tuple(trusses))
