"""A fast binary PLY writer for the capture's true mesh (the same layout as :func:`phenomvs.cloud.io.write_mesh`).

plyfile writes a list property (the face's ``vertex_indices``) one row at a
time: about 5 s for a twin's 150 000 faces. Every face here is a triangle, so
the face element is one fixed-size numpy record array and one ``tofile``.
:func:`phenomvs.cloud.io.read_mesh` reads the result back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phenomvs.cloud.mesh import TriangleMesh

_PLY_TYPES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
              "f4": "float", "f8": "double"}


def _ply_field(values: np.ndarray) -> np.ndarray:
    """A face field as a little-endian type PLY has (no booleans or 64-bit integers)."""
    values = np.asarray(values)
    if values.dtype == np.bool_:
        values = values.astype(np.uint8)
    elif values.dtype.kind in "iu" and values.dtype.itemsize == 8:
        values = values.astype(np.int32)
    return values.astype(values.dtype.newbyteorder("<"))


def write_triangle_mesh(path: str | Path, mesh: TriangleMesh) -> Path:
    """Write ``mesh`` as binary little-endian PLY: x y z (float), red green blue (uchar), faces with their fields."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    vertex_fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if mesh.vertex_colors is not None:
        vertex_fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertices = np.empty(len(mesh.vertices), dtype=vertex_fields)
    for k, axis in enumerate("xyz"):
        vertices[axis] = mesh.vertices[:, k]
    if mesh.vertex_colors is not None:
        rgb = np.clip(np.rint(mesh.vertex_colors * 255.0), 0, 255).astype(np.uint8)
        for k, name in enumerate(("red", "green", "blue")):
            vertices[name] = rgb[:, k]
    fields = {name: _ply_field(values) for name, values in mesh.face_fields.items()}
    faces = np.empty(len(mesh.triangles), dtype=[("n", "u1"), ("vertex_indices", "<i4", (3,))]
                     + [(name, values.dtype) for name, values in fields.items()])
    faces["n"] = 3
    faces["vertex_indices"] = mesh.triangles
    for name, values in fields.items():
        faces[name] = values
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(vertices)}"]
    header += [f"property {_PLY_TYPES[np.dtype(t).str[1:]]} {name}" for name, t in vertex_fields]
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    header += [f"property {_PLY_TYPES[values.dtype.str[1:]]} {name}" for name, values in fields.items()]
    header.append("end_header")
    with path.open("wb") as handle:
        handle.write(("\n".join(header) + "\n").encode("ascii"))
        vertices.tofile(handle)
        faces.tofile(handle)
    return path
