"""Point-cloud file formats: round trips, the real data sets, and bad input for every format."""

from __future__ import annotations

import re
import struct

import laspy
import numpy as np
import open3d as o3d
import pytest

from phenomvs.cloud.io import TOMATOPGT_TXT_FIELDS, _lzf_decompress, read_cloud, write_cloud
from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.errors import CloudFormatError, EmptyCloudError
from phenomvs.settings import data_dir

JPEG_HEAD = b"\xff\xd8\xff\xe0\x00\x10JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00" + bytes(range(256)) * 4


# ------------------------------------------------------------------ helpers


def make_cloud(n: int = 400, *, colors: bool = True, normals: bool = True, fields: bool = True, seed: int = 0) -> PointCloud:
    """A plant-sized cloud (metres) whose colours are exact 8-bit values."""
    rng = np.random.default_rng(seed)
    points = rng.random((n, 3)) * np.array([0.4, 0.3, 1.3]) + np.array([31.3, 17.7, 0.05])
    rgb = rng.integers(0, 256, (n, 3)).astype(np.float32) / 255.0 if colors else None
    nrm = None
    if normals:
        nrm = rng.normal(size=(n, 3))
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    extra = {}
    if fields:
        extra = {
            "label": rng.integers(0, 5, n).astype(np.int32),
            "instance": rng.integers(-1, 40, n).astype(np.int32),
            "confidence": rng.random(n).astype(np.float32),
        }
    return PointCloud(points, colors=rgb, normals=nrm, fields=extra)


def assert_error(excinfo: pytest.ExceptionInfo, path, *fragments: str) -> None:
    """The message is one line, names the file and says what is wrong."""
    message = str(excinfo.value)
    assert "\n" not in message, message
    assert str(path) in message, message
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"


def lzf_compress(data: bytes) -> bytes:
    """A small reference LZF compressor (liblzf's format): greedy, hash of 3 bytes."""
    out, literal, table = bytearray(), bytearray(), {}
    i, n = 0, len(data)

    def flush() -> None:
        for k in range(0, len(literal), 32):
            chunk = literal[k:k + 32]
            out.append(len(chunk) - 1)
            out.extend(chunk)
        literal.clear()

    while i < n:
        if i + 2 < n:
            key = data[i:i + 3]
            ref = table.get(key)
            table[key] = i
            if ref is not None and i - ref - 1 <= 0x1FFF:
                length, longest = 3, min(264, n - i)
                while length < longest and data[ref + length] == data[i + length]:
                    length += 1
                flush()
                offset, code = i - ref - 1, length - 2
                if code < 7:
                    out.append((code << 5) | (offset >> 8))
                else:
                    out += bytes([(7 << 5) | (offset >> 8), code - 7])
                out.append(offset & 0xFF)
                i += length
                continue
        literal.append(data[i])
        i += 1
    flush()
    return bytes(out)


def pcd_file(path, fields, sizes, types, counts, body: bytes, *, data="binary", width=None, height=1, points=None,
             viewpoint="0 0 0 1 0 0 0"):
    n = points
    lines = [
        "# .PCD v0.7 - Point Cloud Data file format",
        "VERSION 0.7",
        "FIELDS " + " ".join(fields),
        "SIZE " + " ".join(map(str, sizes)),
        "TYPE " + " ".join(types),
        "COUNT " + " ".join(map(str, counts)),
        f"WIDTH {width if width is not None else n}",
        f"HEIGHT {height}",
        f"VIEWPOINT {viewpoint}",
        f"POINTS {n}",
        f"DATA {data}",
    ]
    path.write_bytes(("\n".join(lines) + "\n").encode() + body)
    return path


def packed_rgb(rgb: np.ndarray, alpha: int | np.ndarray = 0) -> np.ndarray:
    rgb = rgb.astype(np.uint32)
    return (np.asarray(alpha, dtype=np.uint32) << 24) | (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]


# -------------------------------------------------------------- round trips

# extension, write options, coordinate / normal tolerance (format precision)
ROUND_TRIPS = [
    (".ply", {"binary": True}, 4e-6, 1e-7),
    (".ply", {"binary": False}, 4e-6, 1e-6),
    (".pcd", {"binary": True}, 4e-6, 1e-7),
    (".pcd", {"binary": False}, 4e-6, 1e-6),
    (".xyz", {}, 6e-7, 6e-7),
    (".txt", {}, 6e-7, 6e-7),
    (".csv", {}, 6e-7, 6e-7),
    (".pts", {}, 6e-7, 6e-7),
    (".las", {}, 5.1e-5, 1e-7),
    (".laz", {}, 5.1e-5, 1e-7),
]


@pytest.mark.parametrize(("suffix", "options", "tol", "normal_tol"), ROUND_TRIPS, ids=[f"{s}-{o}" for s, o, _, _ in ROUND_TRIPS])
def test_round_trip_points_colours_normals_fields(tmp_path, suffix, options, tol, normal_tol):
    cloud = make_cloud()
    path = write_cloud(tmp_path / f"cloud{suffix}", cloud, **options)
    back = read_cloud(path)
    assert len(back) == len(cloud)
    assert back.points.dtype == np.float64
    np.testing.assert_allclose(back.points, cloud.points, rtol=0, atol=tol)
    np.testing.assert_allclose(back.colors, cloud.colors, rtol=0, atol=1e-6)  # 8-bit (16-bit in LAS) holds k/255 exactly
    np.testing.assert_allclose(back.normals, cloud.normals, rtol=0, atol=normal_tol)
    for name in ("label", "instance"):
        assert np.issubdtype(back.fields[name].dtype, np.integer), name
        np.testing.assert_array_equal(back.fields[name], cloud.fields[name])
    np.testing.assert_allclose(back.fields["confidence"], cloud.fields["confidence"], rtol=0, atol=1e-7)


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz", ".txt", ".csv", ".pts", ".las", ".laz"])
def test_round_trip_bare_points(tmp_path, suffix):
    cloud = make_cloud(50, colors=False, normals=False, fields=False)
    back = read_cloud(write_cloud(tmp_path / f"bare{suffix}", cloud))
    np.testing.assert_allclose(back.points, cloud.points, atol=5.1e-5)
    assert back.colors is None and back.normals is None
    if suffix in (".las", ".laz"):
        assert set(back.fields) == {"intensity", "classification"}  # always read from LAS, zero here
    else:
        assert back.fields == {}


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz", ".csv", ".pts"])
def test_nan_and_inf_coordinates_are_kept(tmp_path, suffix):
    cloud = make_cloud(20)
    cloud.points[3] = np.nan
    cloud.points[7, 1] = np.inf
    cloud.points[8, 2] = -np.inf
    back = read_cloud(write_cloud(tmp_path / f"holes{suffix}", cloud))
    assert len(back) == 20
    assert np.isnan(back.points[3]).all()
    assert back.points[7, 1] == np.inf and back.points[8, 2] == -np.inf
    assert back.finite_mask().sum() == 17


def test_pcd_ascii_round_trip_with_georeferenced_doubles(tmp_path):
    cloud = make_cloud(30, fields=False)
    cloud.points += np.array([500_000.0, 5_700_000.0, 100.0])
    for binary in (True, False):
        path = write_cloud(tmp_path / f"geo{int(binary)}.pcd", cloud, binary=binary)
        assert b"TYPE F F F" in path.read_bytes()[:400]
        assert b"SIZE 8 8 8" in path.read_bytes()[:400]
        np.testing.assert_allclose(read_cloud(path).points, cloud.points, rtol=0, atol=1e-9)


def test_pcd_writes_pcl_packed_rgb_float_and_open3d_reads_it(tmp_path):
    cloud = make_cloud(100, fields=False)
    path = write_cloud(tmp_path / "pcl.pcd", cloud)
    head = path.read_bytes()[:300].decode("ascii", "replace")
    assert "FIELDS x y z normal_x normal_y normal_z rgb" in head
    assert "TYPE F F F F F F F" in head
    theirs = o3d.io.read_point_cloud(str(path))
    np.testing.assert_allclose(np.asarray(theirs.points), cloud.points, atol=4e-6)
    np.testing.assert_allclose(np.asarray(theirs.colors), cloud.colors, atol=1e-6)


def test_pcd_alpha_field_round_trips_as_rgba(tmp_path):
    cloud = make_cloud(40, normals=False, fields=False)
    alpha = np.arange(40, dtype=np.uint8) * 5
    cloud.fields["alpha"] = alpha
    path = write_cloud(tmp_path / "rgba.pcd", cloud)
    assert b"FIELDS x y z rgba" in path.read_bytes()[:200]
    back = read_cloud(path)
    np.testing.assert_array_equal(back.fields["alpha"], alpha)
    np.testing.assert_allclose(back.colors, cloud.colors, atol=1e-6)


def test_pcd_field_types_bool_int64_and_spaces(tmp_path):
    cloud = make_cloud(10, colors=False, normals=False, fields=False)
    cloud.fields = {"flag": np.arange(10) % 2 == 0, "id": np.arange(10, dtype=np.int64) * 1000, "big id": np.full(10, 2**40, np.int64),
                    "d": np.linspace(0, 1, 10)}
    back = read_cloud(write_cloud(tmp_path / "types.pcd", cloud))
    assert back.fields["flag"].dtype == np.uint8 and back.fields["flag"].tolist() == [1, 0] * 5
    assert back.fields["id"].dtype == np.int32  # narrowed: the values fit
    assert back.fields["big_id"].dtype == np.int64 and back.fields["big_id"][0] == 2**40
    assert back.fields["d"].dtype == np.float64


def test_text_writers_emit_a_header_naming_the_columns(tmp_path):
    cloud = make_cloud(5, normals=False)
    assert write_cloud(tmp_path / "a.csv", cloud).read_text().splitlines()[0] == "x,y,z,red,green,blue,label,instance,confidence"
    assert write_cloud(tmp_path / "a.xyz", cloud).read_text().splitlines()[0] == "//x y z red green blue label instance confidence"
    cloud.fields["intensity"] = np.arange(5, dtype=np.int32)
    lines = write_cloud(tmp_path / "a.pts", cloud).read_text().splitlines()
    assert lines[0] == "5"
    assert lines[1] == "//x y z intensity red green blue label instance confidence"
    assert read_cloud(tmp_path / "a.pts").fields["intensity"].tolist() == [0, 1, 2, 3, 4]


def test_las_header_scales_offsets_and_standard_dimensions(tmp_path):
    cloud = make_cloud(60)
    cloud.points += np.array([500_000.0, 5_700_000.0, 0.0])  # UTM-like
    cloud.fields["classification"] = np.arange(60, dtype=np.int32) % 7
    cloud.fields["intensity"] = (np.arange(60) * 1000).astype(np.uint16)
    cloud.fields["gps_time"] = np.linspace(0, 5, 60)
    path = write_cloud(tmp_path / "geo.las", cloud)
    las = laspy.read(str(path))
    assert las.header.point_format.id == 7
    np.testing.assert_allclose(las.header.scales, 1e-4)
    assert np.all(las.header.offsets <= cloud.points.min(axis=0))
    np.testing.assert_array_equal(np.asarray(las.classification), cloud.fields["classification"])
    np.testing.assert_array_equal(np.asarray(las.intensity), cloud.fields["intensity"])
    assert set(las.point_format.extra_dimension_names) == {"label", "instance", "confidence", "nx", "ny", "nz"}
    back = read_cloud(path)
    np.testing.assert_allclose(back.points, cloud.points, rtol=0, atol=5.1e-5)
    np.testing.assert_allclose(back.fields["gps_time"], cloud.fields["gps_time"])
    assert "return_number" not in back.fields  # zero everywhere: dropped
    np.testing.assert_array_equal(back.fields["classification"], cloud.fields["classification"])


def test_las_without_colours_uses_format_6_and_huge_extent_coarsens_the_scale(tmp_path):
    cloud = PointCloud(np.array([[0.0, 0.0, 0.0], [1e6, 2.0, 3.0]]))
    path = write_cloud(tmp_path / "wide.las", cloud)
    las = laspy.read(str(path))
    assert las.header.point_format.id == 6
    assert las.header.scales[0] == pytest.approx(1e-3) and las.header.scales[1] == pytest.approx(1e-4)
    np.testing.assert_allclose(read_cloud(path).points, cloud.points, atol=5e-4)


def test_las_written_by_laspy_with_16_bit_colours_and_array_extra_dims(tmp_path):
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.add_extra_dims([laspy.ExtraBytesParams(name="normal_x", type=np.float32), laspy.ExtraBytesParams(name="normal_y", type=np.float32),
                           laspy.ExtraBytesParams(name="normal_z", type=np.float32), laspy.ExtraBytesParams(name="vec", type="3f8")])
    header.scales, header.offsets = [0.001] * 3, [0, 0, 0]
    las = laspy.LasData(header)
    las.points = laspy.ScaleAwarePointRecord.zeros(3, header=header)
    las.x, las.y, las.z = np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0]), np.array([7.0, 8.0, 9.0])
    las.red, las.green, las.blue = np.array([65535, 0, 32768]), np.array([0, 65535, 0]), np.array([1000, 0, 65535])
    las.normal_z = np.array([1.0, 1.0, -1.0])
    las.vec = np.arange(9.0).reshape(3, 3)
    las.gps_time = np.array([1.5, 2.5, 3.5])
    las.write(str(tmp_path / "theirs.las"))
    back = read_cloud(tmp_path / "theirs.las")
    np.testing.assert_allclose(back.colors[:, 0], [1.0, 0.0, 32768 / 65535], atol=1e-6)
    np.testing.assert_allclose(back.normals[:, 2], [1.0, 1.0, -1.0])
    assert [back.fields[f"vec_{k}"].tolist() for k in range(3)] == [[0, 3, 6], [1, 4, 7], [2, 5, 8]]
    assert back.fields["gps_time"].tolist() == [1.5, 2.5, 3.5]


def test_las_refuses_non_finite_points_and_unstorable_classification(tmp_path):
    cloud = make_cloud(5)
    cloud.points[2] = np.nan
    with pytest.raises(CloudFormatError) as excinfo:
        write_cloud(tmp_path / "nan.las", cloud)
    assert_error(excinfo, tmp_path / "nan.las", "1 non-finite points")
    cloud = make_cloud(5)
    cloud.fields["classification"] = np.array([-1, 0, 1, 2, 3])
    with pytest.raises(CloudFormatError) as excinfo:
        write_cloud(tmp_path / "cls.laz", cloud)
    assert_error(excinfo, tmp_path / "cls.laz", "'classification'")


# --------------------------------------------------------------------- PCD


def test_pcd_binary_pcl_packed_float_rgb_even_with_alpha_255_nan_bits(tmp_path):
    rgb = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [12, 34, 56]])
    xyz = np.arange(12, dtype=np.float32).reshape(4, 3)
    for alpha in (0, 255):  # 0xFF...... is a NaN as a float: its bits must survive untouched
        bits = packed_rgb(rgb, alpha)
        body = np.rec.fromarrays([xyz[:, 0], xyz[:, 1], xyz[:, 2], bits.view(np.float32)], names="x,y,z,rgb").tobytes()
        path = pcd_file(tmp_path / f"rgb{alpha}.pcd", "x y z rgb".split(), [4] * 4, "FFFF", [1] * 4, body, points=4)
        back = read_cloud(path)
        np.testing.assert_array_equal(np.rint(back.colors * 255), rgb)
        assert back.fields == {}


def test_pcd_scalar_fields_count_padding_and_viewpoint(tmp_path):
    n = 6
    rec = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("label", "<u4"),
                             ("hist", "<f4", (3,)), ("_", "<u1", (4,)), ("ring", "<u2"), ("t", "<f8")])
    rec["x"] = np.arange(n)
    rec["intensity"] = np.linspace(0, 1, n)
    rec["label"] = [1, 1, 2, 2, 3, 4000000000]
    rec["hist"] = np.arange(3 * n).reshape(n, 3)
    rec["_"] = 255
    rec["ring"] = 7
    rec["t"] = 1e9 + np.arange(n)
    path = pcd_file(tmp_path / "fields.pcd", "x y z intensity label hist _ ring t".split(), [4, 4, 4, 4, 4, 4, 1, 2, 8],
                    "FFFFUFUUF", [1, 1, 1, 1, 1, 3, 4, 1, 1], rec.tobytes(), points=n, viewpoint="5 5 5 0 1 0 0")
    back = read_cloud(path)
    np.testing.assert_array_equal(back.points[:, 0], np.arange(n))  # VIEWPOINT not applied
    assert sorted(back.fields) == ["hist_0", "hist_1", "hist_2", "intensity", "label", "ring", "t"]
    assert back.fields["label"].dtype == np.uint32 and back.fields["label"][-1] == 4000000000
    assert back.fields["hist_2"].tolist() == [2, 5, 8, 11, 14, 17]
    assert back.fields["ring"].dtype == np.uint16
    assert back.fields["t"][-1] == 1e9 + 5
    assert back.colors is None and back.normals is None


def test_pcd_organised_cloud_keeps_nan_points_row_by_row(tmp_path):
    width, height = 4, 3
    xyz = np.arange(width * height * 3, dtype=np.float32).reshape(-1, 3)
    xyz[[1, 6, 11]] = np.nan  # PCL marks missing pixels with NaN
    path = pcd_file(tmp_path / "organised.pcd", ["x", "y", "z"], [4] * 3, "FFF", [1] * 3, xyz.tobytes(), width=width, height=height,
                    points=width * height)
    back = read_cloud(path)
    assert len(back) == 12 and (~back.finite_mask()).sum() == 3
    grid = back.points.reshape(height, width, 3)
    assert np.isnan(grid[1, 2]).all() and grid[2, 0, 0] == 24.0


def test_pcd_width_0_height_0_means_unorganised_as_in_pcl(tmp_path):
    xyz = np.ones((5, 3), np.float32)
    path = pcd_file(tmp_path / "wh0.pcd", ["x", "y", "z"], [4] * 3, "FFF", [1] * 3, xyz.tobytes(), width=0, height=0, points=5)
    assert len(read_cloud(path)) == 5


def test_pcd_ascii_rgb_as_pcl_integer_and_as_float_text(tmp_path):
    rgb = np.array([[200, 100, 50], [1, 2, 3]])
    bits = packed_rgb(rgb, 255)
    floats = packed_rgb(rgb, 0).view(np.float32)
    rows = [f"0.5 1.5 2.5 {bits[0]} 3 {floats[0]:.9g}", f"1 2 nan {bits[1]} 4 {floats[1]:.9g}"]
    path = pcd_file(tmp_path / "ascii.pcd", "x y z rgba label rgb".split(), [4] * 6, "FFFUUF", [1] * 6,
                    ("\n".join(rows) + "\n").encode(), data="ascii", points=2)
    back = read_cloud(path)
    np.testing.assert_array_equal(np.rint(back.colors * 255), rgb)  # from rgb (taken before rgba), a float as text
    packed = back.fields["rgba"]  # the second colour field stays a uint32 field, its integer text decoded exactly
    assert packed.dtype == np.uint32
    np.testing.assert_array_equal(np.column_stack([(packed >> s) & 255 for s in (16, 8, 0)]), rgb)
    assert (packed >> 24).tolist() == [255, 255]
    assert back.fields["label"].tolist() == [3, 4]
    assert np.isnan(back.points[1, 2])


def test_pcd_binary_compressed_reference_lzf(tmp_path):
    n = 300
    rng = np.random.default_rng(3)
    columns = {"x": rng.random(n).astype("<f4"), "y": np.zeros(n, "<f4"), "z": np.repeat(np.arange(10, dtype="<f4"), 30),
               "rgb": packed_rgb(rng.integers(0, 256, (n, 3))), "label": (np.arange(n) % 4).astype("<u2"),
               "vec": np.tile(np.arange(2, dtype="<f8"), (n, 1))}
    sizes, types, counts = [4, 4, 4, 4, 2, 8], "FFFUUF", [1, 1, 1, 1, 1, 2]
    soa = b"".join(np.ascontiguousarray(v).tobytes() for v in columns.values())  # field after field
    packed = lzf_compress(soa)
    assert len(packed) < len(soa)
    body = struct.pack("<II", len(packed), len(soa)) + packed
    path = pcd_file(tmp_path / "comp.pcd", list(columns), sizes, types, counts, body, data="binary_compressed", points=n)
    back = read_cloud(path)
    for axis, i in zip("xyz", range(3)):
        np.testing.assert_array_equal(back.points[:, i], columns[axis])
    np.testing.assert_array_equal(np.rint(back.colors[:, 0] * 255).astype(int), (columns["rgb"] >> 16) & 255)
    assert back.fields["label"].tolist() == columns["label"].tolist()
    assert back.fields["vec_1"].tolist() == [1.0] * n


def test_pcd_binary_compressed_written_by_open3d(tmp_path):
    """Open3D compresses with liblzf itself: an independent check of the decompressor."""
    cloud = make_cloud(5000, fields=False)
    theirs = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points))
    theirs.colors = o3d.utility.Vector3dVector(cloud.colors.astype(np.float64))
    theirs.normals = o3d.utility.Vector3dVector(cloud.normals.astype(np.float64))
    path = tmp_path / "o3d.pcd"
    assert o3d.io.write_point_cloud(str(path), theirs, compressed=True)
    assert b"DATA binary_compressed" in path.read_bytes()[:400]
    back = read_cloud(path)
    np.testing.assert_allclose(back.points, cloud.points, atol=4e-6)
    np.testing.assert_allclose(back.colors, cloud.colors, atol=1e-6)
    np.testing.assert_allclose(back.normals, cloud.normals, atol=1e-7)


@pytest.mark.parametrize("data", [b"", b"a", b"abc" * 500, bytes(5000), bytes(range(256)) * 40, b"xy" * 3000 + b"z" * 700,
                                  np.random.default_rng(1).integers(0, 4, 20000).astype(np.uint8).tobytes(),
                                  np.random.default_rng(2).integers(0, 256, 3000).astype(np.uint8).tobytes()])
def test_lzf_decompress_inverts_the_reference_compressor(data):
    assert _lzf_decompress(lzf_compress(data), len(data)) == data


def test_lzf_hand_made_streams():
    assert _lzf_decompress(b"\x02abc", 3) == b"abc"
    # literal 'a', then a back-reference of 7 + 5 + 2 = 14 bytes from 1 back: an overlapping run
    assert _lzf_decompress(b"\x00a" + bytes([0xE0, 5, 0]), 15) == b"a" * 15
    # 'abcd', then 6 bytes from 4 back (a pattern copy), then 3 bytes from 10 back
    assert _lzf_decompress(b"\x03abcd" + bytes([4 << 5, 3]) + bytes([1 << 5, 9]), 13) == b"abcdabcdab" + b"abc"
    with pytest.raises(ValueError, match="before the start"):
        _lzf_decompress(b"\x00a" + bytes([0x20, 5]), 10)
    with pytest.raises(ValueError, match="passes the end"):
        _lzf_decompress(b"\x05ab", 6)
    with pytest.raises(ValueError, match="ends inside a back-reference"):
        _lzf_decompress(b"\x00a\xe0", 10)
    with pytest.raises(ValueError, match="more than"):
        _lzf_decompress(b"\x00a" + bytes([0xE0, 200, 0]), 10)


# -------------------------------------------------------------------- text


def test_text_csv_header_names_colours_and_fields(tmp_path):
    path = tmp_path / "named.csv"
    path.write_text("x,y,z,red,green,blue,label\n1,2,3,255,0,0,4\n4,5,6,0,128,255,7\n")
    back = read_cloud(path)
    np.testing.assert_array_equal(back.points, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_allclose(back.colors, [[1, 0, 0], [0, 128 / 255, 1]], atol=1e-7)
    assert back.fields["label"].tolist() == [4, 7] and back.fields["label"].dtype == np.int32


def test_text_cloudcompare_comment_header_any_column_order(tmp_path):
    path = tmp_path / "cc.txt"
    path.write_text("// exported\n//Label X Y Z R G B Nx Ny Nz Score\n1 0.1 0.2 0.3 0.5 0.25 1 0 0 1 0.75\n2 1 2 3 0 0 0 1 0 0 1.5\n")
    back = read_cloud(path)
    np.testing.assert_array_equal(back.points[1], [1, 2, 3])
    np.testing.assert_allclose(back.colors[0], [0.5, 0.25, 1.0])  # max <= 1: taken as [0, 1]
    np.testing.assert_array_equal(back.normals[1], [1, 0, 0])
    assert back.fields["Label"].tolist() == [1, 2]
    assert back.fields["Score"].dtype == np.float64 and back.fields["Score"].tolist() == [0.75, 1.5]


def test_text_default_naming_rules(tmp_path):
    def read(text: str, name: str = "d.xyz") -> PointCloud:
        (tmp_path / name).write_text(text)
        return read_cloud(tmp_path / name)

    bare = read("1 2 3\n4 5 6\n")
    assert bare.colors is None and bare.fields == {}
    four = read("1 2 3 0.5\n4 5 6 1.5\n")
    assert four.fields["col3"].tolist() == [0.5, 1.5]
    rgb = read("1 2 3 10 20 30\n4 5 6 255 0 7\n")
    np.testing.assert_allclose(rgb.colors[0], np.array([10, 20, 30]) / 255, atol=1e-7)
    unit = read("1 2 3 0.1 0.2 0.3 9\n4 5 6 1 0 0.5 8\n")
    np.testing.assert_allclose(unit.colors[1], [1, 0, 0.5])
    assert unit.fields["col6"].tolist() == [9, 8]
    normals = read("1 2 3 -0.6 0 0.8\n4 5 6 0 1 0\n")  # negatives: not colours
    assert normals.colors is None and sorted(normals.fields) == ["col3", "col4", "col5"]
    pts = read("2\n1 2 3 -200 10 20 30\n4 5 6 1500 40 50 60\n", "d.pts")  # Leica: x y z intensity r g b
    assert pts.fields["intensity"].tolist() == [-200, 1500]
    np.testing.assert_allclose(pts.colors[1], np.array([40, 50, 60]) / 255, atol=1e-7)


def test_text_tomatopgt_layout_default_and_named(tmp_path):
    path = tmp_path / "BFS_annotated_ext.txt"
    path.write_text("0.03127 0.04849 -0.00190   19  24  21  -1 -1    0   0   0\n"
                    "0.03144 0.04845 -0.00155   29  31  24  3 1    0   0 255\n")
    default = read_cloud(path)
    np.testing.assert_allclose(default.colors[1], np.array([29, 31, 24]) / 255, atol=1e-7)
    assert sorted(default.fields) == ["col10", "col6", "col7", "col8", "col9"]
    named = read_cloud(path, fields=TOMATOPGT_TXT_FIELDS)
    assert named.fields["class"].tolist() == [-1, 3] and named.fields["instance"].tolist() == [-1, 1]
    assert named.fields["pal_b"].tolist() == [0, 255]
    dropped = read_cloud(path, fields=["x", "y", "z", "r", "g", "b", "class", None, "_", "", None])
    assert list(dropped.fields) == ["class"]


def test_text_separators_comments_crlf_and_16_bit_colours(tmp_path):
    path = tmp_path / "mixed.csv"
    path.write_bytes(b"# a comment\r\nX;Y;Z;R;G;B\r\n1;2;3;65535;0;0\r\n\r\n# in between\r\n4;5;6;0;32768;0 # trailing\r\n")
    back = read_cloud(path)
    np.testing.assert_array_equal(back.points, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_allclose(back.colors[1], [0, 32768 / 65535, 0], atol=1e-7)
    tabs = tmp_path / "tabs.txt"
    tabs.write_text("1\t2\t3\n4\t5\t6\n")
    assert len(read_cloud(tabs)) == 2


def test_text_nan_and_inf_are_kept(tmp_path):
    path = tmp_path / "holes.xyz"
    path.write_text("1 2 3\nnan nan nan\ninf 0 -inf\n")
    back = read_cloud(path)
    assert len(back) == 3 and back.finite_mask().tolist() == [True, False, False]


# --------------------------------------------------------------- bad input

ALL_SUFFIXES = [".ply", ".pcd", ".xyz", ".txt", ".csv", ".pts", ".las", ".laz"]


@pytest.mark.parametrize("suffix", ALL_SUFFIXES)
def test_empty_file(tmp_path, suffix):
    path = tmp_path / f"empty{suffix}"
    path.write_bytes(b"")
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "the file is empty")


@pytest.mark.parametrize("suffix", ALL_SUFFIXES)
def test_missing_file(tmp_path, suffix):
    path = tmp_path / f"nowhere{suffix}"
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "no such file")


@pytest.mark.parametrize("suffix", ALL_SUFFIXES)
def test_jpeg_renamed(tmp_path, suffix):
    path = tmp_path / f"photo{suffix}"
    path.write_bytes(JPEG_HEAD)
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    what = {".ply": "not a PLY file", ".pcd": "not a PCD file", ".las": "not a LAS/LAZ file", ".laz": "not a LAS/LAZ file"}
    assert_error(excinfo, path, what.get(suffix, "not a text file"), "JPEG")


@pytest.mark.parametrize("suffix", ALL_SUFFIXES)
def test_random_bytes(tmp_path, suffix):
    path = tmp_path / f"noise{suffix}"
    path.write_bytes(np.random.default_rng(7).integers(0, 256, 4096).astype(np.uint8).tobytes())
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    what = {".ply": "not a PLY file", ".pcd": "not a PCD file", ".las": "no 'LASF' signature", ".laz": "no 'LASF' signature"}
    assert_error(excinfo, path, what.get(suffix, "not a text file"))


def test_unknown_extension_on_read_and_write(tmp_path):
    path = tmp_path / "cloud.e57"
    path.write_bytes(b"whatever")
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "unknown point-cloud format '.e57'", ".pcd", ".laz")
    with pytest.raises(CloudFormatError) as excinfo:
        write_cloud(path, make_cloud(3))
    assert_error(excinfo, path, "cannot write format '.e57'")


def test_fields_keyword_is_for_text_only(tmp_path):
    path = write_cloud(tmp_path / "a.ply", make_cloud(3))
    with pytest.raises(ValueError, match="text files"):
        read_cloud(path, fields=["x", "y", "z"])


def test_ply_truncated_binary_says_how_many_vertices(tmp_path):
    path = write_cloud(tmp_path / "cut.ply", make_cloud(100, normals=False, fields=False))  # 15 bytes a vertex
    data = path.read_bytes()
    path.write_bytes(data[:len(data) - 15 * 60 - 7])
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "truncated: expected 100 vertices, file ends after 39")


def test_ply_truncated_ascii(tmp_path):
    path = write_cloud(tmp_path / "cut.ply", make_cloud(100), binary=False)
    lines = path.read_bytes().split(b"\n")
    path.write_bytes(b"\n".join(lines[:-41]) + b"\n")
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "truncated: expected 100 vertices")


def test_ply_header_says_fewer_vertices_than_the_data(tmp_path):
    for binary in (True, False):
        path = write_cloud(tmp_path / f"lie{int(binary)}.ply", make_cloud(100), binary=binary)
        path.write_bytes(path.read_bytes().replace(b"element vertex 100", b"element vertex 60", 1))
        with pytest.raises(CloudFormatError) as excinfo:
            read_cloud(path)
        assert_error(excinfo, path, "header says 60 vertices, data holds 100")


def test_ply_bad_header_and_no_vertices(tmp_path):
    path = tmp_path / "bad.ply"
    path.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty floot x\nend_header\n")
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "bad PLY header")
    path.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n")
    with pytest.raises(EmptyCloudError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "holds no points")


def _xyz_pcd(tmp_path, name, n_header, n_data, **kwargs):
    xyz = np.arange(n_data * 3, dtype=np.float32).reshape(-1, 3)
    return pcd_file(tmp_path / name, ["x", "y", "z"], [4] * 3, "FFF", [1] * 3, xyz.tobytes(), points=n_header, **kwargs)


def test_pcd_truncated_binary(tmp_path):
    path = _xyz_pcd(tmp_path, "cut.pcd", 1000, 412)
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "truncated: header says 1000 points, data holds 412")


def test_pcd_header_says_fewer_points_than_the_data(tmp_path):
    path = _xyz_pcd(tmp_path, "long.pcd", 5, 10)
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "header says 5 points, data holds 10")


def test_pcd_width_height_disagree_with_points(tmp_path):
    path = _xyz_pcd(tmp_path, "wh.pcd", 12, 12, width=10, height=1)
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "WIDTH 10 x HEIGHT 1 = 10 points, but POINTS says 12")


def test_pcd_ascii_row_count_and_non_numeric(tmp_path):
    path = pcd_file(tmp_path / "few.pcd", ["x", "y", "z"], [4] * 3, "FFF", [1] * 3, b"1 2 3\n4 5 6\n", data="ascii", points=3)
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "header says 3 points, data holds 2")
    path = pcd_file(tmp_path / "word.pcd", ["x", "y", "z"], [4] * 3, "FFF", [1] * 3, b"1 2 3\n4 five 6\n", data="ascii", points=2)
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "line 13: 'five' is not a number")
    path = pcd_file(tmp_path / "wide.pcd", ["x", "y", "z"], [4] * 3, "FFF", [1] * 3, b"1 2 3 4\n4 5 6 7\n", data="ascii", points=2)
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "PCD rows have 4 values, the header's fields need 3")


def test_pcd_header_errors(tmp_path):
    cases = {
        "nosize": (b"FIELDS x y z\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n", "no SIZE line"),
        "mismatch": (b"FIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n", "FIELDS names 3 fields but SIZE gives 2"),
        "type": (b"FIELDS x y z\nSIZE 4 4 2\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n", "TYPE F SIZE 2"),
        "nodata": (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\n", "no DATA line"),
        "kind": (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA zip\n", "is not ascii, binary or binary_compressed"),
        "noxyz": (b"FIELDS a b c\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n", "PCD has no x, y, z field"),
        "count": (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH one\nPOINTS 1\nDATA ascii\n1 2 3\n", "WIDTH 'one' is not integers"),
        "ply": (b"ply\nformat ascii 1.0\n", "not a PCD file"),
    }
    for name, (content, fragment) in cases.items():
        path = tmp_path / f"{name}.pcd"
        path.write_bytes(content)
        with pytest.raises(CloudFormatError) as excinfo:
            read_cloud(path)
        assert_error(excinfo, path, fragment)


def test_pcd_binary_compressed_errors(tmp_path):
    xyz = np.arange(30, dtype="<f4").reshape(10, 3)
    soa = xyz.T.copy().tobytes()
    packed = lzf_compress(soa)

    def write(name, body, n=10):
        return pcd_file(tmp_path / name, ["x", "y", "z"], [4] * 3, "FFF", [1] * 3, body, data="binary_compressed", points=n)

    cases = [
        (write("short.pcd", struct.pack("<II", len(packed), len(soa)) + packed[:-5]), "truncated: the compressed block is"),
        (write("sizes.pcd", struct.pack("<II", len(packed), len(soa)) + packed, n=20), "header says 20 points, data holds 10"),
        (write("corrupt.pcd", struct.pack("<II", 5, len(soa)) + b"\x00a\x20\x50\x01"), "corrupt binary_compressed data"),
        (write("stub.pcd", b"\x01\x02"), "ends before its 8-byte size header"),
    ]
    for path, fragment in cases:
        with pytest.raises(CloudFormatError) as excinfo:
            read_cloud(path)
        assert_error(excinfo, path, fragment)
    empty = write("empty.pcd", struct.pack("<II", 0, 0), n=0)
    with pytest.raises(EmptyCloudError) as excinfo:
        read_cloud(empty)
    assert_error(excinfo, empty, "holds no points")


def test_text_non_numeric_line(tmp_path):
    path = tmp_path / "word.xyz"
    path.write_text("# header comment\n1 2 3\n4 abc 6\n")
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "line 3: 'abc' is not a number")
    path = tmp_path / "empty_value.csv"
    path.write_text("x,y,z\n1,2,3\n4,,6\n")
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "line 3: an empty value is not a number")


def test_text_two_columns(tmp_path):
    path = tmp_path / "flat.xyz"
    path.write_text("1 2\n3 4\n")
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "rows have 2 columns; need at least x y z")


def test_text_ragged_rows(tmp_path):
    path = tmp_path / "ragged.txt"
    path.write_text("1 2 3\n4 5 6\n\n7 8\n")
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "line 4 has 2 values, the first data line has 3")


def test_text_header_problems(tmp_path):
    cases = {
        "words.csv": ("hello world\n1 2 3\n", "line 1 is neither numbers nor a header naming x, y, z"),
        "short.csv": ("x,y,z,label\n1,2,3\n", "the header names 4 columns, the data rows have 3"),
        "ccshort.txt": ("//X Y Z R G B\n1 2 3\n", "the header names 6 columns, the data rows have 3"),
    }
    for name, (text, fragment) in cases.items():
        path = tmp_path / name
        path.write_text(text)
        with pytest.raises(CloudFormatError) as excinfo:
            read_cloud(path)
        assert_error(excinfo, path, fragment)
    path = tmp_path / "layout.txt"
    path.write_text("1 2 3 4\n")
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path, fields=["x", "y", "z"])
    assert_error(excinfo, path, "fields= names 3 columns, the data rows have 4")
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path, fields=["a", "y", "z", "w"])
    assert_error(excinfo, path, "no x column")


def test_text_point_count_lies(tmp_path):
    path = tmp_path / "count.pts"
    path.write_text("10\n" + "1 2 3\n" * 9)
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "truncated: header says 10 points, data holds 9")
    path.write_text("2\n" + "1 2 3\n" * 3)
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "header says 2 points, data holds 3")


def test_text_only_comments_is_empty(tmp_path):
    path = tmp_path / "nothing.xyz"
    path.write_text("# nothing here\n\n// x y z\n")
    with pytest.raises(EmptyCloudError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "holds no points")


def test_las_truncated_and_count_lies(tmp_path):
    path = write_cloud(tmp_path / "cut.las", make_cloud(100))
    las = laspy.read(str(path))
    record = las.header.point_format.size
    data = path.read_bytes()
    path.write_bytes(data[:len(data) - record * 58 - 3])
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "truncated: header says 100 points, data holds 41")
    # LAS 1.4 keeps the count twice: a 32-bit legacy one at byte 107 and a 64-bit one at byte 247
    lie = bytearray(data)
    lie[107:111] = struct.pack("<I", 150)
    lie[247:255] = struct.pack("<Q", 150)
    path.write_bytes(bytes(lie))
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "truncated: header says 150 points, data holds 100")


def test_las_unknown_version_and_point_format(tmp_path):
    data = bytearray(write_cloud(tmp_path / "ok.las", make_cloud(10)).read_bytes())
    for name, offset, value, fragment in (("version.las", 24, 9, "unsupported LAS version 9.4"),
                                          ("format.las", 104, 42, "unknown LAS point format 42")):
        bad = bytearray(data)
        bad[offset] = value
        path = tmp_path / name
        path.write_bytes(bytes(bad))
        with pytest.raises(CloudFormatError) as excinfo:
            read_cloud(path)
        assert_error(excinfo, path, fragment)


def test_laz_truncated(tmp_path):
    path = write_cloud(tmp_path / "cut.laz", make_cloud(2000))
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "truncated or corrupt LAZ data")
    path.write_bytes(data[:100])
    with pytest.raises(CloudFormatError) as excinfo:
        read_cloud(path)
    assert_error(excinfo, path, "shorter than a LAS header")


# ---------------------------------------------------------------- real data


def _dataset(name: str):
    folder = data_dir() / name
    if not folder.is_dir():
        pytest.skip(f"data set {name!r} not found under {data_dir()} (set PHENOMVS_DATA_DIR)")
    return folder


@pytest.mark.realdata
def test_real_tomato_organ_pcds_all_load_in_metres():
    folder = _dataset("tomato_organ_clouds")
    files = sorted(folder.glob("*/*.pcd"))
    assert len(files) >= 41, "SOURCE.md: 41 PCDs in 20230501_p7 alone"
    for path in files:
        cloud = read_cloud(path)
        assert cloud.finite_mask().all(), path
        assert cloud.colors is not None and set(cloud.fields) <= {"alpha"}, path
        # the greenhouse map frame, metres (a few metres of row, not millimetres)
        assert np.all(cloud.points.min(axis=0) > [30, 16, 0]) and np.all(cloud.points.max(axis=0) < [33, 27, 2.2]), path
        assert np.ptp(cloud.points, axis=0).max() < 1.6, path
        theirs = o3d.io.read_point_cloud(str(path))  # open3d as an independent reader
        np.testing.assert_allclose(np.asarray(theirs.points), cloud.points, rtol=0, atol=4e-6)  # open3d parses ASCII as doubles
        np.testing.assert_allclose(np.asarray(theirs.colors), cloud.colors, atol=1e-6)


@pytest.mark.realdata
def test_real_tomato_plant_clouds_match_source_md():
    folder = _dataset("tomato_organ_clouds")
    plants = {}
    for path in sorted(folder.glob("*/*_plant_*_pc.pcd")):
        if re.fullmatch(r"\d+_plant_\d+_pc\.pcd", path.name):
            plants.setdefault(path.parent.name, []).append(read_cloud(path))
    assert {k: len(v) for k, v in plants.items()} == {"instances_and_traits_20230501_p7": 7, "instances_and_traits_20230628_p6": 9}
    for cloud in plants["instances_and_traits_20230501_p7"]:  # the date SOURCE.md verified
        assert 400 <= len(cloud) <= 5600
        assert 0.95 <= cloud.points[:, 2].max() <= 1.35  # plant top ~1.0-1.35 m above the floor
    for cloud in plants["instances_and_traits_20230628_p6"]:  # later and taller than SOURCE.md says: 371-11 757 pts, tops 1.8-2.1 m
        assert 300 <= len(cloud) <= 12000
        assert 0.6 <= np.ptp(cloud.points[:, 2]) <= 1.6 and cloud.points[:, 2].max() <= 2.2


@pytest.mark.realdata
@pytest.mark.parametrize(("date", "count", "classes"), [
    ("05082025", 28961, {-1: 1242, 0: 1184, 2: 797, 3: 21213, 7: 4004, 9: 521}),
    ("05152025", 48447, {-1: 60, 0: 308, 2: 614, 3: 36944, 6: 1381, 7: 7611, 9: 1529}),
])
def test_real_tomatopgt_ply_and_annotated_txt(date, count, classes):
    folder = _dataset("tomatopgt")
    ply_path = folder / "Data_cSeg_Raw" / f"BFS_R_{date}.ply"
    txt_path = folder / "Data_cGraph_Annotated" / f"BFS_{date}_annotated_ext.txt"
    for path in (ply_path, txt_path):
        if not path.is_file():
            pytest.skip(f"{path} not found")
    ply = read_cloud(ply_path)
    assert len(ply) == count
    assert list(ply.fields) == ["class"] and ply.normals is not None and ply.colors is not None
    assert np.ptp(ply.points, axis=0).max() < 0.03  # a ~2.5 cm seedling

    default = read_cloud(txt_path)
    assert len(default) == count
    assert sorted(default.fields) == ["col10", "col6", "col7", "col8", "col9"]
    txt = read_cloud(txt_path, fields=TOMATOPGT_TXT_FIELDS)
    assert sorted(txt.fields) == ["class", "instance", "pal_b", "pal_g", "pal_r"]
    labels, counts = np.unique(txt.fields["class"], return_counts=True)
    assert dict(zip(labels.tolist(), counts.tolist())) == classes
    assert set(np.unique(txt.fields["instance"]).tolist()) == {-1, 0, 1}
    # the same points in the same order: 5 decimals in the text
    np.testing.assert_allclose(txt.points, ply.points, rtol=0, atol=6e-6)
    np.testing.assert_array_equal(txt.colors, ply.colors)
