"""A synthetic greenhouse: a climate with a light gradient, sensors, and plants that grow with it.

For the worked example (``docs/growth.md``) and the tests: everything is known, so maps,
selections, curve fits and group comparisons can be scored against the truth.

Climate (a fan-and-pad greenhouse, floor plan in metres):

- **light** falls from the south wall (``y`` small) to the north wall, a shading screen
  over the north rows: daily mean ``L(y) = L_south * (1 - shade * y / depth)``, times a
  daylight cycle (sine from 06:00 to 20:00, dark at night);
- **temperature** rises from the wet curtain on the west wall (``x = xmin``) to the fans on
  the east wall, by ``warming`` °C, plus a diurnal swing;
- **humidity** falls the same way, from the wet curtain, minus a diurnal swing.

:func:`true_daily_mean` is the exact daily mean of each field at any point (the truth a
map is scored against). Sensors read every ``step_hours`` with Gaussian noise.

Growth: a plant's curve is logistic with an asymptote and a rate that rise with its
light (:func:`plant_response`); :func:`cohort_observations` samples it at weekly captures
(plant height, stem length, leaf number, plant volume), :func:`manual_measurements` adds
a person's measuring error, :func:`yield_records` draws fruit count and weight. For clouds
to measure, :func:`scaled_twin` grows a digital twin (:func:`phenomvs.synth.make_twin`) at
a stage and scales it by the plant's response.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from phenomvs.growth.layout import Landmark, Layout, parse_code
from phenomvs.growth.tables import iso_time

DAY = 86400.0
#: 2024-03-04T00:00:00Z, a Monday: the first capture's day.
START = 1709510400.0


@dataclass(frozen=True)
class Climate:
    """Parameters of the synthetic climate (lx, °C, %, m)."""

    light_south: float = 32_000.0  #: daily-mean illuminance at the south wall in daylight hours, lx
    shade: float = 0.45  #: fraction of light lost from the south to the north wall
    temperature_pad: float = 22.0  #: daily mean at the wet curtain, °C
    warming: float = 5.0  #: rise from the curtain to the fans, °C
    humidity_pad: float = 82.0  #: daily mean at the wet curtain, %
    drying: float = 22.0  #: fall from the curtain to the fans, % points
    temperature_swing: float = 4.0  #: diurnal half-amplitude, °C
    humidity_swing: float = 8.0  #: diurnal half-amplitude, % points
    noise: tuple[float, float, float] = (400.0, 0.3, 1.5)  #: sensor noise SD: light lx, temperature °C, humidity %


def greenhouse_layout(rows: int = 6, columns: int = 12) -> Layout:
    """The synthetic greenhouse: ``rows`` x ``columns`` plants, 1.6 m between rows, 0.5 m along them."""
    row_spacing, plant_spacing = 1.6, 0.5
    width = (columns - 1) * plant_spacing
    depth = (rows - 1) * row_spacing
    return Layout(
        rows=rows, columns=columns, row_spacing=row_spacing, plant_spacing=plant_spacing,
        origin=(1.0, 1.0), orientation_deg=0.0, name="synthetic fan-and-pad greenhouse",
        landmarks=(
            Landmark("wet curtain", "wet_curtain", ((0.0, 0.0), (0.0, depth + 2.0))),
            Landmark("fan 1", "fan", ((width + 2.0, 0.3 * (depth + 2.0)),)),
            Landmark("fan 2", "fan", ((width + 2.0, 0.7 * (depth + 2.0)),)),
            Landmark("roof vent", "vent", ((0.5 * width + 1.0, depth + 2.0),)),
            Landmark("reservoir", "reservoir", ((width + 1.5, depth + 1.6),)),
        ),
    )


def _fractions(layout: Layout, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions as fractions 0..1 of the way west -> east and south -> north (over the walls)."""
    xmin, xmax, ymin, ymax = _walls(layout)
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return (xy[:, 0] - xmin) / (xmax - xmin), (xy[:, 1] - ymin) / (ymax - ymin)


def _walls(layout: Layout) -> tuple[float, float, float, float]:
    width = (layout.columns - 1) * layout.plant_spacing
    depth = (layout.rows - 1) * layout.row_spacing
    x0, y0 = layout.origin
    return x0 - 1.0, x0 + width + 1.0, y0 - 1.0, y0 + depth + 1.0


_DAYLIGHT_MEAN = 14.0 / 24.0 * 2.0 / math.pi  # daily mean of the daylight factor (sine over 14 h)


def _daylight(hour: np.ndarray) -> np.ndarray:
    """Daylight factor 0..1: a sine from 06:00 to 20:00, 0 at night."""
    phase = (np.asarray(hour) - 6.0) / 14.0
    return np.where((phase > 0) & (phase < 1), np.sin(np.pi * np.clip(phase, 0, 1)), 0.0)


def true_daily_mean(layout: Layout, xy, variable: str, climate: Climate = Climate()) -> np.ndarray:
    """Exact daily mean of ``variable`` (``light`` lx, ``temperature`` °C, ``humidity`` %) at ``xy`` (N, 2)."""
    fx, fy = _fractions(layout, xy)
    if variable == "light":
        return climate.light_south * (1.0 - climate.shade * fy) * _DAYLIGHT_MEAN
    if variable == "temperature":
        return climate.temperature_pad + climate.warming * fx
    if variable == "humidity":
        return climate.humidity_pad - climate.drying * fx
    raise ValueError(f"the synthetic climate has light, temperature and humidity, not {variable!r}")


def _value_at(layout: Layout, xy: np.ndarray, variable: str, hour: np.ndarray, climate: Climate) -> np.ndarray:
    mean = true_daily_mean(layout, xy, variable, climate)
    if variable == "light":
        return mean / _DAYLIGHT_MEAN * _daylight(hour)
    # Diurnal swing peaking at 14:00 (temperature) / lowest then (humidity); daily mean unchanged.
    swing = np.cos(2 * np.pi * (np.asarray(hour) - 14.0) / 24.0)
    if variable == "temperature":
        return mean + climate.temperature_swing * swing
    return mean - climate.humidity_swing * swing


def sensor_places(layout: Layout, rows: int = 3, columns: int = 4) -> list[tuple[str, float, float]]:
    """``rows`` x ``columns`` sensors spread evenly over the plant rows: ``(name, row, column)`` (fractional)."""
    places = []
    for i, r in enumerate(np.linspace(1, layout.rows, rows)):
        for j, c in enumerate(np.linspace(1, layout.columns, columns)):
            places.append((f"S{i + 1}{j + 1}", float(r), float(c)))
    return places


def sensor_readings(layout: Layout, days: float = 7.0, step_hours: float = 1.0, seed: int = 0,
                    climate: Climate = Climate(), places=None, start: float = START - 7 * DAY) -> list[dict]:
    """Wide records (CSV-ready) of every sensor every ``step_hours`` for ``days`` from ``start`` (s UTC).

    Each record: ``timestamp`` (UTC, Z), ``sensor``, ``row``, ``column``, ``temperature[°C]``,
    ``humidity[%]``, ``light[lx]``. Default: the week of monitoring before the first capture.
    """
    rng = np.random.default_rng(seed)
    places = sensor_places(layout) if places is None else places
    times = start + np.arange(0.0, days * 24.0, step_hours) * 3600.0
    records = []
    for time in times:
        hour = np.array([(time % DAY) / 3600.0])
        for name, row, column in places:
            xy = layout.position_rc(row, column).reshape(1, 2)
            light = max(0.0, float(_value_at(layout, xy, "light", hour, climate)[0]) + rng.normal(0, climate.noise[0]))
            if _daylight(hour)[0] == 0:  # night: a light sensor reads 0, not noise
                light = 0.0
            temperature = float(_value_at(layout, xy, "temperature", hour, climate)[0]) + rng.normal(0, climate.noise[1])
            humidity = float(np.clip(_value_at(layout, xy, "humidity", hour, climate)[0]
                                     + rng.normal(0, climate.noise[2]), 0, 100))
            records.append({"timestamp": iso_time(time), "sensor": name, "row": f"{row:.3f}", "column": f"{column:.3f}",
                            "temperature[°C]": f"{temperature:.2f}", "humidity[%]": f"{humidity:.1f}",
                            "light[lx]": f"{light:.0f}"})
    return records


# ----------------------------------------------------------------------------- growth


@dataclass(frozen=True)
class Response:
    """How a plant grows where it stands: logistic height ``K / (1 + exp(-r (t - t0)))``, days."""

    K: float  #: final height, m
    r: float  #: rate, 1/day
    t0: float  #: inflection, days after the first capture
    light_fraction: float  #: 0 (darkest place) .. 1 (brightest)

    def height(self, days) -> np.ndarray:
        return self.K / (1.0 + np.exp(-self.r * (np.asarray(days, dtype=np.float64) - self.t0)))


def plant_response(layout: Layout, code: str, climate: Climate = Climate(), light_gain: float = 0.5) -> Response:
    """The growth of plant ``code``: brighter places grow taller (``K`` up to ``1 + light_gain`` times) and faster."""
    xy = layout.position(code).reshape(1, 2)
    all_light = true_daily_mean(layout, layout.positions(), "light", climate)
    light = float(true_daily_mean(layout, xy, "light", climate)[0])
    span = float(all_light.max() - all_light.min()) or 1.0
    f = (light - float(all_light.min())) / span
    temperature = float(true_daily_mean(layout, xy, "temperature", climate)[0])
    return Response(K=1.3 * (1.0 + light_gain * f), r=0.10 * (1.0 + 0.3 * f) * (1.0 + 0.02 * (temperature - 24.0)),
                    t0=24.0 - 4.0 * f, light_fraction=f)


def capture_times(captures: int = 7, interval_days: float = 7.0, start: float = START) -> np.ndarray:
    """Times (s UTC) of weekly captures at 10:00."""
    return start + 10 * 3600.0 + np.arange(captures) * interval_days * DAY


def cohort_observations(layout: Layout, codes: list[str], captures: int = 7, seed: int = 0,
                        climate: Climate = Climate(), noise: float = 0.01) -> list[dict]:
    """Observation records (``plant``, ``captured_at``, ``trait``, ``value``, ``unit``) of ``codes``.

    Traits from the plant's height curve ``h``: ``plant_height`` (``h`` with relative
    noise ``noise``, the 3D pipeline's error), ``stem_length`` (1.05 h), ``leaf_number``
    (one leaf per 6.5 cm, at least 3) and ``plant_volume`` (``0.09 h³``: the canopy widens
    as the plant grows).
    """
    rng = np.random.default_rng(seed)
    times = capture_times(captures)
    records = []
    for code in codes:
        response = plant_response(layout, code, climate)
        heights = response.height((times - times[0]) / DAY)
        for time, h in zip(times, heights):
            e = 1.0 + noise * rng.standard_normal(3)
            stamp = iso_time(time)
            records += [
                {"plant": code, "captured_at": stamp, "trait": "plant_height", "value": h * e[0], "unit": "m"},
                {"plant": code, "captured_at": stamp, "trait": "stem_length", "value": 1.05 * h * e[1], "unit": "m"},
                {"plant": code, "captured_at": stamp, "trait": "leaf_number", "value": max(3, round(h / 0.065)),
                 "unit": "count"},
                {"plant": code, "captured_at": stamp, "trait": "plant_volume", "value": 0.09 * h**3 * e[2],
                 "unit": "m³"},
            ]
    return records


def manual_measurements(layout: Layout, codes: list[str], captures: int = 7, seed: int = 1,
                        climate: Climate = Climate(), tape_sd: float = 0.01, day_after: bool = True) -> list[dict]:
    """What a person measures by hand: true height and stem length plus a tape error (SD ``tape_sd`` m), in cm,
    dated (bare date) the day after each capture when ``day_after``."""
    rng = np.random.default_rng(seed)
    times = capture_times(captures)
    records = []
    for code in codes:
        response = plant_response(layout, code, climate)
        heights = response.height((times - times[0]) / DAY)
        for time, h in zip(times, heights):
            day = iso_time(time + (DAY if day_after else 0.0))[:10]
            records.append({"plant": code, "date": day, "trait": "plant_height",
                            "value": round(100 * (h + tape_sd * rng.standard_normal()), 1), "unit": "cm"})
            records.append({"plant": code, "date": day, "trait": "stem_length",
                            "value": round(100 * (1.05 * h + tape_sd * rng.standard_normal()), 1), "unit": "cm"})
    return records


def yield_records(layout: Layout, codes: list[str], seed: int = 2, climate: Climate = Climate()) -> list[dict]:
    """Wide yield records ``plant, fruit_count, fruit_weight[g]``: brighter plants set more and larger fruit."""
    rng = np.random.default_rng(seed)
    out = []
    for code in codes:
        f = plant_response(layout, code, climate).light_fraction
        count = int(rng.poisson(18 + 14 * f))
        mean_weight = 95.0 + 35.0 * f
        weight = float(np.sum(rng.normal(mean_weight, 12.0, count))) if count else 0.0
        out.append({"plant": code, "fruit_count": count, "fruit_weight[g]": round(weight, 1)})
    return out


# ----------------------------------------------------------------------------- twins

_POWER = {"m": 1, "m²": 2, "m³": 3}


def twin_scale(response: Response, stage: int, light_gain: float = 0.4) -> float:
    """Size factor of a twin at ``stage`` (1..7) for a plant's light: the effect grows over the stages."""
    return 1.0 + light_gain * (response.light_fraction - 0.5) * (stage - 1) / 6.0


def scaled_twin(stage: int, seed: int, scale: float, n_points: int = 30_000):
    """A digital twin at ``stage`` scaled by ``scale``: ``(cloud in the twin's random pose, true traits)``.

    Scaling makes the plant's lengths ``scale`` times, areas ``scale²`` and volumes
    ``scale³`` those of the twin; counts and ratios stay. The truth is scaled the same way.
    """
    from phenomvs.synth import make_twin
    from phenomvs.traits.result import TRAIT_UNITS

    twin = make_twin(stage, seed, n_points=n_points)
    cloud = twin.cloud.transformed(np.diag([scale, scale, scale, 1.0]))  # about the origin: shape only scales
    truth = {}
    for key, unit in TRAIT_UNITS.items():
        value = twin.truth.get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            truth[key] = float(value) * scale ** _POWER.get(unit, 0)
    return cloud, truth


def code_seed(code: str, seed: int = 0) -> int:
    """A twin seed for plant ``code``: one plant, the same at every stage."""
    row, column = parse_code(code)
    return int(np.random.SeedSequence([seed, row, column]).generate_state(1)[0])


#: Traits a person measures by hand in the twin cohort (tape and ruler).
MANUAL_TRAITS = ("plant_height", "plant_width", "stem_length")


def twin_cohort(layout: Layout, codes: list[str], captures: int = 7, seed: int = 0, n_points: int = 30_000,
                tape_sd: float = 0.01, climate: Climate = Climate(), progress=None) -> tuple[list[dict], list[dict]]:
    """Measure a cohort of twins at weekly captures with the 3D pipeline: ``(computed, manual)`` records.

    Plant ``code`` is the twin of :func:`code_seed` (the same plant at every stage),
    capture k (1..``captures``, at most 7) its stage k scaled by :func:`twin_scale` of its
    light. ``computed`` holds the scalar traits :func:`phenomvs.pipeline.measure_plant`
    measured on the twin's cloud (observation records); ``manual`` the true
    :data:`MANUAL_TRAITS` plus a tape error of SD ``tape_sd`` m, in cm, dated the day
    after. ``progress(code, stage)`` is called before each measurement.
    """
    from phenomvs.growth.observations import observations_from_result
    from phenomvs.pipeline import MeasureOptions, measure_plant

    rng = np.random.default_rng(seed)
    times = capture_times(min(captures, 7))
    computed, manual = [], []
    for code in codes:
        response = plant_response(layout, code, climate)
        for stage, time in enumerate(times, start=1):
            if progress is not None:
                progress(code, stage)
            cloud, truth = scaled_twin(stage, code_seed(code, seed), twin_scale(response, stage), n_points=n_points)
            result = measure_plant(cloud, MeasureOptions()).result
            computed += observations_from_result(code, iso_time(time), result)
            day = iso_time(time + DAY)[:10]
            for trait in MANUAL_TRAITS:
                manual.append({"plant": code, "date": day, "trait": trait,
                               "value": round(100 * (truth[trait] + tape_sd * rng.standard_normal()), 1),
                               "unit": "cm"})
    return computed, manual
