"""A triangle mesh with per-face fields (organ labels), as the digital twin makes them."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class TriangleMesh:
    """Vertices, triangles, optional vertex colours and named per-face fields.

    Attributes
    ----------
    vertices : (V, 3) float64, metres
    triangles : (F, 3) int64, indices into ``vertices``
    vertex_colors : (V, 3) float32 in [0, 1], or None
    face_fields : dict of name -> (F,) array, e.g. ``label`` and ``instance``
    """

    vertices: np.ndarray
    triangles: np.ndarray
    vertex_colors: np.ndarray | None = None
    face_fields: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.triangles = np.ascontiguousarray(self.triangles, dtype=np.int64).reshape(-1, 3)
        if self.vertex_colors is not None:
            self.vertex_colors = np.ascontiguousarray(self.vertex_colors, dtype=np.float32).reshape(-1, 3)
            if len(self.vertex_colors) != len(self.vertices):
                raise ValueError("vertex_colors must have one row per vertex")
        for name, values in self.face_fields.items():
            values = np.asarray(values).reshape(-1)
            if len(values) != len(self.triangles):
                raise ValueError(f"face field {name!r} must have one value per triangle")
            self.face_fields[name] = values

    def triangle_areas(self) -> np.ndarray:
        """Area (F,) of each triangle, m²."""
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)

    def select_faces(self, mask: np.ndarray) -> "TriangleMesh":
        """The sub-mesh of the faces picked by a boolean mask, unused vertices dropped."""
        triangles = self.triangles[mask]
        used, inverse = np.unique(triangles, return_inverse=True)
        return TriangleMesh(
            vertices=self.vertices[used],
            triangles=inverse.reshape(-1, 3),
            vertex_colors=None if self.vertex_colors is None else self.vertex_colors[used],
            face_fields={k: v[mask] for k, v in self.face_fields.items()},
        )
