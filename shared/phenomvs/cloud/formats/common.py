"""What the format modules share: attribute names, colour and dtype conversion, error text, text tables."""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np

from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.errors import CloudFormatError

COLOR_NAMES = (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue"))
NORMAL_NAMES = ("nx", "ny", "nz")
NORMAL_ALIASES = (NORMAL_NAMES, ("normal_x", "normal_y", "normal_z"), ("normalx", "normaly", "normalz"))


# ------------------------------------------------------------ values


def colors_to_unit(rgb: np.ndarray) -> np.ndarray:
    """Colours (N, 3) of any dtype to float32 in [0, 1]."""
    if np.issubdtype(rgb.dtype, np.integer):
        scale = 65535.0 if rgb.max(initial=0) > 255 else 255.0
        return (rgb / scale).astype(np.float32)
    rgb = rgb.astype(np.float32)
    return rgb / 255.0 if rgb.max(initial=0.0) > 1.0 else rgb


def colors_to_uint8(colors: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(np.nan_to_num(colors) * 255.0), 0, 255).astype(np.uint8)


def coord_dtype(cloud: PointCloud) -> type:
    """float32 keeps 0.1 mm up to 1 km from the origin; georeferenced clouds need doubles."""
    finite = cloud.points[np.isfinite(cloud.points)]
    return np.float64 if np.abs(finite).max(initial=0.0) > 1e3 else np.float32


def narrow(path: Path, name: str, values: np.ndarray, fmt: str) -> np.ndarray:
    """A field as a plain numeric array most readers of ``fmt`` accept."""
    values = np.asarray(values)
    if values.dtype == np.bool_:
        return values.astype(np.uint8)
    if values.dtype.kind not in "iuf":
        raise CloudFormatError(f"{path}: field {name!r} has dtype {values.dtype}, which {fmt} cannot store")
    if values.dtype.kind == "f" and values.dtype.itemsize < 4:
        return values.astype(np.float32)
    if values.dtype.kind in "iu" and values.dtype.itemsize == 8 and values.size:
        narrowed = np.int32 if values.dtype.kind == "i" else np.uint32
        info = np.iinfo(narrowed)
        if info.min <= values.min() and values.max() <= info.max:
            return values.astype(narrowed)
    return values


def add_field(fields: dict[str, np.ndarray], name: str, values: np.ndarray) -> None:
    """``values`` as the field ``name``; an array of k columns as the fields ``name_0`` ... ``name_{k-1}``."""
    if values.ndim == 2:
        for k in range(values.shape[1]):
            fields[f"{name}_{k}"] = np.ascontiguousarray(values[:, k])
    else:
        fields[name] = values


# -------------------------------------------------------- error text


def sniff(head: bytes) -> str:
    """' (it looks like a JPEG image)' and the like, for a file whose name lies about its format."""
    signatures = ((b"\xff\xd8\xff", "a JPEG image"), (b"\x89PNG", "a PNG image"), (b"II*\x00", "a TIFF image"),
                  (b"MM\x00*", "a TIFF image"), (b"%PDF", "a PDF document"), (b"PK\x03\x04", "a ZIP archive"),
                  (b"\x1f\x8b", "a gzip file"), (b"LASF", "a LAS/LAZ file"), (b"ply", "a PLY file"),
                  (b"# .PCD", "a PCD file"), (b"VERSION", "a PCD file"))
    for magic, what in signatures:
        if head.startswith(magic):
            return f" (it looks like {what})"
    return ""


def one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


# ------------------------------------------------------- text tables


def split(line: str, delimiter: str | None) -> list[str]:
    return [t.strip() for t in line.split(delimiter)] if delimiter else line.split()


def is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def parse_numbers(path: Path, body: str, *, first_line: int, delimiter: str | None, what: str) -> np.ndarray:
    """All rows of ``body`` as a float64 table; one clear line for the first bad row."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": handled by the caller
            comments = ("#", "//") if "//" in body else "#"  # two markers make np.loadtxt half as fast
            table = np.loadtxt(io.StringIO(body), dtype=np.float64, comments=comments, delimiter=delimiter, ndmin=2)
    except ValueError as exc:
        raise CloudFormatError(f"{path}: {_find_bad_row(body, first_line, delimiter, what) or one_line(exc)}") from None
    return table


def _find_bad_row(body: str, first_line: int, delimiter: str | None, what: str) -> str | None:
    """The slow path, only after np.loadtxt failed: find the offending line and say what is wrong."""
    n_cols = None
    for number, line in enumerate(body.splitlines(), start=first_line + 1):
        cut = min((k for k in (line.find("#"), line.find("//")) if k >= 0), default=len(line))
        line = line[:cut].strip()
        if not line:
            continue
        tokens = split(line, delimiter)
        for token in tokens:
            if not is_number(token):
                shown = repr(token[:40]) if token else "an empty value"
                return f"line {number}: {shown} is not a number"
        if n_cols is None:
            n_cols = len(tokens)
        elif len(tokens) != n_cols:
            return f"line {number} has {len(tokens)} values, {what} has {n_cols}"
    return None


def text_format(values: np.ndarray) -> str:
    if values.dtype.kind in "iub":
        return "%d"
    return "%.9g" if values.dtype.itemsize <= 4 else "%r"  # %.9g: float32 exactly; %r: the shortest exact float64


def write_rows(handle, columns: list[np.ndarray], formats: list[str], delimiter: str, chunk: int = 200_000) -> None:
    """Rows of text, ``chunk`` at a time (one format string per row: the fastest pure-Python way)."""
    row = delimiter.join(formats) + "\n"
    n = len(columns[0]) if columns else 0
    binary = "b" in getattr(handle, "mode", "")
    for start in range(0, n, chunk):
        lists = [np.asarray(values[start:start + chunk]).tolist() for values in columns]
        text = "".join([row % values for values in zip(*lists)])
        handle.write(text.encode("ascii") if binary else text)
