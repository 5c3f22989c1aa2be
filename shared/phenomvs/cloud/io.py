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
(every other per-point value, with its own dtype). The details of each format
are in its module's docstring under :mod:`phenomvs.cloud.formats`.

PLY (:mod:`~phenomvs.cloud.formats.ply`)
    x y z; red/green/blue (or r/g/b, diffuse_*); nx ny nz; every other vertex
    property is a field under its own name.
PCD (:mod:`~phenomvs.cloud.formats.pcd`)
    x y z; normal_x normal_y normal_z; ``rgb``/``rgba`` unpacked from PCL's
    0xAARRGGBB (an alpha other than 255 also gives an ``alpha`` field); other
    fields keep their name and type, one of COUNT k > 1 as ``name_0`` ...
    ``name_{k-1}``. An organised cloud is returned row by row, NaN points kept.
Text (:mod:`~phenomvs.cloud.formats.text`: ``.xyz`` ``.txt`` ``.csv`` ``.pts``)
    Columns are named by the ``fields=`` argument of :func:`read_cloud` (one
    name per column; ``None``, ``""`` or ``"_"`` drops one), else by a header
    line (``x,y,z,red,green,blue,label``, or CloudCompare's comment ``//X Y Z
    R G B``), else x y z, r g b when columns 4-6 look like colours, and
    ``col<i>`` for every other column (``i`` its 0-based index). Names match
    case-insensitively: x y z; r g b or red green blue; nx ny nz or normal_x
    normal_y normal_z; other names become fields (int32 when all values are
    integers, else float64). The TomatoPGT annotated text (11 columns) reads
    with colours from columns 4-6 and fields ``col6`` ... ``col10``; pass
    ``fields=TOMATOPGT_TXT_FIELDS`` to name them ``class``, ``instance``,
    ``pal_r``, ``pal_g``, ``pal_b``.
LAS / LAZ (:mod:`~phenomvs.cloud.formats.las`)
    Scaled coordinates; red/green/blue as colours; ``intensity`` and
    ``classification`` always as fields, the other standard dimensions only
    when some point has a non-zero value; every extra dimension as a field
    (nx/ny/nz or normal_x/... become the normals).

Writing
-------
:func:`write_cloud` writes every format above. ``binary=`` applies to PLY and
PCD (``binary=False`` writes ASCII); the others ignore it. Coordinates go as
float32 within 1 km of the origin (float64 beyond; text: 6 decimals; LAS:
0.1 mm), colours as 8-bit (16-bit in LAS), fields under their names (in LAS
the standard dimensions where the names and values fit, else extra
dimensions). :func:`write_mesh` and :func:`read_mesh` handle triangle meshes
as PLY.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from phenomvs.cloud.formats import las, pcd, ply, text
from phenomvs.cloud.formats.common import one_line
from phenomvs.cloud.formats.lzf import lzf_decompress as _lzf_decompress  # noqa: F401  (the tests import it from here)
from phenomvs.cloud.mesh import TriangleMesh
from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.errors import CloudFormatError, EmptyCloudError

#: Column names of the TomatoPGT ``*_annotated_ext.txt`` files, for
#: ``read_cloud(path, fields=TOMATOPGT_TXT_FIELDS)``: x y z r g b class_id
#: instance_id and the annotation palette colour (-1 = unannotated).
TOMATOPGT_TXT_FIELDS = ("x", "y", "z", "r", "g", "b", "class", "instance", "pal_r", "pal_g", "pal_b")

_TEXT_SUFFIXES = (".xyz", ".txt", ".csv", ".pts")
_READERS = {".ply": ply.read_ply, ".pcd": pcd.read_pcd, ".las": las.read_las, ".laz": las.read_las,
            **{suffix: text.read_text for suffix in _TEXT_SUFFIXES}}
_WRITERS = {".ply": ply.write_ply, ".pcd": pcd.write_pcd, ".las": las.write_las, ".laz": las.write_las,
            **{suffix: text.write_text for suffix in _TEXT_SUFFIXES}}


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
        cloud = text.read_text(path, fields) if suffix in _TEXT_SUFFIXES else reader(path)
    except (CloudFormatError, EmptyCloudError):
        raise
    except Exception as exc:  # the format libraries raise many kinds; the user needs one line
        raise CloudFormatError(f"{path}: cannot read as {suffix.lstrip('.').upper()}: {one_line(exc)}") from exc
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


def write_mesh(path: str | Path, mesh: TriangleMesh, *, binary: bool = True) -> Path:
    """Write a triangle mesh as PLY, with vertex colours and per-face fields."""
    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise CloudFormatError(f"{path}: meshes are written as .ply")
    path.parent.mkdir(parents=True, exist_ok=True)
    ply.write_mesh(path, mesh, binary=binary)
    return path


def write_lines(path: str | Path, vertices, edges) -> Path:
    """Write line segments as PLY: (V, 3) vertices and an ``edge`` element of (E, 2) index pairs.

    Viewers such as CloudCompare and MeshLab draw the edges; it is how a
    skeleton is written beside its cloud.
    """
    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise CloudFormatError(f"{path}: line segments are written as .ply")
    path.parent.mkdir(parents=True, exist_ok=True)
    ply.write_lines(path, vertices, edges)
    return path


def read_mesh(path: str | Path) -> TriangleMesh:
    """Read a triangle mesh PLY written by :func:`write_mesh` (or any triangle PLY)."""
    return ply.read_mesh(Path(path))
