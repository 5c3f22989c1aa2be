"""The point-cloud container used across the core."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class PointCloud:
    """Points with optional colours, normals and named per-point fields.

    Attributes
    ----------
    points : (N, 3) float64
        Coordinates, metres once the cloud is metric.
    colors : (N, 3) float32 in [0, 1], or None
    normals : (N, 3) float32, or None
    fields : dict of name -> (N,) array
        Any other per-point scalar property (labels, instance ids,
        confidence ...), kept with its own dtype.
    """

    points: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None
    fields: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.points = _rows_of_three("points", self.points, np.float64)
        n = len(self.points)
        if self.colors is not None:
            self.colors = _rows_of_three("colors", self.colors, np.float32)
            _check_length("colors", self.colors, n)
        if self.normals is not None:
            self.normals = _rows_of_three("normals", self.normals, np.float32)
            _check_length("normals", self.normals, n)
        for name, values in self.fields.items():
            values = np.asarray(values).reshape(-1)
            _check_length(f"field {name!r}", values, n)
            self.fields[name] = values

    def __len__(self) -> int:
        return len(self.points)

    def select(self, index: np.ndarray) -> "PointCloud":
        """A new cloud of the points picked by a boolean mask or an index array."""
        return PointCloud(
            points=self.points[index],
            colors=None if self.colors is None else self.colors[index],
            normals=None if self.normals is None else self.normals[index],
            fields={k: v[index] for k, v in self.fields.items()},
        )

    def transformed(self, transform: np.ndarray) -> "PointCloud":
        """A new cloud moved by a 4x4 rigid (or similarity) transform."""
        transform = np.asarray(transform, dtype=np.float64)
        linear, offset = transform[:3, :3], transform[:3, 3]
        normals = None
        if self.normals is not None:
            normals = self.normals @ linear.T
            norm = np.linalg.norm(normals, axis=1, keepdims=True)
            normals = normals / np.where(norm > 0, norm, 1.0)
        return PointCloud(
            points=self.points @ linear.T + offset,
            colors=self.colors,
            normals=normals,
            fields=dict(self.fields),
        )

    def finite_mask(self) -> np.ndarray:
        """Boolean mask (N,) of points whose three coordinates are finite."""
        return np.isfinite(self.points).all(axis=1)


def _rows_of_three(name: str, values, dtype) -> np.ndarray:
    values = np.ascontiguousarray(values, dtype=dtype)
    if values.size == 0:
        return values.reshape(0, 3)
    if values.ndim != 2 or values.shape[1] != 3:
        raise ValueError(f"{name} must be an (N, 3) array, got shape {values.shape}")
    return values


def _check_length(name: str, values: np.ndarray, n: int) -> None:
    if len(values) != n:
        raise ValueError(f"{name} has {len(values)} rows, the cloud has {n} points")
