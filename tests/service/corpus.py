"""Small good and hostile upload files, generated in memory (nothing binary is committed)."""

from __future__ import annotations

import io
import stat
import struct
import zipfile
import zlib

from PIL import Image


def jpeg(width: int = 64, height: int = 48, color=(30, 160, 40)) -> bytes:
    buffer = io.BytesIO()
    image = Image.new("RGB", (width, height), color)
    # Some texture, so the entropy-coded data is long enough to cut meaningfully.
    for x in range(0, width, 4):
        image.putpixel((x, x % height), (255, 255, 255))
    image.save(buffer, "JPEG", quality=90)
    return buffer.getvalue()


def png(width: int = 40, height: int = 30) -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (width, height), (200, 50, 50)).save(buffer, "PNG")
    return buffer.getvalue()


def truncated_jpeg() -> bytes:
    data = jpeg(256, 192)
    return data[: len(data) // 2]


def corrupt_png() -> bytes:
    """A PNG whose image data has one byte flipped: the header is fine, the CRC is not."""
    data = bytearray(png())
    at = data.index(b"IDAT") + 8
    data[at] ^= 0xFF
    return bytes(data)


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)


def png_claiming(width: int, height: int) -> bytes:
    """A valid PNG header (IHDR with a correct CRC) that claims width × height pixels, with a tiny body."""
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(b"\x00" * 64))
            + _chunk(b"IEND", b""))


def zip_of(entries: list[tuple[str, bytes]], *, compression=zipfile.ZIP_DEFLATED) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression) as archive:
        for name, data in entries:
            archive.writestr(zipfile.ZipInfo(name, date_time=(2026, 5, 1, 9, 0, 0)), data,
                             compress_type=compression)
    return buffer.getvalue()


def zip_with_symlink(target: str = "/etc/passwd") -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("upper/a.jpg", jpeg())
        link = zipfile.ZipInfo("upper/b.jpg")
        link.create_system = 3  # Unix, so the mode in external_attr counts
        link.external_attr = (stat.S_IFLNK | 0o777) << 16
        archive.writestr(link, target)
    return buffer.getvalue()


def zip_bomb(uncompressed: int = 1 << 20) -> bytes:
    """One entry of zeros: about 1000× smaller compressed."""
    return zip_of([("upper/a.jpg", b"\x00" * uncompressed)])


def ply_ascii(points: list[tuple[float, float, float]], claimed: int | None = None) -> bytes:
    n = len(points) if claimed is None else claimed
    header = f"ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    return (header + "".join(f"{x} {y} {z}\n" for x, y, z in points)).encode()
