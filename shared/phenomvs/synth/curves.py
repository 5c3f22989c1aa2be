"""Space curves as dense polylines: arc length, interpolation and tube frames.

Every axis of the twin (main stem, petiole and rachis, peduncle, pedicel) is
a :class:`Polyline` dense enough (a millimetre or so between vertices) that
its arc length and its linear interpolation are exact to well under a
micrometre for the gentle curvatures of a plant.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Polyline:
    """A curve given by its vertices.

    Attributes
    ----------
    points : (K, 3) float64, metres, K >= 2
    arc : (K,) float64
        Arc length from the first vertex to each vertex, metres (computed).
    """

    points: np.ndarray
    arc: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.points = np.ascontiguousarray(self.points, dtype=np.float64).reshape(-1, 3)
        if len(self.points) < 2:
            raise ValueError("a polyline needs at least two points")
        steps = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self.arc = np.concatenate([[0.0], np.cumsum(steps)])

    @property
    def length(self) -> float:
        """Total arc length, metres."""
        return float(self.arc[-1])

    @property
    def start(self) -> np.ndarray:
        return self.points[0]

    @property
    def end(self) -> np.ndarray:
        return self.points[-1]

    def at(self, s: np.ndarray | float) -> np.ndarray:
        """Points (..., 3) at arc positions ``s`` (clipped to the curve)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        return np.stack([np.interp(s, self.arc, self.points[:, i]) for i in range(3)], axis=-1)

    def tangent_at(self, s: np.ndarray | float) -> np.ndarray:
        """Unit tangents (..., 3) at arc positions ``s``: the direction of the segment holding s."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        segment = np.clip(np.searchsorted(self.arc, s, side="right") - 1, 0, len(self.points) - 2)
        direction = self.points[segment + 1] - self.points[segment]
        return direction / np.linalg.norm(direction, axis=-1, keepdims=True)

    def resampled(self, step: float, start: float = 0.0, stop: float | None = None) -> "Polyline":
        """The piece between arc positions ``start`` and ``stop`` with vertices at most ``step`` apart."""
        stop = self.length if stop is None else min(stop, self.length)
        count = max(2, int(np.ceil((stop - start) / step)) + 1)
        return Polyline(self.at(np.linspace(start, stop, count)))


def integrate_directions(start: np.ndarray, directions: np.ndarray, step: float) -> Polyline:
    """The curve from ``start`` whose unit tangent at arc ``i * step`` is ``directions[i]``.

    Parameters
    ----------
    start : (3,) metres
    directions : (K, 3) unit vectors, K >= 2
    step : arc length between consecutive directions, metres

    The trapezoidal rule makes the vertex spacing the mean of two unit
    vectors times ``step``, a hair under ``step`` where the curve bends;
    the :class:`Polyline` measures its own arc length, so nothing downstream
    depends on the nominal spacing.
    """
    midpoints = 0.5 * (directions[1:] + directions[:-1]) * step
    offsets = np.vstack([np.zeros(3), np.cumsum(midpoints, axis=0)])
    return Polyline(np.asarray(start, dtype=np.float64) + offsets)


def direction_from_angles(azimuth: np.ndarray, elevation: np.ndarray) -> np.ndarray:
    """Unit vectors (..., 3) from azimuth (from +x, counter-clockwise) and elevation above the xy plane, radians."""
    azimuth, elevation = np.broadcast_arrays(np.asarray(azimuth, float), np.asarray(elevation, float))
    cos_e = np.cos(elevation)
    return np.stack([cos_e * np.cos(azimuth), cos_e * np.sin(azimuth), np.sin(elevation)], axis=-1)


def tube_frames(tangents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normal and binormal (K, 3) each, perpendicular to unit ``tangents`` (K, 3).

    The frames hang off one fixed reference direction: the direction the
    tangents vary least along (their smallest singular vector). For plane
    curves that is the plane's normal and for straight ones any perpendicular,
    so the frames do not twist; the plant's axes are all close to one of the
    two. ``(normal, binormal, tangent)`` is right-handed, which makes the
    tubes of :mod:`phenomvs.synth.meshing` face outwards.
    """
    tangents = np.asarray(tangents, dtype=np.float64)
    reference = np.linalg.svd(tangents, full_matrices=False)[2][-1]
    normal = reference - (tangents @ reference)[:, None] * tangents
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    if length.min() < 1e-3:
        raise ValueError("curve turns too far for fixed-reference tube frames")
    normal /= length
    binormal = np.cross(tangents, normal)
    return normal, binormal


def unit(vectors: np.ndarray) -> np.ndarray:
    """Vectors (..., 3) scaled to unit length."""
    vectors = np.asarray(vectors, dtype=np.float64)
    return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)
