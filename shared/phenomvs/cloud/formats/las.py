"""ASPRS LAS 1.0-1.4, and LAZ through lazrs (both by laspy, imported when first needed).

Reading
    Scaled coordinates as float64; red/green/blue as colours (16-bit; a file
    whose colour values all stay below 256 was written with 8-bit colours,
    as some tools do, and is scaled by 1/255); ``intensity``
    and ``classification`` always as fields; the other standard dimensions
    (``return_number``, ``gps_time``, ``user_data``, ``point_source_id`` ...)
    as fields only when some point has a non-zero value; every extra
    dimension as a field (an array-valued one of k elements as ``name_0`` ...;
    extra dimensions nx/ny/nz or normal_x/... become the normals).
Writing
    LAS 1.4, point format 7 (with RGB) when the cloud has colours, else 6;
    coordinates to 0.1 mm (the scale is coarsened by powers of ten only when
    the extent needs more than 32 bits), offsets at the whole metre below the
    minimum; colours as 16-bit; fields ``intensity``, ``classification``,
    ``user_data``, ``point_source_id``, ``gps_time`` ... go to the standard
    dimensions when their values fit, every other field (and normals, as
    nx ny nz) to an extra dimension. LAS stores integers: a cloud with
    non-finite coordinates is refused.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phenomvs.cloud.formats.common import (
    NORMAL_ALIASES,
    NORMAL_NAMES,
    add_field,
    colors_to_unit,
    narrow,
    one_line,
    sniff,
)
from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.errors import CloudFormatError

_LAS_STANDARD_FIELDS = ("intensity", "classification", "user_data", "point_source_id", "gps_time", "return_number",
                        "number_of_returns", "scan_angle", "scan_angle_rank", "scanner_channel", "scan_direction_flag",
                        "edge_of_flight_line", "synthetic", "key_point", "withheld", "overlap")
_LAS_ALWAYS = ("intensity", "classification")


def read_las(path: Path) -> PointCloud:
    import laspy

    with path.open("rb") as handle:
        head = handle.read(375)
    if not head.startswith(b"LASF"):
        raise CloudFormatError(f"{path}: not a LAS/LAZ file (no 'LASF' signature){sniff(head[:16])}")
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
        raise CloudFormatError(f"{path}: cannot read as LAS: {one_line(exc)}") from exc
    except Exception as exc:
        if path.suffix.lower() == ".laz":
            raise CloudFormatError(f"{path}: truncated or corrupt LAZ data ({one_line(exc)})") from exc
        raise

    points = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)]).astype(np.float64)
    dims = list(las.point_format.dimension_names)
    colors = None
    if all(name in dims for name in ("red", "green", "blue")):
        colors = colors_to_unit(np.column_stack([np.asarray(las[name]) for name in ("red", "green", "blue")]))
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
    for triple in NORMAL_ALIASES:
        if all(name in lower for name in triple):
            normals = np.column_stack([np.asarray(las[lower[name]]) for name in triple])
            extra = [name for name in extra if name.lower() not in triple]
            break
    for name in extra:
        add_field(fields, name, np.array(las[name]))
    return PointCloud(points, colors=colors, normals=normals, fields=fields)


def write_las(path: Path, cloud: PointCloud, *, binary: bool) -> None:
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
        values = narrow(path, name, values, "LAS")
        if name in _LAS_STANDARD_FIELDS and name in standard:
            target = record.array[name].dtype if name in record.array.dtype.names else None
            if not _fits_las_dimension(name, values, target):
                raise CloudFormatError(f"{path}: field {name!r} holds values the LAS {name} dimension cannot store")
            to_standard[name] = values
        elif name in standard or name in ("X", "Y", "Z", "red", "green", "blue"):
            raise CloudFormatError(f"{path}: field {name!r} clashes with a LAS standard dimension")
        else:
            extra.append((name, values))
    if cloud.normals is not None:
        extra += [(name, cloud.normals[:, i]) for i, name in enumerate(NORMAL_NAMES) if name not in cloud.fields]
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


def _fits_las_dimension(name: str, values: np.ndarray, target: np.dtype | None) -> bool:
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
