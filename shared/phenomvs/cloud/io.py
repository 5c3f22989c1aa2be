"""Reading and writing point clouds and meshes.

Formats are chosen by file extension:

=========  ======================================================  =====  =====
extension  format                                                  read   write
=========  ======================================================  =====  =====
``.ply``   PLY, ASCII or binary; colours, normals, any scalar      yes    yes
           per-point property (labels)
=========  ======================================================  =====  =====

Every failure to read a file (missing, empty, truncated, not the format its
name says, no finite points) raises :class:`~phenomvs.errors.CloudFormatError`
or :class:`~phenomvs.errors.EmptyCloudError` with a one-line message.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import plyfile

from phenomvs.cloud.mesh import TriangleMesh
from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.errors import CloudFormatError, EmptyCloudError

_COLOR_NAMES = (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue"))
_NORMAL_NAMES = ("nx", "ny", "nz")


def read_cloud(path: str | Path) -> PointCloud:
    """Read a point cloud from a file, the format chosen by its extension.

    Points with non-finite coordinates are kept: the caller decides (the
    pipeline drops them and says how many). A file with no points at all
    raises :class:`EmptyCloudError`.
    """
    path = Path(path)
    if not path.is_file():
        raise CloudFormatError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise CloudFormatError(f"{path}: the file is empty")
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        known = ", ".join(sorted(_READERS))
        raise CloudFormatError(f"{path}: unknown point-cloud format {path.suffix!r} (known: {known})")
    try:
        cloud = reader(path)
    except (CloudFormatError, EmptyCloudError):
        raise
    except Exception as exc:  # the format libraries raise many kinds; the user needs one line
        raise CloudFormatError(f"{path}: cannot read as {path.suffix.lstrip('.').upper()}: {_one_line(exc)}") from exc
    if len(cloud) == 0:
        raise EmptyCloudError(f"{path}: the file holds no points")
    return cloud


def write_cloud(path: str | Path, cloud: PointCloud, *, binary: bool = True) -> Path:
    """Write a point cloud; the format is chosen by the extension. Returns the path."""
    path = Path(path)
    writer = _WRITERS.get(path.suffix.lower())
    if writer is None:
        known = ", ".join(sorted(_WRITERS))
        raise CloudFormatError(f"{path}: cannot write format {path.suffix!r} (known: {known})")
    path.parent.mkdir(parents=True, exist_ok=True)
    writer(path, cloud, binary=binary)
    return path


# --------------------------------------------------------------------- PLY


def _read_ply(path: Path) -> PointCloud:
    ply = plyfile.PlyData.read(str(path))
    if "vertex" not in ply:
        raise CloudFormatError(f"{path}: PLY has no 'vertex' element")
    vertex = ply["vertex"].data
    names = vertex.dtype.names or ()
    missing = [axis for axis in "xyz" if axis not in names]
    if missing:
        raise CloudFormatError(f"{path}: PLY vertices lack the coordinate(s) {', '.join(missing)}")
    points = np.column_stack([vertex[axis] for axis in "xyz"]).astype(np.float64)
    used = {"x", "y", "z"}

    colors = None
    for triple in _COLOR_NAMES:
        if all(name in names for name in triple):
            colors = _colors_to_unit(np.column_stack([vertex[name] for name in triple]))
            used.update(triple)
            break
    normals = None
    if all(name in names for name in _NORMAL_NAMES):
        normals = np.column_stack([vertex[name] for name in _NORMAL_NAMES])
        used.update(_NORMAL_NAMES)
    fields = {name: np.asarray(vertex[name]) for name in names if name not in used}
    return PointCloud(points, colors=colors, normals=normals, fields=fields)


def _write_ply(path: Path, cloud: PointCloud, *, binary: bool) -> None:
    # float32 keeps 0.1 mm up to 1 km from the origin; georeferenced clouds need doubles.
    coord_type = np.float64 if np.abs(cloud.points).max(initial=0.0) > 1e3 else np.float32
    columns: list[tuple[str, np.ndarray]] = [(axis, cloud.points[:, i].astype(coord_type)) for i, axis in enumerate("xyz")]
    if cloud.normals is not None:
        columns += [(name, cloud.normals[:, i].astype(np.float32)) for i, name in enumerate(_NORMAL_NAMES)]
    if cloud.colors is not None:
        rgb = np.clip(np.rint(cloud.colors * 255.0), 0, 255).astype(np.uint8)
        columns += [(name, rgb[:, i]) for i, name in enumerate(_COLOR_NAMES[0])]
    columns += [(name, _ply_scalar(values)) for name, values in cloud.fields.items()]
    vertex = np.empty(len(cloud), dtype=[(name, values.dtype) for name, values in columns])
    for name, values in columns:
        vertex[name] = values
    element = plyfile.PlyElement.describe(vertex, "vertex")
    plyfile.PlyData([element], text=not binary).write(str(path))


def write_mesh(path: str | Path, mesh: TriangleMesh, *, binary: bool = True) -> Path:
    """Write a triangle mesh as PLY, with vertex colours and per-face fields."""
    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise CloudFormatError(f"{path}: meshes are written as .ply")
    path.parent.mkdir(parents=True, exist_ok=True)
    vertex_columns = [(axis, mesh.vertices[:, i].astype(np.float32)) for i, axis in enumerate("xyz")]
    if mesh.vertex_colors is not None:
        rgb = np.clip(np.rint(mesh.vertex_colors * 255.0), 0, 255).astype(np.uint8)
        vertex_columns += [(name, rgb[:, i]) for i, name in enumerate(_COLOR_NAMES[0])]
    vertex = np.empty(len(mesh.vertices), dtype=[(n, v.dtype) for n, v in vertex_columns])
    for name, values in vertex_columns:
        vertex[name] = values

    face_columns = [(name, _ply_scalar(values)) for name, values in mesh.face_fields.items()]
    face = np.empty(len(mesh.triangles), dtype=[("vertex_indices", "i4", (3,))] + [(n, v.dtype) for n, v in face_columns])
    face["vertex_indices"] = mesh.triangles.astype(np.int32)
    for name, values in face_columns:
        face[name] = values
    elements = [plyfile.PlyElement.describe(vertex, "vertex"), plyfile.PlyElement.describe(face, "face")]
    plyfile.PlyData(elements, text=not binary).write(str(path))
    return path


def read_mesh(path: str | Path) -> TriangleMesh:
    """Read a triangle mesh PLY written by :func:`write_mesh` (or any triangle PLY)."""
    path = Path(path)
    try:
        ply = plyfile.PlyData.read(str(path))
        vertex, face = ply["vertex"].data, ply["face"].data
    except Exception as exc:
        raise CloudFormatError(f"{path}: cannot read as a PLY mesh: {_one_line(exc)}") from exc
    names = vertex.dtype.names
    vertices = np.column_stack([vertex[axis] for axis in "xyz"])
    colors = None
    if all(n in names for n in _COLOR_NAMES[0]):
        colors = _colors_to_unit(np.column_stack([vertex[n] for n in _COLOR_NAMES[0]]))
    index_name = "vertex_indices" if "vertex_indices" in face.dtype.names else "vertex_index"
    triangles = np.stack(face[index_name]).astype(np.int64)
    if triangles.ndim != 2 or triangles.shape[1] != 3:
        raise CloudFormatError(f"{path}: only triangle meshes are supported")
    face_fields = {n: np.asarray(face[n]) for n in face.dtype.names if n != index_name}
    return TriangleMesh(vertices, triangles, vertex_colors=colors, face_fields=face_fields)


# ----------------------------------------------------------------- helpers


def _colors_to_unit(rgb: np.ndarray) -> np.ndarray:
    """Colours (N, 3) of any dtype to float32 in [0, 1]."""
    if np.issubdtype(rgb.dtype, np.integer):
        scale = 65535.0 if rgb.max(initial=0) > 255 else 255.0
        return (rgb / scale).astype(np.float32)
    rgb = rgb.astype(np.float32)
    return rgb / 255.0 if rgb.max(initial=0.0) > 1.0 else rgb


def _ply_scalar(values: np.ndarray) -> np.ndarray:
    """PLY has no 64-bit integers or booleans: narrow them to a type it has."""
    values = np.asarray(values)
    if values.dtype == np.bool_:
        return values.astype(np.uint8)
    if values.dtype.kind in "iu" and values.dtype.itemsize == 8:
        return values.astype(np.int32)
    return values


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


_READERS = {".ply": _read_ply}
_WRITERS = {".ply": _write_ply}
