"""Text columns: ``.xyz``, ``.txt``, ``.csv`` and ``.pts``.

Reading
    Lines starting with ``#`` or ``//`` are comments, blank lines are
    skipped; values are separated by whitespace, commas or semicolons.
    Columns are named, in this order of precedence:

    1. the ``fields=`` argument of :func:`~phenomvs.cloud.io.read_cloud`, one
       name per column (``None``, ``""`` or ``"_"`` drops a column);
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
Writing
    A header line naming the columns (``.csv``: a plain CSV header;
    ``.xyz``/``.txt``: ``//x y z ...``; ``.pts``: the point count, then
    ``//x y z intensity red green blue ...``), coordinates with 6 decimals
    (1 µm in metres), colours as 0-255 integers, normals with 6 decimals,
    integer fields exactly, float fields with a round-trip precision.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from phenomvs.cloud.formats.common import (
    COLOR_NAMES,
    NORMAL_ALIASES,
    NORMAL_NAMES,
    colors_to_uint8,
    is_number,
    narrow,
    parse_numbers,
    sniff,
    split,
    text_format,
    write_rows,
)
from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.errors import CloudFormatError


def read_text(path: Path, names: Sequence[str | None] | None = None) -> PointCloud:
    raw = path.read_bytes()
    if b"\x00" in raw[:8192]:
        raise CloudFormatError(f"{path}: not a text file (it holds binary data){sniff(raw[:16])}")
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
        tokens = split(line, _delimiter(line))
        if header is None and declared is None and len(tokens) == 1 and re.fullmatch(r"\+?\d+", tokens[0]):
            declared = int(tokens[0])
            pos = end + 1
            continue
        if header is None and not is_number(tokens[0]):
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
    table = parse_numbers(path, text[pos:], first_line=first_line, delimiter=delimiter, what="the first data line")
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
            tokens = [t.strip().strip("\"'") for t in split(comment, _delimiter(comment))]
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
    for triple in COLOR_NAMES:
        if all(name in index for name in triple):
            cols = [index[name] for name in triple]
            block = table[:, cols]
            top = np.nanmax(block) if block.size and np.isfinite(block).any() else 0.0
            scale = 65535.0 if top > 255 else 255.0 if top > 1 else 1.0
            colors = (block / scale).astype(np.float32)
            used.update(cols)
            break
    normals = None
    for triple in NORMAL_ALIASES:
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


def write_text(path: Path, cloud: PointCloud, *, binary: bool) -> None:
    del binary  # text is text
    suffix = path.suffix.lower()
    fields = dict(cloud.fields)
    names: list[str] = ["x", "y", "z"]
    columns: list[np.ndarray] = [cloud.points[:, i] for i in range(3)]
    formats = ["%.6f"] * 3
    if suffix == ".pts" and "intensity" in fields:
        names.append("intensity")
        values = narrow(path, "intensity", fields.pop("intensity"), "text")
        columns.append(values)
        formats.append(text_format(values))
    if cloud.colors is not None:
        rgb = colors_to_uint8(cloud.colors)
        names += ["red", "green", "blue"]
        columns += [rgb[:, i] for i in range(3)]
        formats += ["%d"] * 3
    if cloud.normals is not None:
        names += list(NORMAL_NAMES)
        columns += [cloud.normals[:, i] for i in range(3)]
        formats += ["%.6f"] * 3
    for name, values in fields.items():
        values = narrow(path, name, values, "text")
        names.append(re.sub(r"[\s,;]+", "_", name.strip()) or "field")
        columns.append(values)
        formats.append(text_format(values))
    delimiter = "," if suffix == ".csv" else " "
    with path.open("w", encoding="utf-8", newline="\n") as handle:
        if suffix == ".pts":
            handle.write(f"{len(cloud)}\n")
        handle.write(("" if suffix == ".csv" else "//") + delimiter.join(names) + "\n")
        write_rows(handle, columns, formats, delimiter)
