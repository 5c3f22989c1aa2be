"""Reading and writing point clouds and meshes.

Formats are chosen by file extension (case-insensitive):

=====================  ====================================================  =====  ======
extension              format                                                read   write
=====================  ====================================================  =====  ======
``.ply``               PLY, ASCII or binary; colours, normals, any scalar    yes    yes
                       per-point property (labels)
``.pcd``               PCL point cloud data: ``ascii``, ``binary`` and       yes    binary,
                       ``binary_compressed`` (LZF); x y z, normal_x/y/z,            ascii
                       rgb/rgba (packed float or uint32), any scalar field
``.xyz`` ``.txt``      text columns, whitespace- or comma-separated; x y z,  yes    yes
``.csv`` ``.pts``      optional r g b, further columns as fields; header
                       line optional; ``.pts`` may start with a point count
``.las`` ``.laz``      ASPRS LAS 1.0-1.4 (LAZ through lazrs); scaled         yes    yes
                       coordinates, 16-bit colours, intensity,
                       classification, extra dimensions
=====================  ====================================================  =====  ======

Every failure to read a file (missing, empty, truncated, not the format its
name says, no points) raises :class:`~phenomvs.errors.CloudFormatError` or
:class:`~phenomvs.errors.EmptyCloudError` with a one-line message that names
the file and says what is wrong, e.g. ``x.pcd: header says 1000 points, data
holds 412``. Points with NaN or infinite coordinates are *kept* on reading (an
organised PCD marks missing pixels so); :meth:`PointCloud.finite_mask` finds
them and the pipeline drops them.

What lands where
----------------
``PointCloud.points`` (float64), ``colors`` (float32 in [0, 1]: 8-bit values
divided by 255, 16-bit ones by 65535), ``normals`` (float32) and ``fields``
(every other per-point value, with its own dtype):

PLY
    x y z; red/green/blue (or r/g/b, diffuse_*); nx ny nz; every other vertex
    property is a field under its own name.
PCD
    x y z; normal_x normal_y normal_z; ``rgb``/``rgba`` unpacked from PCL's
    0xAARRGGBB (stored as a float's bits or as uint32; in ASCII files PCL
    writes the uint32 as an integer, which is what is expected, though a
    float written as text is decoded too; ``rgb`` is taken before ``rgba``
    when a file has both, the other staying a uint32 field). An ``rgba``
    field whose alpha is not 255 everywhere also gives an ``alpha`` field
    (uint8). Other fields
    keep their name and type; a field with COUNT k > 1 becomes k fields
    ``name_0`` ... ``name_{k-1}``; padding fields named ``_`` are skipped.
    VIEWPOINT is ignored (points are returned as stored). An organised cloud
    (HEIGHT > 1) is returned row by row, its NaN points kept, so
    ``points.reshape(HEIGHT, WIDTH, 3)`` restores the grid. As in PCL, WIDTH
    0 and HEIGHT 0 mean an unorganised cloud of POINTS points; otherwise WIDTH
    x HEIGHT must equal POINTS, and the data must hold exactly POINTS points.
Text (``.xyz`` ``.txt`` ``.csv`` ``.pts``)
    Lines starting with ``#`` or ``//`` are comments, blank lines are
    skipped; values are separated by whitespace, commas or semicolons.
    Columns are named, in this order of precedence:

    1. the ``fields=`` argument of :func:`read_cloud`, one name per column
       (``None``, ``""`` or ``"_"`` drops a column);
    2. a header line: a first non-comment line that is not numbers (``x,y,z,
       red,green,blue,label``), or the last comment line before the data that
       names x, y and z (CloudCompare's ``//X Y Z R G B``);
    3. by default: x y z, then r g b when there are at least 6 columns and
       columns 4-6 all hold integers in 0-255 or values in [0, 1], then every
       other column as a field ``col<i>``, ``i`` its 0-based column index
       (``col3`` is the 4th column). A ``.pts`` file without header reads
       4 columns as x y z intensity and 7 as x y z intensity r g b (Leica).

    Names are matched case-insensitively: x y z; r g b, red green blue or
    diffuse_red ...; nx ny nz or normal_x normal_y normal_z. Other names become
    fields as written. A field column whose values are all integers becomes
    int32 (labels), otherwise float64. Named colour columns are scaled by
    their maximum: above 255 by 1/65535, above 1 by 1/255, else taken as
    [0, 1]. A first line holding one integer, before rows of at least 3
    values, is a point count (the ``.pts`` convention) and is checked.
    The TomatoPGT annotated text (11 columns) reads with colours from columns
    4-6 and fields ``col6`` ... ``col10``; pass
    ``fields=TOMATOPGT_TXT_FIELDS`` to name them ``class``, ``instance``,
    ``pal_r``, ``pal_g``, ``pal_b``.
LAS / LAZ
    Scaled coordinates as float64; red/green/blue as colours (16-bit; a file
    whose colour values all stay below 256 was written with 8-bit colours,
    as some tools do, and is scaled by 1/255); ``intensity``
    and ``classification`` always as fields; the other standard dimensions
    (``return_number``, ``gps_time``, ``user_data``, ``point_source_id`` ...)
    as fields only when some point has a non-zero value; every extra
    dimension as a field (an array-valued one of k elements as ``name_0`` ...;
    extra dimensions nx/ny/nz or normal_x/... become the normals).

Writing
-------
:func:`write_cloud` writes every format above. ``binary=`` applies to PLY and
PCD (``binary=False`` writes ASCII); the others ignore it.

* PCD: ``x y z`` (float32, float64 beyond 1 km from the origin),
  ``normal_*`` float32, colours as PCL's packed float ``rgb`` (``rgba``
  uint32 when the cloud has an ``alpha`` field), then the fields (bool as
  uint8, 64-bit integers narrowed to 32 bits when the values fit; names with
  spaces get underscores).
* Text: a header line naming the columns (``.csv``: a plain CSV header;
  ``.xyz``/``.txt``: ``//x y z ...``; ``.pts``: the point count, then
  ``//x y z intensity red green blue ...``), coordinates with 6 decimals
  (1 µm in metres), colours as 0-255 integers, normals with 6 decimals,
  integer fields exactly, float fields with a round-trip precision.
* LAS / LAZ: LAS 1.4, point format 7 (with RGB) when the cloud has colours,
  else 6; coordinates to 0.1 mm (the scale is coarsened by powers of ten
  only when the extent needs more than 32 bits), offsets at the whole metre
  below the minimum; colours as 16-bit; fields ``intensity``,
  ``classification``, ``user_data``, ``point_source_id``, ``gps_time`` ... go
  to the standard dimensions when their values fit, every other field (and
  normals, as nx ny nz) to an extra dimension. LAS stores integers: a cloud
  with non-finite coordinates is refused.
"""

from __future__ import annotations

import io
import re
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import plyfile

from phenomvs.cloud.mesh import TriangleMesh
from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.errors import CloudFormatError, EmptyCloudError

_COLOR_NAMES = (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue"))
_NORMAL_NAMES = ("nx", "ny", "nz")
_NORMAL_ALIASES = (_NORMAL_NAMES, ("normal_x", "normal_y", "normal_z"), ("normalx", "normaly", "normalz"))

#: Column names of the TomatoPGT ``*_annotated_ext.txt`` files, for
#: ``read_cloud(path, fields=TOMATOPGT_TXT_FIELDS)``: x y z r g b class_id
#: instance_id and the annotation palette colour (-1 = unannotated).
TOMATOPGT_TXT_FIELDS = ("x", "y", "z", "r", "g", "b", "class", "instance", "pal_r", "pal_g", "pal_b")

_TEXT_SUFFIXES = (".xyz", ".txt", ".csv", ".pts")


def read_cloud(path: str | Path, *, fields: Sequence[str | None] | None = None) -> PointCloud:
    """Read a point cloud from a file, the format chosen by its extension.

    Points with non-finite coordinates are kept: the caller decides (the
    pipeline drops them and says how many). A file with no points at all
    raises :class:`EmptyCloudError`; anything else wrong raises
    :class:`CloudFormatError`.

    Parameters
    ----------
    fields
        Text formats only: one name per column, overriding the file's header
        and the default naming (see the module docstring); ``None``, ``""``
        or ``"_"`` drops a column. E.g. :data:`TOMATOPGT_TXT_FIELDS`.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if fields is not None and suffix not in _TEXT_SUFFIXES:
        raise ValueError(f"fields= names the columns of text files ({', '.join(_TEXT_SUFFIXES)}), not of {suffix or 'files without extension'}")
    if not path.is_file():
        raise CloudFormatError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise CloudFormatError(f"{path}: the file is empty")
    reader = _READERS.get(suffix)
    if reader is None:
        known = ", ".join(sorted(_READERS))
        raise CloudFormatError(f"{path}: unknown point-cloud format {path.suffix!r} (known: {known})")
    try:
        cloud = _read_text(path, fields) if suffix in _TEXT_SUFFIXES else reader(path)
    except (CloudFormatError, EmptyCloudError):
        raise
    except Exception as exc:  # the format libraries raise many kinds; the user needs one line
        raise CloudFormatError(f"{path}: cannot read as {suffix.lstrip('.').upper()}: {_one_line(exc)}") from exc
    if len(cloud) == 0:
        raise EmptyCloudError(f"{path}: the file holds no points")
    return cloud


def write_cloud(path: str | Path, cloud: PointCloud, *, binary: bool = True) -> Path:
    """Write a point cloud; the format is chosen by the extension. Returns the path.

    ``binary`` applies to PLY and PCD (``False`` writes ASCII). A cloud the
    format cannot hold (non-finite coordinates in LAS, a field of strings,
    64-bit integers beyond 32 bits in PLY) raises :class:`CloudFormatError`
    before the file is opened.
    """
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
    with path.open("rb") as handle:
        head = handle.read(4096)
    if not head.startswith(b"ply"):
        raise CloudFormatError(f"{path}: not a PLY file (it does not start with 'ply'){_sniff(head)}")
    try:
        ply = plyfile.PlyData.read(str(path))
    except plyfile.PlyElementParseError as exc:
        element = exc.element
        what = "vertices" if element is not None and element.name == "vertex" else f"{getattr(element, 'name', '?')!r} elements"
        if "early end-of-file" in exc.message and element is not None:
            raise CloudFormatError(f"{path}: truncated: expected {element.count} {what}, file ends after {exc.row}") from exc
        raise CloudFormatError(f"{path}: corrupt PLY data: {_one_line(exc)}") from exc
    except plyfile.PlyHeaderParseError as exc:
        raise CloudFormatError(f"{path}: bad PLY header: {_one_line(exc)}") from exc
    if "vertex" not in ply:
        raise CloudFormatError(f"{path}: PLY has no 'vertex' element")
    _check_ply_size(path, ply)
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
    fields = {name: np.array(vertex[name]) for name in names if name not in used}
    return PointCloud(points, colors=colors, normals=normals, fields=fields)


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


def _write_ply(path: Path, cloud: PointCloud, *, binary: bool) -> None:
    # float32 keeps 0.1 mm up to 1 km from the origin; georeferenced clouds need doubles.
    coord_type = _coord_dtype(cloud)
    columns: list[tuple[str, np.ndarray]] = [(axis, cloud.points[:, i].astype(coord_type)) for i, axis in enumerate("xyz")]
    if cloud.normals is not None:
        columns += [(name, cloud.normals[:, i].astype(np.float32)) for i, name in enumerate(_NORMAL_NAMES)]
    if cloud.colors is not None:
        rgb = _colors_to_uint8(cloud.colors)
        columns += [(name, rgb[:, i]) for i, name in enumerate(_COLOR_NAMES[0])]
    for name, values in cloud.fields.items():
        values = _narrow(path, name, values, "PLY")
        if values.dtype.itemsize == 8 and values.dtype.kind in "iu":
            raise CloudFormatError(f"{path}: field {name!r} holds integers beyond 32 bits, which PLY cannot store")
        columns.append((name, values))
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


# --------------------------------------------------------------------- PCD

_PCD_KEYS = ("VERSION", "FIELDS", "COLUMNS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "<i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
              ("U", 1): "<u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}
_PCD_COLOR_FIELDS = ("rgb", "rgba")


def _read_pcd(path: Path) -> PointCloud:
    raw = path.read_bytes()
    header, start = _pcd_header(path, raw)
    names, dtypes, counts, n, data = header["names"], header["dtypes"], header["counts"], header["points"], header["data"]
    # A packed colour is read as uint32 from the start: its float's bits are never converted.
    record = np.dtype([(_pcd_slot(name, i), "<u4" if _pcd_is_packed_color(name, dtype, count) else dtype, (count,) if count > 1 else ())
                       for i, (name, dtype, count) in enumerate(zip(names, dtypes, counts))])
    columns: dict[str, np.ndarray] = {}
    if data == "ascii":
        table = _pcd_ascii_table(path, raw[start:], n, sum(counts), first_line=raw[:start].count(b"\n"))
        first = 0
        for i, (name, dtype, count) in enumerate(zip(names, dtypes, counts)):
            block = table[:, first:first + count]
            first += count
            if _pcd_is_packed_color(name, dtype, count):
                values = block[:, 0]
                # PCL writes a packed colour as its uint32 in ASCII; a float written as text is decoded too.
                as_int = np.nan_to_num(values, nan=0.0, posinf=0.0, neginf=0.0)
                packed = np.where(np.abs(as_int) >= 1.0, np.clip(as_int, 0, 2**32 - 1), 0).astype(np.uint32)
                float_bits = values.astype(np.float32).view(np.uint32)
                columns[_pcd_slot(name, i)] = np.where(np.abs(as_int) >= 1.0, packed, float_bits)
            else:
                columns[_pcd_slot(name, i)] = (block[:, 0] if count == 1 else block).astype(dtype)
    else:
        body = _pcd_binary_body(path, raw, start, n, record, compressed=data == "binary_compressed")
        for i, name in enumerate(names):
            slot = _pcd_slot(name, i)
            columns[slot] = np.array(body[slot])
    return _pcd_cloud(path, names, counts, columns)


def _pcd_is_packed_color(name: str, dtype: str, count: int) -> bool:
    return name in _PCD_COLOR_FIELDS and np.dtype(dtype).itemsize == 4 and count == 1


def _pcd_slot(name: str, index: int) -> str:
    """Structured-dtype name of a PCD field (``_`` padding fields may repeat)."""
    return f"_pad{index}" if name == "_" else name


def _pcd_header(path: Path, raw: bytes) -> tuple[dict, int]:
    entries: dict[str, list[str]] = {}
    pos, line_no = 0, 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            if line_no == 0 or not entries:
                raise CloudFormatError(f"{path}: not a PCD file (no PCD header){_sniff(raw[:16])}")
            raise CloudFormatError(f"{path}: PCD header has no DATA line (the file ends in the header)")
        line_no += 1
        try:
            line = raw[pos:end].decode("ascii").strip()
        except UnicodeDecodeError:
            if entries:
                raise CloudFormatError(f"{path}: PCD header: line {line_no} is not text (no DATA line before the data?)") from None
            raise CloudFormatError(f"{path}: not a PCD file (no PCD header){_sniff(raw[:16])}") from None
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        key = key.upper()
        if key not in _PCD_KEYS:
            if entries:
                raise CloudFormatError(f"{path}: PCD header: line {line_no}: unknown entry {key[:40]!r}")
            raise CloudFormatError(f"{path}: not a PCD file (line {line_no} is not a PCD header entry){_sniff(raw[:16])}")
        entries["FIELDS" if key == "COLUMNS" else key] = values
        if key == "DATA":
            break
        if line_no > 1000:
            raise CloudFormatError(f"{path}: PCD header has no DATA line in its first 1000 lines")

    def ints(key: str, default: list[int] | None = None) -> list[int]:
        if key not in entries:
            if default is None:
                raise CloudFormatError(f"{path}: PCD header has no {key} line")
            return default
        try:
            values = [int(v) for v in entries[key]]
        except ValueError:
            raise CloudFormatError(f"{path}: PCD header: {key} {' '.join(entries[key])[:60]!r} is not integers") from None
        if any(v < 0 for v in values):
            raise CloudFormatError(f"{path}: PCD header: {key} is negative")
        return values

    names = entries.get("FIELDS")
    if not names:
        raise CloudFormatError(f"{path}: PCD header has no FIELDS line")
    sizes = ints("SIZE")
    types = [t.upper() for t in entries.get("TYPE", [])]
    if not types:
        raise CloudFormatError(f"{path}: PCD header has no TYPE line")
    counts = ints("COUNT", [1] * len(names))
    for key, values in (("SIZE", sizes), ("TYPE", types), ("COUNT", counts)):
        if len(values) != len(names):
            raise CloudFormatError(f"{path}: PCD header: FIELDS names {len(names)} fields but {key} gives {len(values)}")
    dtypes = []
    for name, size, kind, count in zip(names, sizes, types, counts):
        dtype = _PCD_TYPES.get((kind, size))
        if dtype is None:
            raise CloudFormatError(f"{path}: PCD header: field {name!r} has TYPE {kind} SIZE {size}, which PCD does not define")
        if count < 1:
            raise CloudFormatError(f"{path}: PCD header: field {name!r} has COUNT {count}")
        dtypes.append(dtype)

    width = ints("WIDTH", [-1])
    height = ints("HEIGHT", [-1])
    points = ints("POINTS", [-1])
    if len(width) != 1 or len(height) != 1 or len(points) != 1:
        raise CloudFormatError(f"{path}: PCD header: WIDTH, HEIGHT and POINTS take one number each")
    width, height, points = width[0], height[0], points[0]
    if points < 0:
        if width < 0:
            raise CloudFormatError(f"{path}: PCD header has neither POINTS nor WIDTH")
        points = width * max(height, 1)
    if height <= 0:  # PCL: no HEIGHT means unorganised; WIDTH 0 then means POINTS
        height = 1
        if width <= 0:
            width = points
    elif width <= 0 and points:
        raise CloudFormatError(f"{path}: PCD header gives HEIGHT {height} but no WIDTH")
    if width * height != points:
        raise CloudFormatError(f"{path}: PCD header: WIDTH {width} x HEIGHT {height} = {width * height} points, but POINTS says {points}")
    data = " ".join(entries["DATA"]).lower()
    if data not in ("ascii", "binary", "binary_compressed"):
        raise CloudFormatError(f"{path}: PCD DATA {data[:40]!r} is not ascii, binary or binary_compressed")
    if len(set(n for n in names if n != "_")) != len([n for n in names if n != "_"]):
        raise CloudFormatError(f"{path}: PCD header: FIELDS names a field twice ({' '.join(names)[:80]})")
    return {"names": names, "dtypes": dtypes, "counts": counts, "points": points, "width": width, "height": height, "data": data}, pos


def _pcd_binary_body(path: Path, raw: bytes, start: int, n: int, record: np.dtype, *, compressed: bool) -> np.ndarray:
    point_size = record.itemsize
    if not compressed:
        available = len(raw) - start
        held = available // point_size if point_size else 0
        if available < n * point_size:
            raise CloudFormatError(f"{path}: truncated: header says {n} points, data holds {held}")
        if held > n:
            raise CloudFormatError(f"{path}: header says {n} points, data holds {held}")
        return np.frombuffer(raw, dtype=record, count=n, offset=start)

    if len(raw) - start < 8:
        raise CloudFormatError(f"{path}: truncated: binary_compressed data ends before its 8-byte size header")
    packed_size, unpacked_size = (int(v) for v in np.frombuffer(raw, dtype="<u4", count=2, offset=start))
    block = raw[start + 8:start + 8 + packed_size]
    if len(block) < packed_size:
        raise CloudFormatError(f"{path}: truncated: the compressed block is {packed_size} bytes, the file holds {len(block)}")
    if unpacked_size != n * point_size:
        held = unpacked_size // point_size if point_size else 0
        raise CloudFormatError(f"{path}: header says {n} points, data holds {held} (compressed block unpacks to {unpacked_size} bytes, {n * point_size} needed)")
    try:
        unpacked = _lzf_decompress(block, unpacked_size)
    except ValueError as exc:
        raise CloudFormatError(f"{path}: corrupt binary_compressed data: {exc}") from None
    if len(unpacked) != unpacked_size:
        raise CloudFormatError(f"{path}: corrupt binary_compressed data: unpacks to {len(unpacked)} bytes, the header says {unpacked_size}")
    # binary_compressed stores the fields one after the other (all x, then all y ...), not point by point.
    body = np.empty(n, dtype=record)
    offset = 0
    for name in record.names:
        field_dtype, _ = record.fields[name]
        values = np.frombuffer(unpacked, dtype=field_dtype.base, count=n * max(1, int(np.prod(field_dtype.shape))), offset=offset)
        body[name] = values.reshape((n,) + field_dtype.shape)
        offset += n * field_dtype.itemsize
    return body


def _pcd_ascii_table(path: Path, body: bytes, n: int, width: int, *, first_line: int) -> np.ndarray:
    table = _parse_numbers(path, body.decode("latin-1"), first_line=first_line, delimiter=None, what="the first data line")
    if table.size == 0:
        table = table.reshape(0, width)
    if table.shape[1] != width:
        raise CloudFormatError(f"{path}: PCD rows have {table.shape[1]} values, the header's fields need {width}")
    if len(table) != n:
        problem = "truncated: " if len(table) < n else ""
        raise CloudFormatError(f"{path}: {problem}header says {n} points, data holds {len(table)}")
    return table


def _pcd_cloud(path: Path, names: list[str], counts: list[int], columns: dict[str, np.ndarray]) -> PointCloud:
    missing = [axis for axis in "xyz" if axis not in columns]
    if missing:
        raise CloudFormatError(f"{path}: PCD has no {', '.join(missing)} field (it has: {' '.join(names)[:80]})")
    points = np.column_stack([columns[axis] for axis in "xyz"]).astype(np.float64)
    used = {"x", "y", "z"}
    normals = None
    if all(name in columns for name in ("normal_x", "normal_y", "normal_z")):
        normals = np.column_stack([columns[name] for name in ("normal_x", "normal_y", "normal_z")])
        used.update(("normal_x", "normal_y", "normal_z"))
    colors = None
    fields: dict[str, np.ndarray] = {}
    for name in _PCD_COLOR_FIELDS:
        if name in columns and columns[name].dtype == np.uint32:
            packed = columns[name]
            colors = np.column_stack([(packed >> 16) & 0xFF, (packed >> 8) & 0xFF, packed & 0xFF]).astype(np.float32) / 255.0
            used.add(name)
            alpha = (packed >> 24).astype(np.uint8)
            if name == "rgba" and not np.all(alpha == 255):
                fields["alpha"] = alpha
            break
    if colors is None:
        for triple in _COLOR_NAMES:
            if all(name in columns for name in triple):
                colors = _colors_to_unit(np.column_stack([columns[name] for name in triple]))
                used.update(triple)
                break
    for name, values in columns.items():
        if name in used or name.startswith("_pad"):
            continue
        if values.ndim == 2:
            for k in range(values.shape[1]):
                fields[f"{name}_{k}"] = np.ascontiguousarray(values[:, k])
        else:
            fields[name] = values
    return PointCloud(points, colors=colors, normals=normals, fields=fields)


def _write_pcd(path: Path, cloud: PointCloud, *, binary: bool) -> None:
    columns: list[tuple[str, np.ndarray, str]] = []  # name, values, PCD type letter
    coord_type = _coord_dtype(cloud)
    columns += [(axis, cloud.points[:, i].astype(coord_type), "F") for i, axis in enumerate("xyz")]
    if cloud.normals is not None:
        columns += [(name, cloud.normals[:, i].astype(np.float32), "F") for i, name in enumerate(("normal_x", "normal_y", "normal_z"))]
    fields = dict(cloud.fields)
    if cloud.colors is not None:
        rgb = _colors_to_uint8(cloud.colors).astype(np.uint32)
        packed = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
        alpha = fields.pop("alpha", None)
        if alpha is not None:
            packed |= np.clip(np.asarray(alpha), 0, 255).astype(np.uint32) << 24
            columns.append(("rgba", packed, "U"))
        else:
            columns.append(("rgb", packed, "F"))  # PCL's PointXYZRGB: the float whose bits are 0x00RRGGBB
    for name, values in fields.items():
        values = _narrow(path, name, values, "PCD")
        kind = {"f": "F", "i": "I", "u": "U"}[values.dtype.kind]
        columns.append((re.sub(r"\s+", "_", name.strip()) or "field", values, kind))

    n = len(cloud)
    header = "\n".join([
        "# .PCD v0.7 - Point Cloud Data file format",
        "VERSION 0.7",
        "FIELDS " + " ".join(name for name, _, _ in columns),
        "SIZE " + " ".join(str(values.dtype.itemsize) for _, values, _ in columns),
        "TYPE " + " ".join(kind for _, _, kind in columns),
        "COUNT " + " ".join("1" for _ in columns),
        f"WIDTH {n}",
        "HEIGHT 1",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {n}",
        f"DATA {'binary' if binary else 'ascii'}",
    ]) + "\n"
    with path.open("wb") as handle:
        handle.write(header.encode("ascii"))
        if binary:
            record = np.empty(n, dtype=[(name, values.dtype.newbyteorder("<")) for name, values, _ in columns])
            for name, values, _ in columns:
                record[name] = values  # the packed rgb goes in as uint32 bits, so no float ever touches them
            handle.write(record.tobytes())
        else:
            formats = [_text_format(values) if name != "rgb" else "%d" for name, values, _ in columns]
            _write_rows(handle, [values for _, values, _ in columns], formats, " ")


# -------------------------------------------------------------------- LZF


def _lzf_decompress(data: bytes, expected: int) -> bytes:
    """Decompress an LZF block (liblzf's format, as PCL's binary_compressed uses).

    A control byte below 32 is followed by that many plus one literal bytes;
    otherwise its top three bits are a length (7 means: add the next byte),
    its low five bits and the next byte a backwards distance, and length + 2
    bytes are copied from distance + 1 bytes back (the copy may overlap what
    it writes, which repeats a pattern). Raises ValueError on corrupt input.
    """
    out = bytearray()
    i, n, size = 0, len(data), 0  # `size` tracks len(out): one Python loop turn per token, kept lean
    while i < n:
        ctrl = data[i]
        if ctrl < 32:
            end = i + ctrl + 2
            if end > n:
                raise ValueError(f"a literal run of {ctrl + 1} bytes passes the end of the data")
            out += data[i + 1:end]
            size += ctrl + 1
            i = end
            continue
        length = ctrl >> 5
        if length == 7:
            if i + 1 >= n:
                raise ValueError("the data ends inside a back-reference")
            length += data[i + 1]
            i += 1
        if i + 1 >= n:
            raise ValueError("the data ends inside a back-reference")
        distance = ((ctrl & 0x1F) << 8) + data[i + 1] + 1
        i += 2
        length += 2
        ref = size - distance
        if ref < 0:
            raise ValueError(f"a back-reference points {distance} bytes back, before the start of the output")
        if distance >= length:
            out += out[ref:ref + length]
        else:  # an overlapping copy repeats the last `distance` bytes
            out += (out[ref:size] * (length // distance + 1))[:length]
        size += length
        if size > expected:
            raise ValueError(f"unpacks to more than the {expected} bytes the header announces")
    if size > expected:
        raise ValueError(f"unpacks to more than the {expected} bytes the header announces")
    return bytes(out)


# -------------------------------------------------------------------- text


def _read_text(path: Path, names: Sequence[str | None] | None = None) -> PointCloud:
    raw = path.read_bytes()
    if b"\x00" in raw[:8192]:
        raise CloudFormatError(f"{path}: not a text file (it holds binary data){_sniff(raw[:16])}")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    if text.startswith("\ufeff"):
        text = text[1:]

    # The preamble: comments, blank lines, a point count, a header line.
    pos, line_no = 0, 0
    comments: list[str] = []
    header: list[str] | None = None
    declared: int | None = None
    data_line = None
    while pos < len(text):
        end = text.find("\n", pos)
        end = len(text) if end < 0 else end
        line = text[pos:end].strip()
        line_no += 1
        if not line:
            pos = end + 1
            continue
        if line.startswith("#") or line.startswith("//"):
            comments.append(line.lstrip("#/").strip())
            pos = end + 1
            continue
        tokens = _split(line, _delimiter(line))
        if header is None and declared is None and len(tokens) == 1 and re.fullmatch(r"\+?\d+", tokens[0]):
            declared = int(tokens[0])
            pos = end + 1
            continue
        if header is None and not _is_number(tokens[0]):
            header = [t.strip().strip("\"'") for t in tokens]
            if not {"x", "y", "z"} <= {t.lower() for t in header}:
                raise CloudFormatError(f"{path}: line {line_no} is neither numbers nor a header naming x, y, z: {line[:60]!r}")
            pos = end + 1
            continue
        data_line = line
        break
    first_line = line_no - 1  # lines before the data
    if data_line is None:
        if declared:
            raise CloudFormatError(f"{path}: truncated: header says {declared} points, data holds 0")
        return PointCloud(np.empty((0, 3)))
    delimiter = _delimiter(data_line)
    table = _parse_numbers(path, text[pos:], first_line=first_line, delimiter=delimiter, what="the first data line")
    n_rows, n_cols = table.shape
    if n_cols < 3:
        raise CloudFormatError(f"{path}: rows have {n_cols} column{'s' if n_cols != 1 else ''}; need at least x y z")
    if declared is not None and declared != n_rows:
        problem = "truncated: " if n_rows < declared else ""
        raise CloudFormatError(f"{path}: {problem}header says {declared} points, data holds {n_rows}")

    if names is not None:
        names = list(names)
        if len(names) != n_cols:
            raise CloudFormatError(f"{path}: fields= names {len(names)} columns, the data rows have {n_cols}")
    elif header is not None:
        names = header
        if len(names) != n_cols:
            raise CloudFormatError(f"{path}: the header names {len(names)} columns, the data rows have {n_cols}")
    else:
        for comment in reversed(comments):
            tokens = [t.strip().strip("\"'") for t in _split(comment, _delimiter(comment))]
            if {"x", "y", "z"} <= {t.lower() for t in tokens}:
                if len(tokens) != n_cols:
                    raise CloudFormatError(f"{path}: the header names {len(tokens)} columns, the data rows have {n_cols}")
                names = tokens
                break
    if names is None:
        names = _default_columns(table, path.suffix.lower() == ".pts")
    return _cloud_from_columns(path, table, names)


def _delimiter(line: str) -> str | None:
    return "," if "," in line else ";" if ";" in line else None


def _split(line: str, delimiter: str | None) -> list[str]:
    return [t.strip() for t in line.split(delimiter)] if delimiter else line.split()


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _parse_numbers(path: Path, body: str, *, first_line: int, delimiter: str | None, what: str) -> np.ndarray:
    """All rows of ``body`` as a float64 table; one clear line for the first bad row."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": handled by the caller
            comments = ("#", "//") if "//" in body else "#"  # two markers make np.loadtxt half as fast
            table = np.loadtxt(io.StringIO(body), dtype=np.float64, comments=comments, delimiter=delimiter, ndmin=2)
    except ValueError as exc:
        raise CloudFormatError(f"{path}: {_find_bad_row(body, first_line, delimiter, what) or _one_line(exc)}") from None
    return table


def _find_bad_row(body: str, first_line: int, delimiter: str | None, what: str) -> str | None:
    """The slow path, only after np.loadtxt failed: find the offending line and say what is wrong."""
    n_cols = None
    for number, line in enumerate(body.splitlines(), start=first_line + 1):
        cut = min((k for k in (line.find("#"), line.find("//")) if k >= 0), default=len(line))
        line = line[:cut].strip()
        if not line:
            continue
        tokens = _split(line, delimiter)
        for token in tokens:
            if not _is_number(token):
                shown = repr(token[:40]) if token else "an empty value"
                return f"line {number}: {shown} is not a number"
        if n_cols is None:
            n_cols = len(tokens)
        elif len(tokens) != n_cols:
            return f"line {number} has {len(tokens)} values, {what} has {n_cols}"
    return None


def _default_columns(table: np.ndarray, pts: bool) -> list[str]:
    n_cols = table.shape[1]
    names = ["x", "y", "z"] + [f"col{i}" for i in range(3, n_cols)]
    if pts and n_cols in (4, 7):  # Leica PTS: x y z intensity [r g b]
        names[3] = "intensity"
        if n_cols == 7:
            names[4:7] = ["r", "g", "b"]
        return names
    if n_cols >= 6 and _looks_like_colors(table[:, 3:6]):
        names[3:6] = ["r", "g", "b"]
    return names


def _looks_like_colors(block: np.ndarray) -> bool:
    if block.size == 0 or not np.isfinite(block).all() or block.min() < 0:
        return False
    top = block.max()
    return bool(top <= 1.0 or (top <= 255 and np.all(block == np.rint(block))))


def _cloud_from_columns(path: Path, table: np.ndarray, names: Sequence[str | None]) -> PointCloud:
    lower = [(name or "").strip().lower() for name in names]
    index = {}
    for i, name in enumerate(lower):
        index.setdefault(name, i)
    missing = [axis for axis in "xyz" if axis not in index]
    if missing:
        raise CloudFormatError(f"{path}: no {', '.join(missing)} column among {', '.join(repr(n) for n in names)[:80]}")
    used = {index[axis] for axis in "xyz"}
    points = table[:, [index[axis] for axis in "xyz"]]
    colors = None
    for triple in _COLOR_NAMES:
        if all(name in index for name in triple):
            cols = [index[name] for name in triple]
            block = table[:, cols]
            top = np.nanmax(block) if block.size and np.isfinite(block).any() else 0.0
            scale = 65535.0 if top > 255 else 255.0 if top > 1 else 1.0
            colors = (block / scale).astype(np.float32)
            used.update(cols)
            break
    normals = None
    for triple in _NORMAL_ALIASES:
        if all(name in index for name in triple):
            cols = [index[name] for name in triple]
            normals = table[:, cols].astype(np.float32)
            used.update(cols)
            break
    fields: dict[str, np.ndarray] = {}
    for i, name in enumerate(names):
        if i in used or name is None or name.strip() in ("", "_"):
            continue
        key, k = name.strip(), 2
        while key in fields:
            key, k = f"{name.strip()}_{k}", k + 1
        fields[key] = _text_field(table[:, i])
    return PointCloud(points, colors=colors, normals=normals, fields=fields)


def _text_field(values: np.ndarray) -> np.ndarray:
    """Integers (labels, ids) as int32, anything else as float64."""
    if values.size and np.isfinite(values).all() and np.all(values == np.rint(values)) and np.abs(values).max() < 2**31:
        return values.astype(np.int32)
    return values.copy()


def _write_text(path: Path, cloud: PointCloud, *, binary: bool) -> None:
    del binary  # text is text
    suffix = path.suffix.lower()
    fields = dict(cloud.fields)
    names: list[str] = ["x", "y", "z"]
    columns: list[np.ndarray] = [cloud.points[:, i] for i in range(3)]
    formats = ["%.6f"] * 3
    if suffix == ".pts" and "intensity" in fields:
        names.append("intensity")
        values = _narrow(path, "intensity", fields.pop("intensity"), "text")
        columns.append(values)
        formats.append(_text_format(values))
    if cloud.colors is not None:
        rgb = _colors_to_uint8(cloud.colors)
        names += ["red", "green", "blue"]
        columns += [rgb[:, i] for i in range(3)]
        formats += ["%d"] * 3
    if cloud.normals is not None:
        names += list(_NORMAL_NAMES)
        columns += [cloud.normals[:, i] for i in range(3)]
        formats += ["%.6f"] * 3
    for name, values in fields.items():
        values = _narrow(path, name, values, "text")
        names.append(re.sub(r"[\s,;]+", "_", name.strip()) or "field")
        columns.append(values)
        formats.append(_text_format(values))
    delimiter = "," if suffix == ".csv" else " "
    with path.open("w", encoding="utf-8", newline="\n") as handle:
        if suffix == ".pts":
            handle.write(f"{len(cloud)}\n")
        handle.write(("" if suffix == ".csv" else "//") + delimiter.join(names) + "\n")
        _write_rows(handle, columns, formats, delimiter)


def _text_format(values: np.ndarray) -> str:
    if values.dtype.kind in "iub":
        return "%d"
    return "%.9g" if values.dtype.itemsize <= 4 else "%r"  # %.9g: float32 exactly; %r: the shortest exact float64


def _write_rows(handle, columns: list[np.ndarray], formats: list[str], delimiter: str, chunk: int = 200_000) -> None:
    """Rows of text, ``chunk`` at a time (one format string per row: the fastest pure-Python way)."""
    row = delimiter.join(formats) + "\n"
    n = len(columns[0]) if columns else 0
    binary = "b" in getattr(handle, "mode", "")
    for start in range(0, n, chunk):
        lists = [np.asarray(values[start:start + chunk]).tolist() for values in columns]
        text = "".join([row % values for values in zip(*lists)])
        handle.write(text.encode("ascii") if binary else text)


# --------------------------------------------------------------------- LAS

_LAS_STANDARD_FIELDS = ("intensity", "classification", "user_data", "point_source_id", "gps_time", "return_number",
                        "number_of_returns", "scan_angle", "scan_angle_rank", "scanner_channel", "scan_direction_flag",
                        "edge_of_flight_line", "synthetic", "key_point", "withheld", "overlap")
_LAS_ALWAYS = ("intensity", "classification")


def _read_las(path: Path) -> PointCloud:
    import laspy

    with path.open("rb") as handle:
        head = handle.read(375)
    if not head.startswith(b"LASF"):
        raise CloudFormatError(f"{path}: not a LAS/LAZ file (no 'LASF' signature){_sniff(head[:16])}")
    if len(head) < 227:
        raise CloudFormatError(f"{path}: truncated: {len(head)} bytes, shorter than a LAS header")
    major, minor, point_format = head[24], head[25], head[104] & 0x3F  # bits 6-7 of the format flag LAZ compression
    if major != 1 or minor > 4:
        raise CloudFormatError(f"{path}: unsupported LAS version {major}.{minor} (1.0-1.4 are known)")
    if point_format > 10:
        raise CloudFormatError(f"{path}: unknown LAS point format {point_format} (0-10 are defined)")
    try:
        with laspy.open(str(path)) as reader:
            header = reader.header
            n = int(header.point_count)
            compressed = header.are_points_compressed
            if not compressed:
                available = path.stat().st_size - header.offset_to_point_data
                size = header.point_format.size
                if available < n * size:
                    raise CloudFormatError(f"{path}: truncated: header says {n} points, data holds {max(available, 0) // size}")
            las = reader.read()
    except CloudFormatError:
        raise
    except laspy.errors.LaspyException as exc:
        raise CloudFormatError(f"{path}: cannot read as LAS: {_one_line(exc)}") from exc
    except Exception as exc:
        if path.suffix.lower() == ".laz":
            raise CloudFormatError(f"{path}: truncated or corrupt LAZ data ({_one_line(exc)})") from exc
        raise

    points = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)]).astype(np.float64)
    dims = list(las.point_format.dimension_names)
    colors = None
    if all(name in dims for name in ("red", "green", "blue")):
        colors = _colors_to_unit(np.column_stack([np.asarray(las[name]) for name in ("red", "green", "blue")]))
    fields: dict[str, np.ndarray] = {}
    for name in las.point_format.standard_dimension_names:
        if name in ("X", "Y", "Z", "red", "green", "blue", "nir"):
            continue
        values = np.array(las[name])
        if name in _LAS_ALWAYS or np.any(values):
            fields[name] = values
    if "nir" in dims and np.any(np.asarray(las["nir"])):
        fields["nir"] = np.array(las["nir"])
    extra = list(las.point_format.extra_dimension_names)
    normals = None
    lower = {name.lower(): name for name in extra}
    for triple in _NORMAL_ALIASES:
        if all(name in lower for name in triple):
            normals = np.column_stack([np.asarray(las[lower[name]]) for name in triple])
            extra = [name for name in extra if name.lower() not in triple]
            break
    for name in extra:
        values = np.array(las[name])
        if values.ndim == 2:
            for k in range(values.shape[1]):
                fields[f"{name}_{k}"] = np.ascontiguousarray(values[:, k])
        else:
            fields[name] = values
    return PointCloud(points, colors=colors, normals=normals, fields=fields)


def _write_las(path: Path, cloud: PointCloud, *, binary: bool) -> None:
    del binary
    import laspy

    points = cloud.points
    bad = int((~np.isfinite(points).all(axis=1)).sum())
    if bad:
        raise CloudFormatError(f"{path}: LAS stores integer coordinates; the cloud has {bad} non-finite points (drop them first)")
    header = laspy.LasHeader(point_format=7 if cloud.colors is not None else 6, version="1.4")
    low = points.min(axis=0) if len(points) else np.zeros(3)
    high = points.max(axis=0) if len(points) else np.zeros(3)
    offsets = np.floor(low)
    scales = np.full(3, 1e-4)  # 0.1 mm
    while np.any((high - offsets) / scales > 2**31 - 2):
        scales = np.where((high - offsets) / scales > 2**31 - 2, scales * 10, scales)
    header.offsets, header.scales = offsets, scales

    standard = set(header.point_format.standard_dimension_names)
    record = laspy.ScaleAwarePointRecord.zeros(0, header=header)
    to_standard: dict[str, np.ndarray] = {}
    extra: list[tuple[str, np.ndarray]] = []
    for name, values in cloud.fields.items():
        values = _narrow(path, name, values, "LAS")
        if name in _LAS_STANDARD_FIELDS and name in standard:
            target = record.array[name].dtype if name in record.array.dtype.names else None
            if not _fits_las_dimension(record, name, values, target):
                raise CloudFormatError(f"{path}: field {name!r} holds values the LAS {name} dimension cannot store")
            to_standard[name] = values
        elif name in standard or name in ("X", "Y", "Z", "red", "green", "blue"):
            raise CloudFormatError(f"{path}: field {name!r} clashes with a LAS standard dimension")
        else:
            extra.append((name, values))
    if cloud.normals is not None:
        extra += [(name, cloud.normals[:, i]) for i, name in enumerate(_NORMAL_NAMES) if name not in cloud.fields]
    for name, _ in extra:
        if len(name.encode("utf-8")) > 32:
            raise CloudFormatError(f"{path}: field name {name!r} is longer than the 32 bytes a LAS extra dimension allows")
    if extra:
        header.add_extra_dims([laspy.ExtraBytesParams(name=name, type=values.dtype) for name, values in extra])

    las = laspy.LasData(header)
    las.points = laspy.ScaleAwarePointRecord.zeros(len(points), header=header)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    if cloud.colors is not None:
        rgb = np.clip(np.rint(cloud.colors.astype(np.float64) * 65535.0), 0, 65535).astype(np.uint16)
        las.red, las.green, las.blue = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    for name, values in to_standard.items():
        las[name] = values
    for name, values in extra:
        las[name] = values
    las.write(str(path))


def _fits_las_dimension(record, name: str, values: np.ndarray, target: np.dtype | None) -> bool:
    if name == "gps_time":
        return values.dtype.kind in "fiu"
    if values.dtype.kind == "f" and not (np.isfinite(values).all() and np.all(values == np.rint(values))):
        return False
    if not values.size:
        return True
    low, high = values.min(), values.max()
    bits = {"return_number": 4, "number_of_returns": 4, "scanner_channel": 2, "scan_direction_flag": 1,
            "edge_of_flight_line": 1, "synthetic": 1, "key_point": 1, "withheld": 1, "overlap": 1}.get(name)
    if bits is not None:
        return low >= 0 and high < 2**bits
    if target is None:
        return False
    info = np.iinfo(target)
    return info.min <= low and high <= info.max


# ----------------------------------------------------------------- helpers


def _colors_to_unit(rgb: np.ndarray) -> np.ndarray:
    """Colours (N, 3) of any dtype to float32 in [0, 1]."""
    if np.issubdtype(rgb.dtype, np.integer):
        scale = 65535.0 if rgb.max(initial=0) > 255 else 255.0
        return (rgb / scale).astype(np.float32)
    rgb = rgb.astype(np.float32)
    return rgb / 255.0 if rgb.max(initial=0.0) > 1.0 else rgb


def _colors_to_uint8(colors: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(np.nan_to_num(colors) * 255.0), 0, 255).astype(np.uint8)


def _coord_dtype(cloud: PointCloud) -> type:
    """float32 keeps 0.1 mm up to 1 km from the origin; georeferenced clouds need doubles."""
    finite = cloud.points[np.isfinite(cloud.points)]
    return np.float64 if np.abs(finite).max(initial=0.0) > 1e3 else np.float32


def _narrow(path: Path, name: str, values: np.ndarray, fmt: str) -> np.ndarray:
    """A field as a plain numeric array most readers of ``fmt`` accept."""
    values = np.asarray(values)
    if values.dtype == np.bool_:
        return values.astype(np.uint8)
    if values.dtype.kind not in "iuf":
        raise CloudFormatError(f"{path}: field {name!r} has dtype {values.dtype}, which {fmt} cannot store")
    if values.dtype.kind == "f" and values.dtype.itemsize < 4:
        return values.astype(np.float32)
    if values.dtype.kind in "iu" and values.dtype.itemsize == 8 and values.size:
        narrow = np.int32 if values.dtype.kind == "i" else np.uint32
        info = np.iinfo(narrow)
        if info.min <= values.min() and values.max() <= info.max:
            return values.astype(narrow)
    return values


def _ply_scalar(values: np.ndarray) -> np.ndarray:
    """PLY has no 64-bit integers or booleans: narrow them to a type it has."""
    values = np.asarray(values)
    if values.dtype == np.bool_:
        return values.astype(np.uint8)
    if values.dtype.kind in "iu" and values.dtype.itemsize == 8:
        return values.astype(np.int32)
    return values


def _sniff(head: bytes) -> str:
    """' (it looks like a JPEG image)' and the like, for a file whose name lies about its format."""
    signatures = ((b"\xff\xd8\xff", "a JPEG image"), (b"\x89PNG", "a PNG image"), (b"II*\x00", "a TIFF image"),
                  (b"MM\x00*", "a TIFF image"), (b"%PDF", "a PDF document"), (b"PK\x03\x04", "a ZIP archive"),
                  (b"\x1f\x8b", "a gzip file"), (b"LASF", "a LAS/LAZ file"), (b"ply", "a PLY file"),
                  (b"# .PCD", "a PCD file"), (b"VERSION", "a PCD file"))
    for magic, what in signatures:
        if head.startswith(magic):
            return f" (it looks like {what})"
    return ""


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


_READERS = {".ply": _read_ply, ".pcd": _read_pcd, ".las": _read_las, ".laz": _read_las,
            **{suffix: _read_text for suffix in _TEXT_SUFFIXES}}
_WRITERS = {".ply": _write_ply, ".pcd": _write_pcd, ".las": _write_las, ".laz": _write_las,
            **{suffix: _write_text for suffix in _TEXT_SUFFIXES}}
