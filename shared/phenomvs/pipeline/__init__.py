"""The pipeline's stage lists: plain functions chained, for the CLI, tests, benchmarks and workers."""

from phenomvs.pipeline.plant import STAGES, MeasureOptions, PlantMeasurement, measure_plant

__all__ = ["STAGES", "MeasureOptions", "PlantMeasurement", "measure_plant"]
