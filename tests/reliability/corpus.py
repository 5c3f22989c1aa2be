"""The hostile-upload corpus, generated in memory (nothing binary is committed): :func:`hostile_corpus`.

Each :class:`Hostile` is one request a careless or malicious client could send: where it goes (``photos``,
``cloud``, ``readings`` or ``projects``), the body, and what the service must answer (a 4xx status and a
word its one-line message must contain, so the message says what is wrong). Sizes are small: the tests run
the app with small caps (a 4 MiB body, 2 Mpx images, 12 zip entries, a ratio of 50).

Run as a script to write the corpus to a folder for manual probing: ``cd tests && python -m reliability.corpus DIR``.
"""

from __future__ import annotations

import io
import json
import math
import stat
import struct
import sys
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from PIL import Image

#: The caps the hostile tests run the app with (ServiceSettings fields).
CAPS = {"max_upload_bytes": 4 << 20, "max_image_pixels": 2_000_000, "max_images": 40, "max_zip_entries": 12,
        "max_zip_ratio": 50}


@dataclass(frozen=True)
class Hostile:
    """One hostile request: ``target`` route, multipart ``files`` or a raw ``content`` body, the expected answer."""

    name: str
    target: str  # photos | cloud | readings | projects
    status: int
    words: str  # must appear (case-insensitive) in the error message
    files: list[tuple[str, tuple[str, bytes]]] | None = None
    content: bytes | None = None
    content_type: str | None = None
    params: dict[str, str] = field(default_factory=dict)


# ----------------------------------------------------------------- good pieces


def jpeg(width: int = 64, height: int = 48) -> bytes:
    image = Image.new("RGB", (width, height), (30, 160, 40))
    for x in range(0, width, 3):
        image.putpixel((x, (7 * x) % height), (255, 255, 255))  # texture, so the entropy-coded part is long
    buffer = io.BytesIO()
    image.save(buffer, "JPEG", quality=90)
    return buffer.getvalue()


def png(width: int = 40, height: int = 30) -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (width, height), (200, 50, 50)).save(buffer, "PNG")
    return buffer.getvalue()


def tiff(width: int = 40, height: int = 30) -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (width, height), (20, 50, 200)).save(buffer, "TIFF")
    return buffer.getvalue()


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)


def zip_of(entries: list[tuple[str, bytes]], compression: int = zipfile.ZIP_DEFLATED) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression) as archive:
        for name, data in entries:
            archive.writestr(zipfile.ZipInfo(name, date_time=(2026, 5, 1, 9, 0, 0)), data, compress_type=compression)
    return buffer.getvalue()


# ----------------------------------------------------------------- hostile images


def png_claiming(width: int, height: int) -> bytes:
    """A PNG with a valid IHDR (correct CRC) claiming ``width × height`` pixels and a tiny body."""
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(b"\0" * 64)) + _chunk(
        b"IEND", b"")


def jpeg_claiming(width: int, height: int) -> bytes:
    """A real JPEG whose SOF0 frame header is patched to claim ``width × height`` (at most 65535 each)."""
    data = bytearray(jpeg())
    at = data.index(b"\xff\xc0") + 5  # marker, length (2), precision (1), then height and width
    data[at:at + 4] = struct.pack(">HH", height, width)
    return bytes(data)


def tiff_claiming(width: int, height: int) -> bytes:
    """A little-endian TIFF whose first IFD claims ``width × height`` pixels over 8 bytes of strip data."""
    entries = [(256, 4, 1, width), (257, 4, 1, height), (258, 3, 1, 8), (259, 3, 1, 1), (262, 3, 1, 1),
               (273, 4, 1, 8), (277, 3, 1, 1), (278, 4, 1, height), (279, 4, 1, 8)]
    ifd_at = 16
    ifd = struct.pack("<H", len(entries)) + b"".join(struct.pack("<HHII", *e) for e in entries) + b"\0\0\0\0"
    return b"II*\x00" + struct.pack("<I", ifd_at) + b"\x7f" * 8 + ifd


def truncated(data: bytes, fraction: float = 0.5) -> bytes:
    return data[: int(len(data) * fraction)]


def corrupt_png() -> bytes:
    data = bytearray(png())
    data[data.index(b"IDAT") + 8] ^= 0xFF  # the CRC no longer matches
    return bytes(data)


def corrupt_jpeg() -> bytes:
    """A JPEG start-of-image marker followed by noise: the magic bytes are right, nothing else is."""
    return b"\xff\xd8\xff\xe0" + bytes((i * 97 + 13) % 256 for i in range(3000))


def corrupt_tiff() -> bytes:
    """A TIFF header whose first IFD offset points far past the end of the file."""
    return b"II*\x00" + struct.pack("<I", 10_000_000) + b"\0" * 64


# ----------------------------------------------------------------- hostile zips


def zip_bomb_wide(entries: int = 10, size: int = 1 << 20) -> bytes:
    """Many entries, each ``size`` zeros (about 1000:1): a wide bomb."""
    return zip_of([(f"upper/{i:02d}.jpg", b"\0" * size) for i in range(entries)])


def zip_bomb_deep(depth: int = 4) -> bytes:
    """A bomb inside a zip inside a zip ... ``depth`` levels deep (as 42.zip)."""
    data = zip_of([("upper/a.jpg", b"\0" * (1 << 20))])
    for level in range(depth):
        data = zip_of([(f"level{level}.zip", data)])
    return data


def zip_lying_sizes() -> bytes:
    """One entry whose central directory claims 100 bytes uncompressed while it inflates to 1 MiB."""
    data = bytearray(zip_of([("upper/a.jpg", b"\0" * (1 << 20))]))
    central = data.index(b"PK\x01\x02")
    data[central + 24:central + 28] = struct.pack("<I", 100)  # uncompressed size in the central directory
    local = data.index(b"PK\x03\x04")
    data[local + 22:local + 26] = struct.pack("<I", 100)  # and in the local header
    return bytes(data)


def zip_with_symlink(target: str = "/etc/passwd") -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("upper/a.jpg", jpeg())
        link = zipfile.ZipInfo("upper/b.jpg")
        link.create_system = 3  # Unix: the mode in external_attr counts
        link.external_attr = (stat.S_IFLNK | 0o777) << 16
        archive.writestr(link, target)
    return buffer.getvalue()


def multipart_file(filename: bytes, data: bytes) -> bytes:
    """A multipart body written by hand, so the file name reaches the server byte for byte (httpx escapes)."""
    return (b'--b\r\nContent-Disposition: form-data; name="files"; filename="' + filename + b'"\r\n'
            b"Content-Type: image/jpeg\r\n\r\n" + data + b"\r\n--b--\r\n")


def multipart_without_files() -> bytes:
    return b'--b\r\nContent-Disposition: form-data; name="group"\r\n\r\nupper\r\n--b--\r\n'


# ----------------------------------------------------------------- hostile clouds


def ply_ascii(points: list[tuple[float, float, float]], claimed: int | None = None) -> bytes:
    n = len(points) if claimed is None else claimed
    header = (f"ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\n"
              "property float z\nend_header\n")
    return (header + "".join(f"{x} {y} {z}\n" for x, y, z in points)).encode()


def ply_binary(points: int, claimed: int | None = None) -> bytes:
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {claimed or points}\nproperty float x\n"
              "property float y\nproperty float z\nend_header\n").encode()
    body = b"".join(struct.pack("<fff", 0.01 * i, 0.02 * i, 0.03 * i) for i in range(points))
    return header + body


GOOD_POINTS = [(0.0, 0.0, 0.0), (0.1, 0.0, 0.2), (0.0, 0.1, 0.4), (0.05, 0.05, 0.3)]


# ----------------------------------------------------------------- hostile tables and JSON


def readings_csv(rows: list[tuple[str, str, str, str, str, str]]) -> bytes:
    lines = ["sensor,timestamp,x,y,variable,value,unit"] + [",".join(("s1", *row)) for row in rows]
    return ("\n".join(lines) + "\n").encode()


def nested_json(depth: int) -> bytes:
    return b'{"name": ' + b"[" * depth + b"]" * depth + b"}"


def hostile_corpus() -> list[Hostile]:
    """At least 30 hostile requests, each with the answer the service must give."""
    big = CAPS["max_upload_bytes"]

    def photos(name: str, status: int, words: str, files: list[tuple[str, bytes]]) -> Hostile:
        return Hostile(name, "photos", status, words, files=[("files", f) for f in files])

    def cloud(name: str, status: int, words: str, filename: str, data: bytes) -> Hostile:
        return Hostile(name, "cloud", status, words, files=[("file", (filename, data))])

    corpus = [
        # Zips: bombs, traversal, links, nesting, lies, damage.
        photos("zip bomb, one entry", 422, "zip bomb", [("z.zip", zip_of([("upper/a.jpg", b"\0" * (1 << 20))]))]),
        photos("zip bomb, wide", 422, "zip bomb", [("z.zip", zip_bomb_wide())]),
        photos("zip bomb, deep (zip in zip in zip)", 422, "nested", [("z.zip", zip_bomb_deep())]),
        photos("zip whose headers lie about sizes", 422, "a.jpg", [("z.zip", zip_lying_sizes())]),
        photos("zip entry with ..", 422, "..", [("z.zip", zip_of([("../../evil.jpg", jpeg())]))]),
        photos("zip entry with an absolute path", 422, "absolute", [("z.zip", zip_of([("/tmp/evil.jpg", jpeg())]))]),
        photos("zip entry with a Windows drive path", 422, "path",
               [("z.zip", zip_of([("C:\\Windows\\evil.jpg", jpeg())]))]),
        photos("zip entry with backslash ..", 422, "..", [("z.zip", zip_of([("..\\..\\evil.jpg", jpeg())]))]),
        photos("zip with a symlink entry", 422, "link", [("z.zip", zip_with_symlink())]),
        photos("zip inside a zip", 422, "nested",
               [("z.zip", zip_of([("in.zip", zip_of([("a.jpg", jpeg())]))], compression=zipfile.ZIP_STORED))]),
        photos("zip with too many entries", 422, "more than", [("z.zip", zip_of([(f"a{i}.jpg", jpeg())
                                                                                  for i in range(13)]))]),
        photos("zip cut in the middle", 422, "zip", [("z.zip", truncated(zip_of([("a.jpg", jpeg())] * 1), 0.6))]),
        photos("empty zip", 422, "no images", [("z.zip", zip_of([]))]),
        photos("zip of a text file", 415, "notes.txt", [("z.zip", zip_of([("notes.txt", b"hello")]))]),
        # Images: damage, lies about size, wrong kinds.
        photos("truncated JPEG", 422, "a.jpg", [("a.jpg", truncated(jpeg(256, 192)))]),
        photos("corrupt JPEG", 422, "a.jpg", [("a.jpg", corrupt_jpeg())]),
        photos("truncated PNG", 422, "a.png", [("a.png", truncated(png(200, 150), 0.7))]),
        photos("corrupt PNG (bad CRC)", 422, "a.png", [("a.png", corrupt_png())]),
        photos("truncated TIFF", 422, "a.tif", [("a.tif", truncated(tiff(200, 150), 0.5))]),
        photos("corrupt TIFF (IFD past the end)", 422, "a.tif", [("a.tif", corrupt_tiff())]),
        photos("PNG header claiming 100k x 100k", 422, "pixels", [("big.png", png_claiming(100_000, 100_000))]),
        photos("JPEG header claiming 65535 x 65535", 422, "pixels", [("big.jpg", jpeg_claiming(65535, 65535))]),
        photos("TIFF header claiming 100k x 100k", 422, "pixels", [("big.tif", tiff_claiming(100_000, 100_000))]),
        photos("PDF named .jpg", 415, "pdf", [("a.jpg", b"%PDF-1.4\n%hostile\n")]),
        photos("HTML named .png", 415, "a.png", [("a.png", b"<html><script>alert(1)</script></html>")]),
        photos("empty file", 422, "empty", [("a.jpg", b"")]),
        Hostile("0 images (a form with no file)", "photos", 422, "no images", content=multipart_without_files(),
                content_type="multipart/form-data; boundary=b"),
        Hostile("empty raw zip body", "photos", 422, "empty", content=b"", content_type="application/zip",
                params={"filename": "set.zip"}),
        # Names: traversal, unicode, path-like, control characters.
        photos("file name with ..", 422, "..", [("../../etc/cron.d/a.jpg", jpeg())]),
        photos("unicode file name with ..", 422, "..", [("../ünïcödé/фото.jpg", jpeg())]),
        photos("absolute file name", 422, "absolute", [("/etc/passwd.jpg", jpeg())]),
        Hostile("file name with a NUL byte (raw body)", "photos", 422, "control characters", content=jpeg(),
                content_type="image/jpeg", params={"filename": "a\x00.jpg"}),
        Hostile("file name with a NUL byte (multipart header)", "photos", 422, "control characters",
                content=multipart_file('a\x00b.jpg'.encode(), jpeg()), content_type="multipart/form-data; boundary=b"),
        Hostile("file name that is only ..", "photos", 422, "..", content=multipart_file(b"..", jpeg()),
                content_type="multipart/form-data; boundary=b"),
        photos("file name of 1000 characters", 422, "name", [("a" * 1000 + ".jpg", jpeg())]),
        photos("the same name twice", 422, "twice", [("upper/a.jpg", jpeg()), ("upper/a.jpg", jpeg())]),
        photos("a good photo then a bad one", 422, "b.jpg", [("upper/a.jpg", jpeg()),
                                                              ("upper/b.jpg", truncated(jpeg(256, 192)))]),
        photos("body over the cap", 413, "limit", [("a.jpg", jpeg() + b"\0" * (big + 1))]),
        # Point clouds.
        cloud("PLY with a lying header (claims 1000 vertices)", 422, "plant.ply", "plant.ply",
              ply_ascii(GOOD_POINTS, claimed=1000)),
        cloud("PLY header claiming 10^12 vertices", 422, "plant.ply", "plant.ply",
              ply_binary(4, claimed=10**12)),
        cloud("PLY of NaN coordinates", 422, "finite", "plant.ply", ply_ascii([(math.nan,) * 3] * 4)),
        cloud("PLY of infinite coordinates", 422, "finite", "plant.ply", ply_ascii([(math.inf, -math.inf, 0.0)] * 4)),
        cloud("binary PLY cut in the middle", 422, "plant.ply", "plant.ply", truncated(ply_binary(200), 0.6)),
        cloud("PLY without end_header", 422, "plant.ply", "plant.ply", b"ply\nformat ascii 1.0\nelement vertex 1\n"),
        cloud("empty cloud file", 422, "empty", "plant.ply", b""),
        cloud("XYZ of words", 422, "plant.xyz", "plant.xyz", b"one two three\nfour five six\n"),
        cloud("JPEG named .ply", 415, "image", "plant.ply", jpeg()),
        # Environment readings: dates, units; JSON too large or too deep.
        Hostile("readings CSV with bad dates", "readings", 422, "nothing imported",
                content=readings_csv([("2026-13-45T99:00:00Z", "1", "1", "temperature", "21", "°C"),
                                      ("yesterday", "1", "1", "temperature", "21", "°C")]), content_type="text/csv"),
        Hostile("readings CSV with bad units", "readings", 422, "unit",
                content=readings_csv([("2026-05-01T09:00:00Z", "1", "1", "temperature", "21", "furlongs")]),
                content_type="text/csv"),
        Hostile("readings CSV with a value that is not a number", "readings", 422, "nothing imported",
                content=readings_csv([("2026-05-01T09:00:00Z", "1", "1", "temperature", "hot", "°C")]),
                content_type="text/csv"),
        Hostile("readings CSV of binary noise", "readings", 422, "upload",
                content=bytes(range(256)) * 8, content_type="text/csv"),
        Hostile("oversized readings JSON", "readings", 413, "limit",
                content=json.dumps([{"pad": "x" * 1000}] * (big // 1000 + 50)).encode(),
                content_type="application/json"),
        Hostile("deeply nested readings JSON", "readings", 400, "nested", content=b"[" * 100_000 + b"]" * 100_000,
                content_type="application/json"),
        Hostile("oversized project JSON", "projects", 413, "larger than",
                content=json.dumps({"name": "x" * (2 << 20)}).encode(), content_type="application/json"),
        Hostile("deeply nested project JSON", "projects", 400, "nested", content=nested_json(100_000),
                content_type="application/json"),
        Hostile("project JSON that is not JSON", "projects", 400, "not valid json", content=b"{name: 'x'",
                content_type="application/json"),
    ]
    return corpus


def write_corpus(folder: Path) -> list[Path]:
    """Write every body of the corpus under ``folder`` (one file per part), for manual probing."""
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for i, case in enumerate(hostile_corpus()):
        parts = [(name, data) for _, (name, data) in case.files] if case.files else [("body", case.content or b"")]
        for j, (_, data) in enumerate(parts):
            path = folder / f"{i:02d}-{j}-{case.target}.bin"
            path.write_bytes(data)
            written.append(path)
    return written


if __name__ == "__main__":
    target = Path(sys.argv[1] if len(sys.argv) > 1 else "hostile-corpus")
    print(f"{len(write_corpus(target))} files of {len(hostile_corpus())} hostile requests in {target}")
