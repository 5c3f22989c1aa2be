"""Parameters of one tomato plant at one moment: what :func:`~phenomvs.synth.plant.build_plant` draws.

A :class:`PlantParams` fixes the plant completely: building it has no
randomness left. Lengths are metres, angles degrees, colours RGB in [0, 1].
:func:`phenomvs.synth.growth.stage_params` makes them for a growth stage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StemParams:
    """The main stem, a tapering tube from the soil (z = 0) to the shoot tip.

    Attributes
    ----------
    hypocotyl : arc length from the soil to node 1, m
    internodes : (n - 1,) arc lengths from node k to node k + 1, bottom up, m
    apex : arc length from the top node to the shoot tip, m
    radius_base, radius_top : stem radius at the soil and at the top node, m
    lean : (2,) the slope (dx/dz, dy/dz) the stem tends to far from the base
    bend_amplitudes, bend_wavelengths, bend_directions : (B,) each
        gentle bends: sideways offsets ``a * (1 - cos(2 pi z / wavelength))``
        (m, m, direction in degrees from +x). Lean and bends have zero slope
        at z = 0, so the stem leaves the soil vertically.
    """

    hypocotyl: float
    internodes: np.ndarray
    apex: float
    radius_base: float
    radius_top: float
    lean: tuple[float, float]
    bend_amplitudes: np.ndarray
    bend_wavelengths: np.ndarray
    bend_directions: np.ndarray

    @property
    def node_number(self) -> int:
        return len(self.internodes) + 1


@dataclass(frozen=True)
class LeafletParams:
    """One leaflet blade of a compound leaf.

    Attributes
    ----------
    position : where it sits on the leaf axis, as a fraction of the axis length (1 = the end, the terminal leaflet)
    side : +1 left, -1 right of the rachis (seen from above, looking to the tip), 0 terminal
    length, width : blade length (base to tip along the midrib) and largest width, m
    angle : angle between the midrib and the rachis, degrees
    tilt : how far the midrib points below the leaf plane, degrees
    roll : rotation of the blade about its midrib, degrees
    curl : downward bend of the midrib, tip offset as a fraction of the length
    cupping : bend across the blade, edge offset as a fraction of the half-width (positive: edges down)
    """

    position: float
    side: int
    length: float
    width: float
    angle: float
    tilt: float
    roll: float
    curl: float
    cupping: float


@dataclass(frozen=True)
class LeafParams:
    """A compound leaf: a petiole that continues as the rachis, leaflet pairs and a terminal leaflet.

    Attributes
    ----------
    azimuth : direction the petiole leaves the stem, degrees from +x counter-clockwise
    inclination : angle of the petiole at its base from the vertical, degrees
    droop : how far gravity bends the axis down from base to tip, degrees of elevation
    lateral_bend : sideways turn of the axis from base to tip, degrees
    length : nominal leaf length, axis plus terminal leaflet, m
    axis_radius : petiole radius at the stem, m (the rachis tapers to 40 % of it)
    leaflets : the lateral leaflets bottom to top, then the terminal one
    color : (3,) RGB of the blades
    """

    azimuth: float
    inclination: float
    droop: float
    lateral_bend: float
    length: float
    axis_radius: float
    leaflets: tuple[LeafletParams, ...]
    color: tuple[float, float, float]

    @property
    def terminal(self) -> LeafletParams:
        return self.leaflets[-1]

    @property
    def axis_length(self) -> float:
        """Petiole plus rachis, m: the leaf length less the terminal leaflet."""
        return self.length - self.terminal.length


@dataclass(frozen=True)
class FruitParams:
    """One tomato on its pedicel; an ellipsoid.

    Attributes
    ----------
    transverse_diameter : largest diameter across the vertical axis, m
    shape_index : vertical diameter / transverse diameter (tomatoes: 0.75 to 1.0)
    eccentricity : smaller transverse diameter / larger one, <= 1
    ripeness : 0 green .. 0.5 orange .. 1 red
    pedicel_length : m
    side : +1 or -1, which side of the truss axis the fruit hangs on
    spin : rotation of the transverse axes about the vertical axis, degrees
    """

    transverse_diameter: float
    shape_index: float
    eccentricity: float
    ripeness: float
    pedicel_length: float
    side: int
    spin: float

    @property
    def vertical_diameter(self) -> float:
        return self.transverse_diameter * self.shape_index


@dataclass(frozen=True)
class TrussParams:
    """A fruit truss: a peduncle from the stem between two nodes, fruits on pedicels along it.

    Attributes
    ----------
    node : the truss leaves the internode above this node (1-based)
    position : where along that internode, fraction of its arc length
    azimuth : direction it leaves the stem, degrees from +x
    peduncle_length : from the stem to the first pedicel, m
    radius : peduncle radius, m
    fruits : proximal (nearest the stem) to distal
    """

    node: int
    position: float
    azimuth: float
    peduncle_length: float
    radius: float
    fruits: tuple[FruitParams, ...]


@dataclass(frozen=True)
class PotParams:
    """A round pot, slightly conical, the soil surface a disk at z = 0.

    Attributes
    ----------
    top_radius, bottom_radius : outer radius at the rim and at the bottom, m
    depth : from the soil surface down to the pot's bottom, m
    rim_height : how far the rim stands above the soil, m
    wall : wall thickness at the rim, m
    color : (3,) RGB of the pot
    """

    top_radius: float
    bottom_radius: float
    depth: float
    rim_height: float
    wall: float
    color: tuple[float, float, float]

    @property
    def top(self) -> float:
        """Height of the highest point of the support, m."""
        return self.rim_height


@dataclass(frozen=True)
class SlabParams:
    """A substrate slab (rock wool in plastic), a box whose top is z = 0, the plant at its centre.

    Attributes
    ----------
    length, width, height : along x, along y, vertical, m
    color : (3,) RGB of the wrapping
    """

    length: float
    width: float
    height: float
    color: tuple[float, float, float]

    @property
    def top(self) -> float:
        return 0.0


@dataclass(frozen=True)
class PlantParams:
    """Everything that fixes one plant at one growth stage."""

    stage: int
    stem: StemParams
    leaves: tuple[LeafParams, ...]  #: one per node, bottom up
    trusses: tuple[TrussParams, ...]  #: bottom up
    support: PotParams | SlabParams

    @property
    def node_number(self) -> int:
        return self.stem.node_number
