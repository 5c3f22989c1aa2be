"""The demonstration behind ``make run``: digital twins measured against their truth.

Each twin is a tomato plant of a growth stage sampled into a cloud with the
defects of multi-view stereo and put in a random pose; PhenoMVS measures it
without hints and the table sets every trait beside its true value.
"""

from __future__ import annotations

import time

from phenomvs.pipeline import measure_plant
from phenomvs.report import format_value, table
from phenomvs.traits.result import TRAIT_UNITS

#: The traits the demo compares (the scalar ones measured today).
DEMO_TRAITS = ("plant_height", "plant_width", "plant_depth", "canopy_area", "primary_ratio",
               "secondary_ratio", "plant_volume", "bbox_volume", "stem_length", "node_number",
               "internode_length_mean", "leaf_number", "total_leaf_area", "fruit_count")


def run_demo(stages: list[int], seed: int = 1, n_points: int = 300_000) -> str:
    """Generate, measure and compare one twin per stage; returns the report text."""
    from phenomvs.synth import make_twin

    sections = []
    for stage in stages:
        start = time.perf_counter()
        twin = make_twin(stage, seed=seed * 100 + stage, n_points=n_points)
        generated = time.perf_counter() - start
        measurement = measure_plant(twin.cloud)
        measured = time.perf_counter() - start - generated
        rows = []
        for key in DEMO_TRAITS:
            true, got = twin.truth.get(key), measurement.result.get(key)
            if true is None or got is None:
                error = "—"
            elif isinstance(true, int):  # counts: the difference, not a percentage
                error = f"{got - true:+d}"
            else:
                error = "—" if true == 0 else f"{100.0 * (got - true) / true:+.1f}%"
            unit = TRAIT_UNITS[key]
            rows.append([key, format_value(true, unit), format_value(got, unit), error, unit])
        title = (f"stage {stage}: {twin.truth.get('node_number')} nodes, {len(twin.cloud):,} points in a random pose "
                 f"(twin made in {generated:.1f} s, measured in {measured:.1f} s)")
        sections.append(title + "\n" + table(rows, ["trait", "true", "measured", "error", "unit"], right=[1, 2, 3]))
    return "\n\n".join(sections)
