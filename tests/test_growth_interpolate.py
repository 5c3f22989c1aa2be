"""Interpolation against analytic fields: IDW and ordinary kriging."""

import numpy as np
import pytest

from phenomvs.errors import PhenoMVSError
from phenomvs.growth.interpolate import (
    empirical_variogram,
    fit_variogram,
    idw,
    interpolate,
    leave_one_out,
    ordinary_kriging,
)


def smooth(p):
    """A smooth field over a 10 m x 10 m floor: gradient plus one gentle wave (unit: say °C)."""
    return 20.0 + 0.3 * p[:, 0] + np.sin(p[:, 1] / 3.0)


@pytest.fixture(scope="module")
def sensors():
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(np.linspace(0, 10, 6), np.linspace(0, 10, 6)), -1).reshape(-1, 2)
    return grid + rng.uniform(-0.4, 0.4, grid.shape)


@pytest.fixture(scope="module")
def queries():
    return np.random.default_rng(4).uniform(0.5, 9.5, (400, 2))


@pytest.mark.parametrize("method", ["idw", "kriging"])
def test_exact_at_sensors(sensors, method):
    values = smooth(sensors)
    assert np.allclose(interpolate(sensors, values, sensors, method=method), values, atol=1e-6)


def test_idw_hand_computed():
    xy = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 4.0]])
    v = np.array([1.0, 3.0, 5.0])
    q = np.array([[1.0, 0.0]])
    d = np.array([1.0, 1.0, np.sqrt(17.0)])
    w = d**-2
    assert idw(xy, v, q)[0] == pytest.approx(np.sum(w * v) / np.sum(w))
    # Two nearest neighbours only: the third sensor drops out.
    assert idw(xy, v, q, neighbours=2)[0] == pytest.approx(2.0)
    w3 = d**-3
    assert idw(xy, v, q, power=3)[0] == pytest.approx(np.sum(w3 * v) / np.sum(w3))


def test_idw_stays_within_the_sensor_range(sensors, queries):
    values = smooth(sensors)
    est = idw(sensors, values, queries)
    assert est.min() >= values.min() - 1e-9 and est.max() <= values.max() + 1e-9


def test_idw_error_bound_on_a_smooth_field(sensors, queries):
    # IDW is a convex combination of sensor values, so |f(q) - estimate| <= L * sum(w_i d_i) / sum(w_i)
    # with L the field's Lipschitz constant (largest gradient): a bound that must hold at every point.
    lipschitz = np.hypot(0.3, 1.0 / 3.0)
    est = idw(sensors, smooth(sensors), queries)
    d = np.linalg.norm(queries[:, None] - sensors[None], axis=2)
    w = d**-2.0
    bound = lipschitz * np.sum(w * d, axis=1) / np.sum(w, axis=1)
    err = np.abs(est - smooth(queries))
    assert np.all(err <= bound + 1e-12)
    assert np.sqrt(np.mean(err**2)) < 0.25  # and on average within 5 % of the field's ~5 unit range


def test_kriging_error_on_a_smooth_field(sensors, queries):
    err = ordinary_kriging(sensors, smooth(sensors), queries) - smooth(queries)
    # Kriging models the spatial correlation: within 2 % of the field's range everywhere in the hull.
    assert np.abs(err).max() < 0.1
    assert np.sqrt(np.mean(err**2)) < 0.04


def test_kriging_beats_idw_on_a_linear_field(sensors, queries):
    def plane(p):
        return 3.0 + 0.5 * p[:, 0] - 0.2 * p[:, 1]

    e_idw = np.abs(idw(sensors, plane(sensors), queries) - plane(queries)).mean()
    e_ok = np.abs(ordinary_kriging(sensors, plane(sensors), queries) - plane(queries)).mean()
    assert e_ok < 0.5 * e_idw


def test_kriging_constant_field_and_std(sensors, queries):
    est = ordinary_kriging(sensors, np.full(len(sensors), 7.5), queries)
    assert np.allclose(est, 7.5)
    est, std = ordinary_kriging(sensors, smooth(sensors), np.vstack([sensors[:3], [[30.0, 30.0]]]), return_std=True)
    assert np.all(std[:3] < 1e-3)  # at a sensor: no uncertainty (nugget fitted ~0 for a noiseless field)
    assert std[3] > 10 * std[:3].max()  # far outside: large


def test_variogram_of_a_linear_trend_grows_with_lag():
    xy = np.stack(np.meshgrid(np.arange(8.0), np.arange(8.0)), -1).reshape(-1, 2)
    lags, gamma, counts = empirical_variogram(xy, xy[:, 0], bins=3)
    assert np.all(np.diff(gamma) > 0) and counts.sum() > 0
    # For z = x, 0.5 E[(dx)^2] over the pairs of a bin; check the first bin by hand.
    i, j = np.triu_indices(len(xy), 1)
    h = np.linalg.norm(xy[i] - xy[j], axis=1)
    edge = 0.5 * h.max() / 3
    first = h < edge
    assert counts[0] == first.sum() and lags[0] == pytest.approx(h[first].mean())
    assert gamma[0] == pytest.approx(0.5 * np.mean((xy[i, 0] - xy[j, 0])[first] ** 2))
    model = fit_variogram(xy, xy[:, 0])
    assert model.nugget >= 0 and model.sill > 0 and model.range > 0


def test_leave_one_out_hand_computed():
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]])
    v = np.array([0.0, 1.0, 3.0])
    loo = leave_one_out(xy, v, "idw")
    # Each sensor predicted from the other two by IDW, power 2.
    pred0 = (1 / 1 * 1 + 1 / 9 * 3) / (1 / 1 + 1 / 9)
    pred1 = (1 / 1 * 0 + 1 / 4 * 3) / (1 / 1 + 1 / 4)
    pred2 = (1 / 9 * 0 + 1 / 4 * 1) / (1 / 9 + 1 / 4)
    errors = np.array([pred0 - 0, pred1 - 1, pred2 - 3])
    assert loo["rmse"] == pytest.approx(np.sqrt(np.mean(errors**2)))
    assert loo["n"] == 3


def test_bad_input():
    with pytest.raises(PhenoMVSError, match="2 sensor positions but 3 values"):
        idw(np.zeros((2, 2)), np.zeros(3), np.zeros((1, 2)))
    with pytest.raises(PhenoMVSError, match="at least 3"):
        ordinary_kriging(np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([1.0, 2.0]), np.zeros((1, 2)))
    with pytest.raises(PhenoMVSError, match="method"):
        interpolate(np.zeros((1, 2)), np.ones(1), np.zeros((1, 2)), method="spline")


def test_universal_kriging_reproduces_a_plane(sensors, queries):
    def plane(p):
        return 3.0 + 0.5 * p[:, 0] - 0.2 * p[:, 1]

    est, std = ordinary_kriging(sensors, plane(sensors), queries, drift="linear", return_std=True)
    assert np.allclose(est, plane(queries), atol=1e-6)  # the drift holds any plane exactly
    far = interpolate(sensors, plane(sensors), np.array([[25.0, -10.0]]), method="universal")
    assert far[0] == pytest.approx(plane(np.array([[25.0, -10.0]]))[0], abs=1e-6)  # ... even outside the sensors
    # With a wave on top, the residual still varies: a smooth field within 2 % of its range.
    err = interpolate(sensors, smooth(sensors), queries, method="universal") - smooth(queries)
    assert np.abs(err).max() < 0.1


def test_universal_kriging_needs_a_spread_of_sensors():
    on_a_line = np.column_stack([np.arange(6.0), np.zeros(6)])
    with pytest.raises(PhenoMVSError, match="not all on one line"):
        ordinary_kriging(on_a_line, np.arange(6.0), np.zeros((1, 2)), drift="linear")
