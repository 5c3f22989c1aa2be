"""Growth curves: known parameters recovered from noisy samples, model choice, refusals, rates."""

import numpy as np
import pytest

from phenomvs.growth.curves import MIN_POINTS, fit_curve, fit_growth, gompertz, growth_rates, logistic

DAYS = np.arange(7) * 7.0  # seven weekly captures, as the paper


@pytest.mark.parametrize("model,curve,r,t0", [("logistic", logistic, 0.12, 20.0), ("gompertz", gompertz, 0.08, 15.0)])
def test_recovers_known_parameters(model, curve, r, t0):
    K = 1.6  # m; the first capture is a 6-13 cm seedling
    rng = np.random.default_rng(7)
    trials, covered = 20, {"K": 0, "r": 0, "t0": 0}
    t_975 = 2.776  # Student's t, 4 degrees of freedom (7 points, 3 parameters)
    for _ in range(trials):
        y = curve(DAYS, K, r, t0) + rng.normal(0.0, 0.01, len(DAYS))  # 1 cm measuring noise
        fit = fit_curve(DAYS, y, model)
        assert fit.ok and fit.n == 7 and fit.r2 > 0.995
        assert fit.params["K"] == pytest.approx(K, rel=0.08)
        assert fit.params["r"] == pytest.approx(r, rel=0.2)
        assert fit.params["t0"] == pytest.approx(t0, abs=2.0)
        for name, value in (("K", K), ("r", r), ("t0", t0)):
            covered[name] += abs(fit.params[name] - value) <= t_975 * fit.errors[name]
    # The standard errors are honest: 95 % intervals hold the truth in (about) 95 % of the trials.
    assert all(c >= 0.8 * trials for c in covered.values()), covered


def test_exact_data_gives_exact_parameters_and_r2():
    y = logistic(np.linspace(0, 60, 12), 2.0, 0.15, 25.0)
    fit = fit_curve(np.linspace(0, 60, 12), y, "logistic")
    assert fit.params["K"] == pytest.approx(2.0, rel=1e-5) and fit.params["t0"] == pytest.approx(25.0, abs=1e-3)
    assert fit.r2 == pytest.approx(1.0, abs=1e-9)
    # R² and AICc as defined: recompute them from the fitted curve.
    y_noisy = y + np.random.default_rng(0).normal(0, 0.02, len(y))
    fit = fit_curve(np.linspace(0, 60, 12), y_noisy, "logistic")
    res = y_noisy - fit.predict(np.linspace(0, 60, 12))
    ss_res, ss_tot = np.sum(res**2), np.sum((y_noisy - y_noisy.mean()) ** 2)
    n, k = 12, 3
    assert fit.r2 == pytest.approx(1 - ss_res / ss_tot)
    assert fit.aicc == pytest.approx(n * np.log(ss_res / n) + 2 * k + 2 * k * (k + 1) / (n - k - 1))
    assert fit.rmse == pytest.approx(np.sqrt(ss_res / n))


@pytest.mark.parametrize("truth", ["logistic", "gompertz"])
def test_aicc_chooses_the_generating_model(truth):
    t = np.linspace(0, 70, 15)
    curve = logistic if truth == "logistic" else gompertz
    rng = np.random.default_rng(11)
    right = 0
    for _ in range(8):
        y = curve(t, 1.5, 0.1, 30.0) * (1 + 0.01 * rng.standard_normal(len(t)))
        right += fit_growth(t, y).best == truth
    assert right >= 7


def test_refused_with_a_reason():
    few = fit_growth(DAYS[: MIN_POINTS - 1], [0.1, 0.2, 0.4, 0.7])
    assert few.best is None and "at least 5 captures" in few.reason and "got 4" in few.reason
    repeated = fit_curve([0, 0, 7, 7, 14, 14], [0.1, 0.1, 0.2, 0.2, 0.3, 0.3])
    assert not repeated.ok and "distinct times" in repeated.reason
    flat = fit_curve(DAYS, np.full(7, 0.5))
    assert not flat.ok and "do not change" in flat.reason
    shrinking = fit_curve(DAYS, np.linspace(1.0, 0.4, 7))
    assert not shrinking.ok and "increase" in shrinking.reason
    with pytest.raises(ValueError, match="no logistic curve"):
        flat.predict(DAYS)


def test_growth_rates_by_hand():
    rates = growth_rates([14.0, 0.0, 7.0], [0.4, 0.1, 0.2])  # unsorted on purpose
    assert rates["interval_start"] == [0.0, 7.0] and rates["interval_end"] == [7.0, 14.0]
    assert rates["absolute"] == pytest.approx([0.1 / 7, 0.2 / 7])
    assert rates["relative"] == pytest.approx([np.log(2) / 7, np.log(2) / 7])
