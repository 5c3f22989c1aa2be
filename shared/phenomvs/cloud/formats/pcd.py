"""PCD, the Point Cloud Library's format: ``ascii``, ``binary`` and ``binary_compressed`` (LZF) data.

Reading
    x y z; normal_x normal_y normal_z; ``rgb``/``rgba`` unpacked from PCL's
    0xAARRGGBB (stored as a float's bits or as uint32; in ASCII files PCL
    writes the uint32 as an integer, which is what is expected, though a
    float written as text is decoded too; ``rgb`` is taken before ``rgba``
    when a file has both, the other staying a uint32 field). An ``rgba``
    field whose alpha is not 255 everywhere also gives an ``alpha`` field
    (uint8). Other fields keep their name and type; a field with COUNT k > 1
    becomes k fields ``name_0`` ... ``name_{k-1}``; padding fields named
    ``_`` are skipped. VIEWPOINT is ignored (points are returned as stored).
    An organised cloud (HEIGHT > 1) is returned row by row, its NaN points
    kept, so ``points.reshape(HEIGHT, WIDTH, 3)`` restores the grid. As in
    PCL, WIDTH 0 and HEIGHT 0 mean an unorganised cloud of POINTS points;
    otherwise WIDTH x HEIGHT must equal POINTS, and the data must hold
    exactly POINTS points.
Writing (``binary`` or ``ascii``)
    ``x y z`` (float32, float64 beyond 1 km from the origin), ``normal_*``
    float32, colours as PCL's packed float ``rgb`` (``rgba`` uint32 when the
    cloud has an ``alpha`` field), then the fields (bool as uint8, 64-bit
    integers narrowed to 32 bits when the values fit; names with spaces get
    underscores).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from phenomvs.cloud.formats.common import (
    COLOR_NAMES,
    add_field,
    colors_to_uint8,
    colors_to_unit,
    coord_dtype,
    narrow,
    parse_numbers,
    sniff,
    text_format,
    write_rows,
)
from phenomvs.cloud.formats.lzf import lzf_decompress
from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.errors import CloudFormatError

_PCD_KEYS = ("VERSION", "FIELDS", "COLUMNS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "<i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
              ("U", 1): "<u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}
_PCD_COLOR_FIELDS = ("rgb", "rgba")


def read_pcd(path: Path) -> PointCloud:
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
    return _pcd_cloud(path, names, columns)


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
                raise CloudFormatError(f"{path}: not a PCD file (no PCD header){sniff(raw[:16])}")
            raise CloudFormatError(f"{path}: PCD header has no DATA line (the file ends in the header)")
        line_no += 1
        try:
            line = raw[pos:end].decode("ascii").strip()
        except UnicodeDecodeError:
            if entries:
                raise CloudFormatError(f"{path}: PCD header: line {line_no} is not text (no DATA line before the data?)") from None
            raise CloudFormatError(f"{path}: not a PCD file (no PCD header){sniff(raw[:16])}") from None
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        key = key.upper()
        if key not in _PCD_KEYS:
            if entries:
                raise CloudFormatError(f"{path}: PCD header: line {line_no}: unknown entry {key[:40]!r}")
            raise CloudFormatError(f"{path}: not a PCD file (line {line_no} is not a PCD header entry){sniff(raw[:16])}")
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
        unpacked = lzf_decompress(block, unpacked_size)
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
    table = parse_numbers(path, body.decode("latin-1"), first_line=first_line, delimiter=None, what="the first data line")
    if table.size == 0:
        table = table.reshape(0, width)
    if table.shape[1] != width:
        raise CloudFormatError(f"{path}: PCD rows have {table.shape[1]} values, the header's fields need {width}")
    if len(table) != n:
        problem = "truncated: " if len(table) < n else ""
        raise CloudFormatError(f"{path}: {problem}header says {n} points, data holds {len(table)}")
    return table


def _pcd_cloud(path: Path, names: list[str], columns: dict[str, np.ndarray]) -> PointCloud:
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
        for triple in COLOR_NAMES:
            if all(name in columns for name in triple):
                colors = colors_to_unit(np.column_stack([columns[name] for name in triple]))
                used.update(triple)
                break
    for name, values in columns.items():
        if name not in used and not name.startswith("_pad"):
            add_field(fields, name, values)
    return PointCloud(points, colors=colors, normals=normals, fields=fields)


def write_pcd(path: Path, cloud: PointCloud, *, binary: bool) -> None:
    columns: list[tuple[str, np.ndarray, str]] = []  # name, values, PCD type letter
    coord_type = coord_dtype(cloud)
    columns += [(axis, cloud.points[:, i].astype(coord_type), "F") for i, axis in enumerate("xyz")]
    if cloud.normals is not None:
        columns += [(name, cloud.normals[:, i].astype(np.float32), "F") for i, name in enumerate(("normal_x", "normal_y", "normal_z"))]
    fields = dict(cloud.fields)
    if cloud.colors is not None:
        rgb = colors_to_uint8(cloud.colors).astype(np.uint32)
        packed = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
        alpha = fields.pop("alpha", None)
        if alpha is not None:
            packed |= np.clip(np.asarray(alpha), 0, 255).astype(np.uint32) << 24
            columns.append(("rgba", packed, "U"))
        else:
            columns.append(("rgb", packed, "F"))  # PCL's PointXYZRGB: the float whose bits are 0x00RRGGBB
    for name, values in fields.items():
        values = narrow(path, name, values, "PCD")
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
            formats = [text_format(values) if name != "rgb" else "%d" for name, values, _ in columns]
            write_rows(handle, [values for _, values, _ in columns], formats, " ")
