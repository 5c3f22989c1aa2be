"""Colours of the twin's organs, RGB in [0, 1], and a procedural texture.

Conventions (the mesh's vertex colours; the sampled cloud shades them):

=========  ==========================================================
organ      colour
=========  ==========================================================
leaf       per leaf: light yellow-green when young, dark green when old
stem       light green, a little lighter than the leaves
peduncle   green, like the stem
fruit      green (unripe) through orange to red (ripe)
soil       dark brown
pot        terracotta, black or grey plastic
slab       white foil
=========  ==========================================================
"""

from __future__ import annotations

import numpy as np

STEM = (0.40, 0.58, 0.26)
PEDUNCLE = (0.36, 0.54, 0.23)
SOIL = (0.30, 0.21, 0.13)

# Fruit ripening ramp: ripeness 0, 0.5, 1.
_UNRIPE = np.array([0.32, 0.56, 0.18])
_TURNING = np.array([0.92, 0.52, 0.12])
_RIPE = np.array([0.80, 0.10, 0.07])

# Three fixed, mutually oblique unit directions for the texture's waves.
_WAVES = np.array([[0.83, 0.31, 0.46], [-0.27, 0.91, 0.31], [0.48, -0.36, 0.80]])
_WAVES /= np.linalg.norm(_WAVES, axis=1, keepdims=True)


def fruit_color(ripeness: float) -> np.ndarray:
    """(3,) RGB of a tomato at ``ripeness`` (0 green, 0.5 orange, 1 red)."""
    r = float(np.clip(ripeness, 0.0, 1.0))
    if r < 0.5:
        return _UNRIPE + (_TURNING - _UNRIPE) * (2.0 * r)
    return _TURNING + (_RIPE - _TURNING) * (2.0 * r - 1.0)


def texture(points: np.ndarray, scale: float) -> np.ndarray:
    """A smooth deterministic pattern (V,) in [-1, 1] over points (V, 3), features about ``scale`` m wide.

    A sum of three plane waves of incommensurate frequencies; it gives
    surfaces the mottling that real colour has, without a random stream.
    """
    phases = (np.asarray(points, dtype=np.float64) @ _WAVES.T) * (2.0 * np.pi / scale)
    return np.sin(phases * np.array([1.0, 1.37, 1.79])).mean(axis=1)


def textured(color: np.ndarray | tuple[float, float, float], points: np.ndarray, amplitude: float,
             scale: float) -> np.ndarray:
    """Vertex colours (V, 3): ``color`` brightened or darkened by up to ``amplitude`` with :func:`texture`."""
    brightness = 1.0 + amplitude * texture(points, scale)
    return np.clip(np.asarray(color, dtype=np.float64)[None, :] * brightness[:, None], 0.0, 1.0)
