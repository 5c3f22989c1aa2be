"""Splitting stem contacts that are two petioles (segment.core._split_insertions)."""

import numpy as np

from phenomvs.segment.core import _apex_extension, _split_insertions


def _ring(azimuths_deg, heights, radius=0.004):
    a = np.radians(np.asarray(azimuths_deg, dtype=float))
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), np.asarray(heights, dtype=float)])


def test_two_petioles_apart_in_azimuth_are_two_contacts():
    rng = np.random.default_rng(0)
    az = np.r_[rng.uniform(0, 40, 12), rng.uniform(150, 200, 10)]
    seeds = _ring(az, rng.uniform(0, 0.004, len(az)))
    new, parent = _split_insertions(seeds, np.zeros(len(az), dtype=np.int64))
    assert len(np.unique(new)) == 2
    assert len(np.unique(new[:12])) == 1 and len(np.unique(new[12:])) == 1 and new[0] != new[12]
    assert (parent < 0).all()  # both marked as halves of one split contact


def test_one_petiole_or_a_ring_stays_one_contact():
    rng = np.random.default_rng(1)
    one_side = _ring(rng.uniform(10, 100, 30), rng.uniform(0, 0.005, 30))
    ring = _ring(np.linspace(0, 360, 40, endpoint=False), rng.uniform(0, 0.004, 40))
    for seeds in (one_side, ring):
        new, parent = _split_insertions(seeds, np.zeros(len(seeds), dtype=np.int64))
        assert len(np.unique(new)) == 1 and (parent >= 0).all()


def test_two_petioles_apart_in_height_are_two_contacts():
    rng = np.random.default_rng(2)
    seeds = _ring(rng.uniform(0, 120, 20), np.r_[rng.uniform(0, 0.004, 10), rng.uniform(0.016, 0.02, 10)])
    new, _ = _split_insertions(seeds, np.zeros(20, dtype=np.int64))
    assert len(np.unique(new)) == 2 and len(np.unique(new[:10])) == 1 and new[0] != new[10]


def test_apex_extension_continues_the_axis_upward():
    axis = np.column_stack([np.zeros(30), np.zeros(30), np.linspace(0, 0.29, 30)])
    ext, radius = _apex_extension(axis, np.full(30, 0.003))
    assert len(ext) > len(axis) and len(radius) == len(ext)
    assert np.allclose(ext[len(axis):, :2], 0.0) and 0.31 <= ext[-1, 2] <= 0.33
