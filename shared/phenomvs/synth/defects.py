"""The defects of a real multi-view-stereo cloud, as options and as small functions.

:class:`MVSDefects` holds every option; each function below applies one
defect to arrays and takes its randomness from the generator it is given.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from phenomvs.synth.curves import unit


@dataclass(frozen=True)
class MVSDefects:
    """What :func:`~phenomvs.synth.sampling.sample_cloud` does to an ideal surface sample.

    Lengths in metres, angles in degrees. ``MVSDefects.none()`` switches all
    of them off (and keeps the model frame), for exact checks.

    Attributes
    ----------
    occlusion : keep a point only where ``min_views`` virtual cameras see it
    cameras : number of cameras, split over the rings
    camera_elevations : elevation of each ring above the plant's centre
    camera_distance : camera distance in radii of the scene's bounding sphere
    min_views : views a point needs to be reconstructed
    max_view_angle : a camera this far off the surface normal does not count
    view_saturation : point density grows with the views up to this many
        (a point seen by 3 cameras is reconstructed half as often as one seen by 6)
    density_variation : standard deviation of the log of a smooth random
        density field (0: uniform density)
    density_length : the field's wavelength, m
    noise_sigma : Gaussian noise along the surface normal, m
    noise_tangential : noise across the surface, as a fraction of ``noise_sigma``
    outlier_fraction : fraction of the points scattered uniformly in the scene's box
    outlier_margin : that box is the scene's box grown by this fraction of its size on each side
    cluster_fraction : fraction of the points in small floating clusters near the plant
    clusters : how many such clusters
    cluster_sigma : their spread, m
    shading : darkening of surfaces that face away from the light (0: none, 1: full Lambert)
    color_jitter : relative per-point colour noise
    random_pose : move the cloud by a uniformly random rotation and a translation
    max_translation : largest translation along each axis, m
    """

    occlusion: bool = True
    cameras: int = 30
    camera_elevations: tuple[float, ...] = (15.0, 45.0)
    camera_distance: float = 1.6
    min_views: int = 2
    max_view_angle: float = 80.0
    view_saturation: int = 12
    density_variation: float = 0.4
    density_length: float = 0.25
    noise_sigma: float = 0.001
    noise_tangential: float = 0.3
    outlier_fraction: float = 0.005
    outlier_margin: float = 0.15
    cluster_fraction: float = 0.002
    clusters: int = 4
    cluster_sigma: float = 0.006
    shading: float = 0.35
    color_jitter: float = 0.04
    random_pose: bool = True
    max_translation: float = 3.0

    @classmethod
    def none(cls) -> "MVSDefects":
        """No defect at all: the exact, uniformly dense surface in the model frame."""
        return cls(occlusion=False, density_variation=0.0, noise_sigma=0.0, outlier_fraction=0.0,
                   cluster_fraction=0.0, shading=0.0, color_jitter=0.0, random_pose=False)

    def but(self, **changes) -> "MVSDefects":
        """A copy with some options changed: ``MVSDefects.none().but(noise_sigma=0.001)``."""
        return replace(self, **changes)


def smooth_field(points: np.ndarray, wavelength: float, rng: np.random.Generator, waves: int = 8) -> np.ndarray:
    """A smooth random field (N,) over points (N, 3), zero mean and unit variance.

    A sum of ``waves`` plane waves in random directions, with wavelengths
    spread about ``wavelength`` and random phases.
    """
    directions = unit(rng.standard_normal((waves, 3)))
    wavenumbers = 2.0 * np.pi / (wavelength * rng.uniform(0.6, 1.6, waves))
    phases = rng.uniform(0.0, 2.0 * np.pi, waves)
    return np.sqrt(2.0 / waves) * np.cos(points @ (directions * wavenumbers[:, None]).T + phases).sum(axis=1)


def add_noise(points: np.ndarray, normals: np.ndarray, sigma: float, tangential: float,
              rng: np.random.Generator) -> np.ndarray:
    """Points (N, 3) moved by Gaussian noise: ``sigma`` along the normal, ``tangential * sigma`` in every direction."""
    along_normal = rng.normal(0.0, sigma, (len(points), 1)) * normals
    return points + along_normal + rng.normal(0.0, tangential * sigma, points.shape)


def shade_colors(colors: np.ndarray, normals: np.ndarray, shading: float, jitter: float,
                 rng: np.random.Generator) -> np.ndarray:
    """Colours (N, 3) as photographs give them: Lambert shading from a high light, and per-point noise.

    MVS colours a point from the photos that see it, so a leaf is about as
    bright on both sides; the shading uses ``|n . light|``.
    """
    light = unit(np.array([0.3, 0.2, 1.0]))
    shade = 1.0 - shading * (1.0 - np.abs(normals @ light))
    brightness = shade * (1.0 + rng.normal(0.0, jitter, len(colors)))
    tint = 1.0 + rng.normal(0.0, 0.5 * jitter, colors.shape)
    return np.clip(colors * brightness[:, None] * tint, 0.0, 1.0)


def scattered_outliers(low: np.ndarray, high: np.ndarray, count: int, margin: float,
                       rng: np.random.Generator) -> np.ndarray:
    """``count`` points (count, 3) uniform in the box [low, high] grown by ``margin`` of its size on each side."""
    grow = margin * (high - low)
    return rng.uniform(low - grow, high + grow, (count, 3))


def floating_clusters(anchors: np.ndarray, count: int, clusters: int, sigma: float,
                      rng: np.random.Generator) -> np.ndarray:
    """``count`` points (count, 3) in ``clusters`` Gaussian blobs 3 - 8 cm off random anchor points.

    Floaters of MVS: patches matched in the air beside the plant.
    """
    centres = anchors[rng.integers(len(anchors), size=clusters)]
    centres = centres + unit(rng.standard_normal((clusters, 3))) * rng.uniform(0.03, 0.08, (clusters, 1))
    members = rng.integers(clusters, size=count)
    return centres[members] + rng.normal(0.0, sigma, (count, 3))


def outlier_colors(count: int, rng: np.random.Generator) -> np.ndarray:
    """Colours (count, 3) of outliers: greys of the background, some taking a plant's green."""
    grey = rng.uniform(0.25, 0.85, (count, 1)) * np.ones((1, 3))
    greenish = rng.random(count) < 0.4
    grey[greenish] *= np.array([0.6, 1.0, 0.5])
    return np.clip(grey + rng.normal(0.0, 0.04, (count, 3)), 0.0, 1.0)


def random_pose(max_translation: float, rng: np.random.Generator) -> np.ndarray:
    """A 4x4 rigid transform: a uniformly random rotation, a translation uniform in ±``max_translation`` (m)."""
    pose = np.eye(4)
    pose[:3, :3] = Rotation.random(rng=rng).as_matrix()
    pose[:3, 3] = rng.uniform(-max_translation, max_translation, 3)
    return pose
