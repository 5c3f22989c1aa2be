"""How a tomato plant grows from a seedling to a fruiting plant, in seven weekly stages.

A plant is drawn once, as a :class:`Genotype` (every random choice about it,
in a fixed order and of a fixed size), and then *developed* to a stage. So
the same random stream gives the same plant at every stage: stage 5 of a
seed is stage 4 of that seed a week later, with the old internodes, leaves
and azimuths where they were, grown a little. The stages are one week apart,
like the weekly captures of the 3DPhenoMVS paper:

=====  =========  ==============  ==========================================
stage  nodes      height          what is there
=====  =========  ==============  ==========================================
1      3          8.5 - 12 cm     seedling, three small leaves, 8 cm pot
2      6          ~ 25 cm
3      9 - 10     ~ 50 cm         first big leaves; now in a 28 cm pot or on a slab
4      12 - 13    ~ 75 cm         no fruit yet (a truss is built once it carries fruit)
5      15 - 17    ~ 1.0 m         first truss with green fruit
6      18 - 20    ~ 1.2 m
7      21 - 23    1.3 - 1.8 m     three or four trusses, the lowest ripening
=====  =========  ==============  ==========================================

Development is counted in plastochrons, the time between two new nodes
(about a third of a week): a node's *age* is how many nodes appeared above
it. Internodes, leaves and fruit expand along logistic curves of their age;
the first leaves and internodes of a plant stay smaller (juvenile), the
youngest leaves at the apex are still expanding.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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

#: The growth stages, one week apart.
STAGES = tuple(range(1, 8))
#: Nodes of a stage-1 seedling.
SEEDLING_NODES = 3
#: Sizes of the genotype's arrays: no plant ever has more.
MAX_NODES = 32
MAX_LEAFLET_PAIRS = 4
MAX_TRUSSES = 8
MAX_FRUITS = 6
#: Leaves between two trusses on the sympodial tomato stem.
TRUSS_INTERVAL = 3
#: A truss carries fruit (>= 20 mm) from this many plastochrons after its node appeared.
FRUIT_SET_AGE = 5

_LEAF_YOUNG = np.array([0.45, 0.64, 0.22])  # light yellow-green of an expanding leaf
_LEAF_OLD = np.array([0.17, 0.38, 0.12])  # dark green of a mature one
_POT_COLORS = (
    (0.70, 0.36, 0.22),  # terracotta
    (0.09, 0.09, 0.10),  # black plastic
    (0.46, 0.47, 0.49),  # grey plastic
)
_SLAB_COLOR = (0.86, 0.86, 0.83)  # white wrapping foil


@dataclass(frozen=True)
class Genotype:
    """Every random choice about one plant, independent of its stage.

    Scalars are physical (SI); ``*_noise`` arrays are standard normal draws
    (or uniform in [0, 1) where named ``*_uniform``) that :func:`develop`
    scales, one row per node, truss or fruit.
    """

    node_rate: float  #: new nodes per week (stage)
    hypocotyl: float  #: mature length soil to node 1, m
    internode_scale: float  #: mature length of the upper internodes, m
    stem_thickness: float  #: factor on the stem radius
    lean: np.ndarray  #: (2,) asymptotic slope of the stem
    bend_amplitudes: np.ndarray  #: (2,) m
    bend_wavelengths: np.ndarray  #: (2,) m
    bend_directions: np.ndarray  #: (2,) degrees
    phyllotaxy_start: float  #: azimuth of leaf 1, degrees
    phyllotaxy_turn: float  #: divergence angle, signed (+: counter-clockwise spiral), degrees
    leaf_size: float  #: mature length of the largest leaves, m
    internode_noise: np.ndarray  #: (MAX_NODES,)
    leaf_noise: np.ndarray  #: (MAX_NODES, 6): length, inclination, droop, bend, colour, azimuth
    leaflet_noise: np.ndarray  #: (MAX_NODES, 2 * MAX_LEAFLET_PAIRS + 1, 7)
    first_truss: int  #: node below the first truss
    truss_uniform: np.ndarray  #: (MAX_TRUSSES, 4): fruit count, position, azimuth, peduncle
    fruit_size: float  #: mature transverse diameter, m
    fruit_noise: np.ndarray  #: (MAX_TRUSSES, MAX_FRUITS, 5): size, shape, eccentricity, ripeness, pedicel
    fruit_spin: np.ndarray  #: (MAX_TRUSSES, MAX_FRUITS) degrees
    on_slab: bool  #: grown on a substrate slab rather than in a pot
    pot_color: tuple[float, float, float]
    pot_scale: float  #: factor on the big pot's size


def draw_genotype(rng: np.random.Generator) -> Genotype:
    """Draw a plant. The number and order of draws never depend on a stage."""
    vigour = float(np.clip(rng.normal(1.0, 0.05), 0.9, 1.1))
    return Genotype(
        node_rate=float(rng.uniform(3.0, 3.4)),
        hypocotyl=float(rng.uniform(0.055, 0.07)),
        internode_scale=0.080 * vigour,
        stem_thickness=float(np.clip(rng.normal(1.0, 0.07), 0.85, 1.15)),
        lean=rng.normal(0.0, 0.035, 2),
        bend_amplitudes=rng.uniform(0.004, 0.015, 2),
        bend_wavelengths=rng.uniform(0.5, 1.4, 2),
        bend_directions=rng.uniform(0.0, 360.0, 2),
        phyllotaxy_start=float(rng.uniform(0.0, 360.0)),
        # Tomato leaves spiral at about the golden angle; either hand occurs.
        phyllotaxy_turn=float(rng.choice([-1.0, 1.0]) * rng.normal(137.5, 2.5)),
        leaf_size=0.43 * float(np.clip(rng.normal(1.0, 0.07), 0.85, 1.15)),
        internode_noise=rng.standard_normal(MAX_NODES),
        leaf_noise=rng.standard_normal((MAX_NODES, 6)),
        leaflet_noise=rng.standard_normal((MAX_NODES, 2 * MAX_LEAFLET_PAIRS + 1, 7)),
        first_truss=int(rng.integers(9, 11)),
        truss_uniform=rng.random((MAX_TRUSSES, 4)),
        fruit_size=float(rng.uniform(0.048, 0.062)),
        fruit_noise=rng.standard_normal((MAX_TRUSSES, MAX_FRUITS, 5)),
        fruit_spin=rng.uniform(0.0, 180.0, (MAX_TRUSSES, MAX_FRUITS)),
        on_slab=bool(rng.random() < 0.3),
        pot_color=_POT_COLORS[int(rng.integers(len(_POT_COLORS)))],
        pot_scale=float(rng.uniform(0.9, 1.1)),
    )


def stage_params(stage: int, rng: np.random.Generator) -> PlantParams:
    """Parameters of a plant drawn from ``rng`` at growth ``stage`` (1 seedling .. 7 fruiting)."""
    return develop(draw_genotype(rng), stage)


def develop(genotype: Genotype, stage: int) -> PlantParams:
    """The plant of ``genotype`` at ``stage``: deterministic."""
    if stage not in STAGES:
        raise ValueError(f"growth stage must be one of {STAGES[0]}..{STAGES[-1]}, got {stage!r}")
    weeks = stage - 1
    nodes = node_count(genotype, stage)
    ages = nodes - np.arange(1, nodes + 1)  # plastochrons since each node appeared; top node 0
    leaves = tuple(_leaf(genotype, k, int(ages[k - 1])) for k in range(1, nodes + 1))
    return PlantParams(
        stage=stage,
        stem=_stem(genotype, weeks, nodes),
        leaves=leaves,
        trusses=_trusses(genotype, nodes, leaves),
        support=_support(genotype, stage),
    )


def node_count(genotype: Genotype, stage: int) -> int:
    """Nodes on the main stem at ``stage``: three at stage 1, about three more a week."""
    return SEEDLING_NODES + int(np.floor((stage - 1) * genotype.node_rate + 0.5))


# ----------------------------------------------------------------- organs


def _logistic(x: np.ndarray | float) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(x, dtype=np.float64)))


def _juvenile(node: np.ndarray | int) -> np.ndarray:
    """Mature size of the organs of ``node`` relative to the plant's largest (the first ones stay small)."""
    return 0.25 + 0.75 * (1.0 - np.exp(-(np.asarray(node, dtype=np.float64) - 1.0) / 3.5))


def _stem(genotype: Genotype, weeks: int, nodes: int) -> StemParams:
    lower = np.arange(1, nodes)  # internode k joins node k and k + 1
    mature = genotype.internode_scale * (0.32 + 0.68 * (1.0 - np.exp(-(lower - 1.0) / 3.5)))
    mature *= np.exp(0.12 * genotype.internode_noise[: nodes - 1])
    upper_age = nodes - (lower + 1)  # an internode elongates as the node above it ages
    internodes = mature * _logistic((upper_age - 0.6) / 0.55)
    growth = weeks / (len(STAGES) - 1)  # 0 at stage 1, 1 at stage 7
    return StemParams(
        hypocotyl=genotype.hypocotyl * (0.7 + 0.3 * (1.0 - np.exp(-weeks / 1.5))),
        internodes=internodes,
        apex=0.012 + 0.010 * growth,
        radius_base=genotype.stem_thickness * (1.8e-3 + 5.0e-3 * growth),
        radius_top=genotype.stem_thickness * (1.4e-3 + 2.2e-3 * growth**0.7),
        lean=(float(genotype.lean[0]), float(genotype.lean[1])),
        bend_amplitudes=genotype.bend_amplitudes * (0.3 + 0.7 * growth),
        bend_wavelengths=genotype.bend_wavelengths,
        bend_directions=genotype.bend_directions,
    )


def _leaf(genotype: Genotype, node: int, age: int) -> LeafParams:
    noise = genotype.leaf_noise[node - 1]
    mature_length = genotype.leaf_size * float(_juvenile(node)) * np.exp(0.08 * noise[0])
    length = mature_length * float(_logistic((age - 1.8) / 0.9))
    maturity = 1.0 - np.exp(-age / 3.0)
    # Young leaves stand up along the stem; they fold out and droop as they grow heavy.
    inclination = np.clip(25.0 + 35.0 * (1.0 - np.exp(-age / 2.5)) + 6.0 * noise[1], 12.0, 75.0)
    droop = np.clip(55.0 * (1.0 - np.exp(-age / 4.0)) * mature_length / genotype.leaf_size + 8.0 * noise[2], 0.0, 85.0)
    color = np.clip((_LEAF_YOUNG + (_LEAF_OLD - _LEAF_YOUNG) * maturity) * (1.0 + 0.06 * noise[4]), 0.0, 1.0)
    azimuth = (genotype.phyllotaxy_start + genotype.phyllotaxy_turn * (node - 1) + 8.0 * noise[5]) % 360.0
    pairs = 2 + int(np.floor(2.0 * np.clip((_juvenile(node) - 0.3) / 0.5, 0.0, 1.0) + 0.5))
    return LeafParams(
        azimuth=float(azimuth),
        inclination=float(inclination),
        droop=float(droop),
        lateral_bend=float(10.0 * noise[3]),
        length=float(length),
        axis_radius=float(max(6e-4, 2.6e-3 * (length / 0.4) ** 0.7)),
        leaflets=_leaflets(genotype.leaflet_noise[node - 1], pairs, length),
        color=tuple(float(c) for c in color),
    )


def _leaflets(noise: np.ndarray, pairs: int, leaf_length: float) -> tuple[LeafletParams, ...]:
    """Lateral leaflets in opposite (slightly staggered) pairs, upper pairs larger, then the terminal one."""
    petiole = 0.32  # fraction of the axis before the first pair
    blades = []
    for pair in range(pairs):
        rank = pair / (pairs - 1)  # 0 lowest pair, 1 highest
        for side_index, side in enumerate((1, -1)):
            n = noise[2 * pair + side_index]
            length = leaf_length * (0.21 + 0.09 * rank) * np.exp(0.08 * n[0])
            blades.append(
                LeafletParams(
                    position=petiole + (0.93 - petiole) * rank + 0.015 * side,
                    side=side,
                    length=float(length),
                    width=float(length * 0.6 * np.exp(0.08 * n[1])),
                    angle=float(70.0 - 22.0 * rank + 6.0 * n[2]),
                    tilt=float(12.0 + 5.0 * n[3]),
                    roll=float(10.0 * n[4]),
                    curl=float(np.clip(0.07 + 0.03 * n[5], 0.0, 0.15)),
                    cupping=float(np.clip(0.12 + 0.05 * n[6], 0.0, 0.25)),
                )
            )
    n = noise[-1]
    terminal_length = leaf_length * 0.32 * np.exp(0.06 * n[0])
    blades.append(
        LeafletParams(
            position=1.0,
            side=0,
            length=float(terminal_length),
            width=float(terminal_length * 0.62 * np.exp(0.08 * n[1])),
            angle=0.0,
            tilt=float(10.0 + 5.0 * n[3]),
            roll=float(8.0 * n[4]),
            curl=float(np.clip(0.08 + 0.03 * n[5], 0.0, 0.15)),
            cupping=float(np.clip(0.12 + 0.05 * n[6], 0.0, 0.25)),
        )
    )
    return tuple(blades)


def _trusses(genotype: Genotype, nodes: int, leaves: tuple[LeafParams, ...]) -> tuple[TrussParams, ...]:
    """The trusses old enough to carry fruit, one every third node from the first."""
    trusses = []
    for index in range(MAX_TRUSSES):
        node = genotype.first_truss + TRUSS_INTERVAL * index
        age = nodes - node
        if node + 1 > nodes or age < FRUIT_SET_AGE:
            break
        count_u, position_u, azimuth_u, peduncle_u = genotype.truss_uniform[index]
        count = 3 + int(count_u * 4)  # 3 .. 6 fruits
        trusses.append(
            TrussParams(
                node=node,
                position=float(0.3 + 0.4 * position_u),
                # Away from the leaf below, so that fruit and leaf do not share a place.
                azimuth=float((leaves[node - 1].azimuth + 180.0 + 80.0 * (azimuth_u - 0.5)) % 360.0),
                peduncle_length=float(0.05 + 0.03 * peduncle_u),
                radius=2.0e-3,
                fruits=tuple(_fruit(genotype, index, j, age) for j in range(count)),
            )
        )
    return tuple(trusses)


def _fruit(genotype: Genotype, truss: int, index: int, age: int) -> FruitParams:
    """Fruit ``index`` (0 proximal) of a truss ``age`` plastochrons old: grows to size, then ripens."""
    n = genotype.fruit_noise[truss, index]
    growth = 1.0 - np.exp(-(age - 4.0) / 2.2)
    diameter = genotype.fruit_size * (1.0 - 0.05 * index) * np.exp(0.07 * n[0]) * growth
    # Proximal fruit set first and ripen first.
    ripeness = (age - 9.0) / 4.0 - 0.08 * index + 0.1 * n[3]
    return FruitParams(
        transverse_diameter=float(np.clip(diameter, 0.020, 0.060)),
        shape_index=float(np.clip(0.88 + 0.05 * n[1], 0.75, 1.0)),
        eccentricity=float(np.clip(0.95 + 0.02 * n[2], 0.88, 1.0)),
        ripeness=float(np.clip(ripeness, 0.0, 1.0)),
        pedicel_length=float(np.clip(0.018 + 0.003 * n[4], 0.012, 0.025)),
        side=1 if index % 2 == 0 else -1,
        spin=float(genotype.fruit_spin[truss, index]),
    )


def _support(genotype: Genotype, stage: int) -> PotParams | SlabParams:
    """An 8 cm pot for the seedling weeks; then a 25 - 30 cm pot, or a slab in a greenhouse row."""
    if stage <= 2:
        return PotParams(top_radius=0.04, bottom_radius=0.031, depth=0.065, rim_height=0.008, wall=0.003,
                         color=genotype.pot_color)
    if genotype.on_slab:
        return SlabParams(length=1.0, width=0.2, height=0.075, color=_SLAB_COLOR)
    scale = genotype.pot_scale
    return PotParams(top_radius=0.14 * scale, bottom_radius=0.115 * scale, depth=0.22 * scale,
                     rim_height=0.02, wall=0.004, color=genotype.pot_color)
