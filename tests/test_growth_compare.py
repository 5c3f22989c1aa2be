"""Group comparisons and correlations against hand computation and scipy."""

import numpy as np
import pytest
from scipy import stats

from phenomvs.errors import PhenoMVSError
from phenomvs.growth import parse_observations, parse_yield
from phenomvs.growth.compare import compare, correlations, group_test, mean_curves, split_groups

DAY = 86400.0
T0 = 1709546400.0  # 2024-03-04T10:00:00Z


def welch_by_hand(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    t = (a.mean() - b.mean()) / np.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    return t, 2 * stats.t.sf(abs(t), dof)


def test_welch_equals_the_formula():
    high, low = [1.8, 1.7, 1.95, 1.75], [1.1, 1.25, 1.05, 1.3, 1.2]
    out = group_test(high, low, "welch")
    t, p = welch_by_hand(high, low)
    assert out["statistic"] == pytest.approx(t) and out["p"] == pytest.approx(p)
    assert out["difference"] == pytest.approx(np.mean(high) - np.mean(low))
    assert out["sd_high"] == pytest.approx(np.std(high, ddof=1)) and out["n_low"] == 5


def test_mann_whitney_by_hand():
    high, low = [5.0, 7.0, 9.0], [1.0, 6.0, 2.0]
    out = group_test(high, low, "mannwhitney")
    # U of the high group: pairs (h, l) with h > l: 5>1,5>2, 7>1,7>6,7>2, 9>all three = 8.
    assert out["statistic"] == 8.0
    assert out["p"] == pytest.approx(stats.mannwhitneyu(high, low, alternative="two-sided").pvalue)
    assert np.isnan(group_test([1.0], [2.0, 3.0])["p"])  # one plant in a group: no test


def test_correlations_by_hand():
    metric = {"a": 1.0, "b": 2.0, "c": 4.0, "d": 3.0, "e": 7.0}
    env = {"a": {"light": 10.0, "t": 5.0}, "b": {"light": 12.0, "t": 4.0}, "c": {"light": 15.0, "t": 6.0},
           "d": {"light": 20.0, "t": 2.0}, "e": {"light": 30.0, "t": 1.0}}
    out = correlations(metric, env)
    m = np.array([1.0, 2.0, 4.0, 3.0, 7.0])
    light = np.array([10.0, 12.0, 15.0, 20.0, 30.0])
    r = np.sum((m - m.mean()) * (light - light.mean())) / np.sqrt(np.sum((m - m.mean()) ** 2)
                                                                 * np.sum((light - light.mean()) ** 2))
    assert out["light"]["pearson_r"] == pytest.approx(r)
    # Spearman = Pearson of the ranks: metric ranks 1 2 4 3 5 against light ranks 1 2 3 4 5.
    ranks = np.array([1, 2, 4, 3, 5.0])
    rho = 1 - 6 * np.sum((ranks - np.arange(1, 6)) ** 2) / (5 * (25 - 1))
    assert out["light"]["spearman_rho"] == pytest.approx(rho)
    assert out["light"]["pearson_p"] == pytest.approx(stats.pearsonr(m, light).pvalue)
    assert out["t"]["n"] == 5


def test_split_median_and_threshold():
    values = {"1-1": 5.0, "1-2": 1.0, "1-3": 3.0, "1-4": 4.0, "1-5": 2.0}
    g = split_groups(values, "light")
    assert g.threshold == 3.0 and g.high == ["1-1", "1-4"] and g.low == ["1-2", "1-5"] and g.left_out == ["1-3"]
    g = split_groups(values, "light", 3.0)
    assert g.high == ["1-1", "1-3", "1-4"] and g.low == ["1-2", "1-5"]
    with pytest.raises(PhenoMVSError, match="leaves a group empty"):
        split_groups(values, "light", 10.0)


def observations(series):
    return parse_observations([{"plant": p, "captured_at": T0 + d * DAY, "time": T0 + d * DAY,
                                "trait": "plant_height", "value": v, "unit": "m"}
                               for p, points in series.items() for d, v in points])


def test_mean_curves_interpolate_on_capture_days():
    obs = observations({
        "1-1": [(0, 0.2), (7, 0.4), (14, 0.8)],
        "1-2": [(0, 0.3), (14, 1.0)],  # missed day 7: linear between its captures, 0.65
        "2-1": [(0, 0.1), (7, 0.2)],  # not yet captured on day 14: no value there
        "2-2": [(0, 0.15), (7, 0.25), (14, 0.45)],
    })
    env = {"1-1": {"light": 9.0}, "1-2": {"light": 8.0}, "2-1": {"light": 2.0}, "2-2": {"light": 3.0}}
    groups = split_groups({p: env[p]["light"] for p in env}, "light")
    curves = mean_curves(obs, "plant_height", groups)
    assert curves["days"] == [0.0, 7.0, 14.0]
    assert curves["high"]["mean"] == pytest.approx([0.25, (0.4 + 0.65) / 2, 0.9])
    assert curves["low"]["mean"] == pytest.approx([0.125, 0.225, 0.45])
    assert curves["low"]["n"] == [2, 2, 1]
    assert curves["difference"][2] == pytest.approx(0.45)
    assert curves["high"]["sd"][0] == pytest.approx(np.std([0.2, 0.3], ddof=1))


def test_compare_with_yield():
    rng = np.random.default_rng(5)
    series, env = {}, {}
    for i, code in enumerate(["1-1", "1-2", "1-3", "1-4", "2-1", "2-2", "2-3", "2-4"]):
        bright = i < 4
        K = (1.8 if bright else 1.2) + 0.05 * rng.standard_normal()
        series[code] = [(d, K / (1 + np.exp(-0.12 * (d - 21)))) for d in range(0, 43, 7)]
        env[code] = {"light": (11000.0 if bright else 7000.0) + 100 * i, "temperature": 24.0 + 0.1 * i}
    obs = observations(series)
    yields = parse_yield([{"plant": c, "fruit_count": 30 if c < "2" else 15, "fruit_weight[g]": 3000 + 10 * i}
                          for i, c in enumerate(env)])
    out = compare(obs, env, "light", "plant_height", yields=yields)
    finals_high = [series[c][-1][1] for c in ["1-1", "1-2", "1-3", "1-4"]]
    finals_low = [series[c][-1][1] for c in ["2-1", "2-2", "2-3", "2-4"]]
    t, p = welch_by_hand(finals_high, finals_low)
    assert out["groups"]["high"] == ["1-1", "1-2", "1-3", "1-4"]
    assert out["final"]["statistic"] == pytest.approx(t) and out["final"]["p"] == pytest.approx(p)
    rate = {c: (s[-1][1] - s[0][1]) / 42.0 for c, s in series.items()}
    assert out["plants"]["1-1"]["rate"] == pytest.approx(rate["1-1"])
    assert out["yield"]["fruit_weight"]["per_plant"]["1-1"] == pytest.approx(3.0)  # g -> kg
    assert out["yield"]["fruit_count"]["test"]["difference"] == pytest.approx(15.0)
    assert out["correlations"]["final"]["light"]["pearson_r"] > 0.9
    with pytest.raises(PhenoMVSError, match="no observations of leaf_number"):
        compare(obs, env, "light", "leaf_number")


def test_plants_without_a_place_are_skipped_and_a_filter_narrows():
    from phenomvs.growth.compare import placed_plants

    series = {c: [(d, 0.1 + 0.01 * d) for d in (0, 7, 14)] for c in ("1-1", "1-2", "2-1", "control")}
    obs = observations(series)
    kept, skipped = placed_plants(obs, ["1-1", "1-2", "2-1", "2-2"])
    assert kept.plants() == ["1-1", "1-2", "2-1"]
    assert skipped == [{"plant": "control", "reason": "not a row-column code of the layout, so it has no place "
                                                      "on the map"}]
    kept, skipped = placed_plants(obs, ["1-1", "1-2", "2-1"], plants=["1-2", "2-1", "1-2"])
    assert kept.plants() == ["1-2", "2-1"] and skipped == []
    with pytest.raises(PhenoMVSError, match="plant.s. 3-3 have no observations"):
        placed_plants(obs, ["1-1"], plants=["1-1", "3-3"])
    with pytest.raises(PhenoMVSError, match="none of the plants control"):
        placed_plants(obs, ["1-1"], plants=["control"])
