"""Small synthetic scenes for unit tests of the cloud stages, built from primitives.

These are not the digital twin (``phenomvs.synth``): a pot, a stem and a few
flat leaves, with exactly known geometry, cheap enough for every test.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

SOIL_RGB = (0.35, 0.25, 0.15)
POT_RGB = (0.25, 0.25, 0.27)
PLANT_RGB = (0.20, 0.55, 0.15)


def disk(rng, n, radius, z=0.0):
    r = radius * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    return np.column_stack([r * np.cos(a), r * np.sin(a), np.full(n, z)])


def cylinder(rng, n, radius, z0, z1, centre=(0.0, 0.0)):
    a = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(z0, z1, n)
    return np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), z])


def plate(rng, n, centre, u, v, half_u, half_v):
    """A flat rectangle: centre (3,), in-plane unit axes u, v, half sizes."""
    s = rng.uniform(-1, 1, (n, 2))
    return np.asarray(centre) + s[:, :1] * half_u * np.asarray(u) + s[:, 1:] * half_v * np.asarray(v)


def potted_plant(seed=0, height=0.5, pot_radius=0.1, with_pot=True, with_rim=True, noise=0.0005, density=1.0):
    """A stem with four tilted leaf plates in a pot; soil at z = 0.

    Returns (points (N, 3), colors (N, 3), labels (N,) with 0 = ground/pot,
    1 = stem, 2 = leaf) in the upright frame, and the plant's true height,
    width and depth (the leaves span known extents).
    """
    rng = np.random.default_rng(seed)
    parts, colours, labels = [], [], []

    def add(points, rgb, label):
        parts.append(points)
        colours.append(np.tile(rgb, (len(points), 1)))
        labels.append(np.full(len(points), label))

    k = lambda n: max(int(n * density), 10)  # noqa: E731
    add(disk(rng, k(12000), pot_radius), SOIL_RGB, 0)
    if with_pot:
        add(cylinder(rng, k(15000), pot_radius + 0.005, -0.15, 0.012), POT_RGB, 0)
    if with_rim:
        rim = cylinder(rng, k(3000), pot_radius + 0.002, 0.005, 0.015)
        add(rim, POT_RGB, 0)
    add(cylinder(rng, k(6000), 0.004, 0.0, height), PLANT_RGB, 1)
    # Leaves: plates reaching out to +-0.2 m (x) and +-0.12 m (y), tilted 20 degrees.
    tilt = np.radians(20)
    for z, direction, reach in [(0.15, (1, 0), 0.20), (0.25, (-1, 0), 0.20), (0.35, (0, 1), 0.12), (0.42, (0, -1), 0.12)]:
        d = np.array([*direction, 0.0])
        u = d * np.cos(tilt) + np.array([0, 0, np.sin(tilt)])
        v = np.cross([0, 0, 1], d)
        half = (reach - 0.004) / 2 / np.cos(tilt)
        centre = np.array([0, 0, z]) + d * 0.004 + u * half
        add(plate(rng, k(5000), centre, u, v, half, 0.03), PLANT_RGB, 2)
    points = np.vstack(parts)
    points += rng.normal(0, noise, points.shape)
    return points, np.vstack(colours).astype(np.float32), np.concatenate(labels)


def random_pose(seed):
    """A uniformly random rotation and a translation of up to 3 m, as 4x4."""
    rng = np.random.default_rng(seed)
    pose = np.eye(4)
    pose[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    pose[:3, 3] = rng.uniform(-3, 3, 3)
    return pose


def apply(pose, points):
    return points @ pose[:3, :3].T + pose[:3, 3]
