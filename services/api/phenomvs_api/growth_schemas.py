"""Response models of the growth comparison and of the manual-measurement report, for the OpenAPI schema.

The routes answer the JSON of :func:`phenomvs.growth.compare.compare` and
:func:`phenomvs.growth.validate.validation_report` (through :func:`phenomvs.report.to_jsonable`, so an
undefined statistic, NaN in the core, is ``null`` here); these models describe that shape. Units: a
trait's values in its SI unit of TRAITS.md, rates in unit/day, days since the cohort's first capture,
environmental values in the variable's canonical unit (``units``).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

Number = float | None  #: a statistic; null where it is undefined (too few values, no spread)


class GroupsOut(BaseModel):
    variable: str
    threshold: float = Field(description="the split value, in the variable's unit")
    rule: str = Field(description="median (plants exactly on it left out) or threshold (high = at or above)")
    high: list[str] = Field(description="plant codes of the high group")
    low: list[str]
    left_out: list[str] = Field(description="plants exactly on the median")


class GroupTestOut(BaseModel):
    test: str = Field(description="welch or mannwhitney (two-sided)")
    n_high: int
    n_low: int
    mean_high: Number
    mean_low: Number
    sd_high: Number
    sd_low: Number
    difference: Number = Field(description="mean_high - mean_low")
    statistic: Number = Field(description="Welch's t or the Mann–Whitney U")
    p: Number


class GroupCurveOut(BaseModel):
    mean: list[Number] = Field(description="per capture day")
    sd: list[Number]
    n: list[int] = Field(description="plants with a value that day")


class CurvesOut(BaseModel):
    trait: str
    days: list[float] = Field(description="capture days since the cohort's first capture")
    high: GroupCurveOut
    low: GroupCurveOut
    difference: list[Number] = Field(description="high mean - low mean per day")
    tests: list[GroupTestOut] = Field(description="one test per day")


class PlantMetricOut(BaseModel):
    final: Number = Field(description="the trait at the plant's last capture")
    rate: Number = Field(description="(last - first) / days between, unit/day; null with one capture")


class CorrelationOut(BaseModel):
    n: int = Field(description="plants with both values")
    pearson_r: Number
    pearson_p: Number
    spearman_rho: Number
    spearman_p: Number


class CorrelationsOut(BaseModel):
    final: dict[str, CorrelationOut] = Field(description="of the final value with each variable")
    rate: dict[str, CorrelationOut] = Field(description="of the mean rate with each variable")


class YieldComparisonOut(BaseModel):
    per_plant: dict[str, float] = Field(description="sum over the plant's harvests (fruit_weight in kg)")
    test: GroupTestOut
    correlations: dict[str, CorrelationOut]


class SkippedPlantOut(BaseModel):
    plant: str
    reason: str


class CompareOut(BaseModel):
    """Plants split by an environmental variable: groups, mean curves, tests, correlations and yields."""

    model_config = ConfigDict(populate_by_name=True)
    variable: str
    trait: str
    groups: GroupsOut
    environment: dict[str, dict[str, Number]] = Field(description="per plant compared, each variable's value at "
                                                                  "its place")
    curves: CurvesOut
    final: GroupTestOut = Field(description="the test of the final values")
    rate: GroupTestOut = Field(description="the test of the mean rates")
    plants: dict[str, PlantMetricOut]
    correlations: CorrelationsOut
    yield_: dict[str, YieldComparisonOut] | None = Field(None, alias="yield",
                                                         description="fruit_count and fruit_weight, when the "
                                                                     "project has yield records")
    units: dict[str, str] = Field(description="unit of each variable and of the trait")
    skipped: list[SkippedPlantOut] = Field(default_factory=list,
                                           description="observed plants left out, with the reason (no place in "
                                                       "the layout)")


class BlandAltmanOut(BaseModel):
    bias: Number = Field(description="mean(computed - measured), the trait's unit")
    sd: Number
    loa_low: Number = Field(description="bias - 1.96 sd")
    loa_high: Number = Field(description="bias + 1.96 sd")
    n: int


class TraitAccuracyOut(BaseModel):
    r2: Number
    mape: Number = Field(description="per cent")
    mae: Number = Field(description="the trait's unit")
    rmse: Number
    n: int = Field(description="pairs used")
    n_dropped: int = Field(description="pairs with a missing value")
    unit: str
    bland_altman: BlandAltmanOut


class PairOut(BaseModel):
    plant: str
    trait: str
    measured_at: str | None = Field(description="ISO UTC")
    captured_at: str | None
    measured: float
    computed: float


class UnmatchedOut(BaseModel):
    plant: str
    trait: str
    measured_at: str | None
    reason: str


class ManualReportOut(BaseModel):
    """Computed traits against manual measurements, per trait."""

    traits: dict[str, TraitAccuracyOut]
    tolerance_days: float
    pairs: list[PairOut]
    unmatched: list[UnmatchedOut]
