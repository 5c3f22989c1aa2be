import numpy as np
import pytest

from phenomvs.evaluate import cloud_distances, mape, r2


def test_r2_and_mape_known_values():
    m = np.array([1.0, 2.0, 3.0, 4.0])
    assert r2(m, m) == 1.0
    assert r2(m, np.full(4, 2.5)) == pytest.approx(0.0)
    assert r2(m, m + 1) == pytest.approx(1 - 4 / 5)  # no refitting: a bias costs
    assert mape(m, m * 1.1) == pytest.approx(10.0)
    assert mape([2.0], [1.0]) == pytest.approx(50.0)
    with pytest.raises(ValueError):
        mape([0.0], [1.0])
    with pytest.raises(ValueError):
        r2([1.0, 2.0], [1.0])


def test_cloud_distances():
    a = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    b = np.vstack([a, [[0, 0, 0.5]]])
    d = cloud_distances(a, b, threshold=0.1)
    assert d.hausdorff == pytest.approx(0.5)
    assert d.precision == 1.0 and d.recall == 0.75
    assert d.f_score == pytest.approx(2 * 0.75 / 1.75)
    assert d.chamfer == pytest.approx(0.5 * (0 + 0.5 / 4))
