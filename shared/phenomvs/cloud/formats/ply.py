"""PLY, ASCII or binary: point clouds (a ``vertex`` element) and triangle meshes (``vertex`` and ``face``).

Reading
    x y z; red/green/blue (or r/g/b, diffuse_*); nx ny nz; every other vertex
    property is a field under its own name, with its own dtype. plyfile reads
    the file, except for the common ASCII case, an ASCII PLY whose only
    element holding rows is ``vertex`` with scalar properties: that block is
    parsed by ``np.loadtxt`` (plyfile goes through Python line by line,
    over 10 s per million points). Whatever that parse does not take as
    plyfile would (a malformed row, a blank line, more rows than the header
    says) goes back to plyfile, so every error reads as it does from plyfile;
    a file cut at the end of a line is reported by the fast path itself.
Writing
    x y z as float32 (float64 beyond 1 km from the origin), nx ny nz float32,
    red green blue uchar, then the fields (bool as uchar, 64-bit integers
    narrowed to 32 bits, refused when they do not fit). ASCII data is the
    bytes plyfile writes (``%.18g``, integers exactly), formatted a chunk of
    rows at a time instead of by one ``np.savetxt`` call a row.
"""

from __future__ import annotations

import io
import re
import warnings
from pathlib import Path

import numpy as np
import plyfile

from phenomvs.cloud.formats.common import (
    COLOR_NAMES,
    NORMAL_NAMES,
    colors_to_uint8,
    colors_to_unit,
    coord_dtype,
    narrow,
    one_line,
    sniff,
    write_rows,
)
from phenomvs.cloud.mesh import TriangleMesh
from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.errors import CloudFormatError

# ------------------------------------------------------------------ reading


def read_ply(path: Path) -> PointCloud:
    with path.open("rb") as handle:
        head = handle.read(4096)
    if not head.startswith(b"ply"):
        raise CloudFormatError(f"{path}: not a PLY file (it does not start with 'ply'){sniff(head)}")
    vertex = _read_ascii_vertices(path)
    if vertex is None:
        vertex = _read_vertices_with_plyfile(path)
    names = vertex.dtype.names or ()
    missing = [axis for axis in "xyz" if axis not in names]
    if missing:
        raise CloudFormatError(f"{path}: PLY vertices lack the coordinate(s) {', '.join(missing)}")
    points = np.column_stack([vertex[axis] for axis in "xyz"]).astype(np.float64)
    used = {"x", "y", "z"}

    colors = None
    for triple in COLOR_NAMES:
        if all(name in names for name in triple):
            colors = colors_to_unit(np.column_stack([vertex[name] for name in triple]))
            used.update(triple)
            break
    normals = None
    if all(name in names for name in NORMAL_NAMES):
        normals = np.column_stack([vertex[name] for name in NORMAL_NAMES])
        used.update(NORMAL_NAMES)
    fields = {name: np.array(vertex[name]) for name in names if name not in used}
    return PointCloud(points, colors=colors, normals=normals, fields=fields)


def _read_ascii_vertices(path: Path) -> np.ndarray | None:
    """The vertex rows of an ASCII point-cloud PLY, by ``np.loadtxt``; None where plyfile must read the file.

    The rows are taken only when every line up to the last row is one
    well-formed row (blank lines after it are fine: plyfile stops at the
    header's count) and there are no more rows than the header says: then
    plyfile would read the same values (it parses each token by the
    property's numpy type, as ``np.loadtxt`` does). Fewer rows is a file cut
    short at a line end, said as plyfile's early end-of-file is.
    """
    parse_header = getattr(plyfile.PlyData, "_parse_header", None)  # plyfile 1.x; without it plyfile reads all
    if parse_header is None:
        return None
    with path.open("rb") as handle:
        try:
            header = parse_header(handle)
        except Exception:  # a bad header: plyfile says what is wrong
            return None
        if not header.text or "vertex" not in header:
            return None
        element = header["vertex"]
        if any(other.count for other in header.elements if other is not element):
            return None  # faces (a mesh) or other data: plyfile reads them
        if any(isinstance(prop, plyfile.PlyListProperty) for prop in element.properties):
            return None
        try:
            dtype = element.dtype()
        except Exception:  # e.g. a property named twice
            return None
        body = handle.read()
    if not body.isascii():
        return None  # plyfile decodes the data as ASCII
    data = body.rstrip()  # blank lines after the last row are no rows (plyfile stops at the header's count)
    lines = data.count(b"\n") + 1 if data else 0
    rows = np.empty(0, dtype=dtype)
    if lines:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # e.g. a deprecated way of parsing a number
                rows = np.loadtxt(io.BytesIO(data), dtype=dtype, comments=None, ndmin=1)
        except Exception:
            return None
    if len(rows) != lines or len(rows) > element.count:
        return None  # blank lines between rows, or more rows than the header says: plyfile and the size check judge them
    if len(rows) < element.count:
        if (body and not data) or body[len(data):].lstrip(b" \t\x0b\x0c") not in (b"", b"\n", b"\r\n", b"\r"):
            return None  # plyfile takes a blank line after the last row for a row, and says so
        raise CloudFormatError(f"{path}: truncated: expected {element.count} vertices, file ends after {len(rows)}")
    return rows


def _read_vertices_with_plyfile(path: Path) -> np.ndarray:
    try:
        ply = plyfile.PlyData.read(str(path))
    except plyfile.PlyElementParseError as exc:
        element = exc.element
        what = "vertices" if element is not None and element.name == "vertex" else f"{getattr(element, 'name', '?')!r} elements"
        if "early end-of-file" in exc.message and element is not None:
            raise CloudFormatError(f"{path}: truncated: expected {element.count} {what}, file ends after {exc.row}") from exc
        raise CloudFormatError(f"{path}: corrupt PLY data: {one_line(exc)}") from exc
    except plyfile.PlyHeaderParseError as exc:
        raise CloudFormatError(f"{path}: bad PLY header: {one_line(exc)}") from exc
    if "vertex" not in ply:
        raise CloudFormatError(f"{path}: PLY has no 'vertex' element")
    _check_ply_size(path, ply)
    return ply["vertex"].data


def _check_ply_size(path: Path, ply: plyfile.PlyData) -> None:
    """plyfile ignores data after the last element: catch a header that says too few rows."""
    if any(isinstance(prop, plyfile.PlyListProperty) for element in ply.elements for prop in element.properties):
        return  # rows vary in size; nothing cheap to check
    with path.open("rb") as handle:
        match = re.search(rb"end_header\r?\n", handle.read(65536))
    if match is None:
        return
    rows = sum(element.count for element in ply.elements)
    single = len(ply.elements) == 1 and ply.elements[0].name == "vertex"
    if ply.text:
        body = path.read_bytes()[match.end():]
        if body.count(b"\n") + 1 <= rows:  # cheap bound first
            return
        held = sum(1 for line in body.splitlines() if line.strip())
        if held > rows:
            detail = f"header says {rows} vertices, data holds {held}" if single else f"{held} data lines, the header's elements need {rows}"
            raise CloudFormatError(f"{path}: {detail}")
        return
    available = path.stat().st_size - match.end()
    expected = sum(element.count * element.data.dtype.itemsize for element in ply.elements)
    row_size = max(ply.elements[-1].data.dtype.itemsize, 1)
    if available - expected >= row_size:
        if single:
            detail = f"header says {rows} vertices, data holds {available // row_size}"
        else:
            detail = f"{available - expected} bytes of data after the last element"
        raise CloudFormatError(f"{path}: {detail}")


def read_mesh(path: Path) -> TriangleMesh:
    try:
        ply = plyfile.PlyData.read(str(path))
        vertex, face = ply["vertex"].data, ply["face"].data
    except Exception as exc:
        raise CloudFormatError(f"{path}: cannot read as a PLY mesh: {one_line(exc)}") from exc
    names = vertex.dtype.names
    vertices = np.column_stack([vertex[axis] for axis in "xyz"])
    colors = None
    if all(n in names for n in COLOR_NAMES[0]):
        colors = colors_to_unit(np.column_stack([vertex[n] for n in COLOR_NAMES[0]]))
    index_name = "vertex_indices" if "vertex_indices" in face.dtype.names else "vertex_index"
    triangles = np.stack(face[index_name]).astype(np.int64)
    if triangles.ndim != 2 or triangles.shape[1] != 3:
        raise CloudFormatError(f"{path}: only triangle meshes are supported")
    face_fields = {n: np.asarray(face[n]) for n in face.dtype.names if n != index_name}
    return TriangleMesh(vertices, triangles, vertex_colors=colors, face_fields=face_fields)


# ------------------------------------------------------------------ writing


def write_ply(path: Path, cloud: PointCloud, *, binary: bool) -> None:
    coord_type = coord_dtype(cloud)
    columns: list[tuple[str, np.ndarray]] = [(axis, cloud.points[:, i].astype(coord_type)) for i, axis in enumerate("xyz")]
    if cloud.normals is not None:
        columns += [(name, cloud.normals[:, i].astype(np.float32)) for i, name in enumerate(NORMAL_NAMES)]
    if cloud.colors is not None:
        rgb = colors_to_uint8(cloud.colors)
        columns += [(name, rgb[:, i]) for i, name in enumerate(COLOR_NAMES[0])]
    for name, values in cloud.fields.items():
        values = narrow(path, name, values, "PLY")
        if values.dtype.itemsize == 8 and values.dtype.kind in "iu":
            raise CloudFormatError(f"{path}: field {name!r} holds integers beyond 32 bits, which PLY cannot store")
        columns.append((name, values))
    _write_elements(path, [("vertex", _record(len(cloud), columns))], binary=binary)


def write_mesh(path: Path, mesh: TriangleMesh, *, binary: bool) -> None:
    vertex_columns = [(axis, mesh.vertices[:, i].astype(np.float32)) for i, axis in enumerate("xyz")]
    if mesh.vertex_colors is not None:
        rgb = np.clip(np.rint(mesh.vertex_colors * 255.0), 0, 255).astype(np.uint8)
        vertex_columns += [(name, rgb[:, i]) for i, name in enumerate(COLOR_NAMES[0])]
    face_columns = [("vertex_indices", mesh.triangles.astype(np.int32))]
    face_columns += [(name, _ply_scalar(values)) for name, values in mesh.face_fields.items()]
    elements = [("vertex", _record(len(mesh.vertices), vertex_columns)), ("face", _record(len(mesh.triangles), face_columns))]
    _write_elements(path, elements, binary=binary)


def _record(n: int, columns: list[tuple[str, np.ndarray]]) -> np.ndarray:
    """One structured array of ``n`` rows; a 2-D column becomes a fixed-length list property."""
    record = np.empty(n, dtype=[(name, values.dtype, values.shape[1:]) for name, values in columns])
    for name, values in columns:
        record[name] = values
    return record


def _packed(data: np.ndarray) -> np.ndarray:
    """``data`` as PLY's binary little-endian rows: a fixed-length column becomes ``uchar count, values``."""
    fields = []
    for name in data.dtype.names:
        dtype = data.dtype[name]
        if dtype.shape:
            fields.append((f"{name}__count", "u1"))
            fields.append((name, dtype.base.newbyteorder("<"), dtype.shape))
        else:
            fields.append((name, dtype.newbyteorder("<")))
    packed = np.empty(len(data), dtype=fields)
    for name in data.dtype.names:
        if data.dtype[name].shape:
            packed[f"{name}__count"] = data.dtype[name].shape[0]
        packed[name] = data[name]
    return packed


def _ply_scalar(values: np.ndarray) -> np.ndarray:
    """PLY has no 64-bit integers or booleans: narrow them to a type it has."""
    values = np.asarray(values)
    if values.dtype == np.bool_:
        return values.astype(np.uint8)
    if values.dtype.kind in "iu" and values.dtype.itemsize == 8:
        return values.astype(np.int32)
    return values


def _write_elements(path: Path, elements: list[tuple[str, np.ndarray]], *, binary: bool) -> None:
    ply = plyfile.PlyData([plyfile.PlyElement.describe(data, name) for name, data in elements], text=not binary,
                          byte_order="<")
    if binary:
        # plyfile writes list properties one row at a time (seconds for a mesh); ours all have a fixed
        # length, so each element is one packed record array: a count byte before every list column.
        with path.open("wb") as handle:
            handle.write(ply.header.encode("ascii") + b"\n")
            for _, data in elements:
                _packed(data).tofile(handle)
        return
    # plyfile's own ASCII writer calls np.savetxt once a row; these are the same bytes, a chunk of rows at a time.
    with path.open("wb") as handle:
        handle.write(ply.header.encode("ascii") + b"\n")
        for _, data in elements:
            columns: list[np.ndarray] = []
            for name in data.dtype.names:
                values = data[name]
                if values.ndim == 2:  # a list property: its length, then its items
                    columns.append(np.full(len(values), values.shape[1]))
                    columns += [values[:, k] for k in range(values.shape[1])]
                else:
                    columns.append(values)
            formats = ["%d" if values.dtype.kind in "iu" else "%.18g" for values in columns]
            write_rows(handle, columns, formats, " ")


def write_lines(path: Path, vertices: np.ndarray, edges: np.ndarray) -> None:
    """Binary PLY of (V, 3) vertices and an ``edge`` element (vertex1, vertex2)."""
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    vertex = np.empty(len(vertices), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    for i, axis in enumerate("xyz"):
        vertex[axis] = vertices[:, i]
    edge = np.empty(len(edges), dtype=[("vertex1", "i4"), ("vertex2", "i4")])
    edge["vertex1"], edge["vertex2"] = edges[:, 0], edges[:, 1]
    elements = [plyfile.PlyElement.describe(vertex, "vertex"), plyfile.PlyElement.describe(edge, "edge")]
    plyfile.PlyData(elements).write(str(path))
