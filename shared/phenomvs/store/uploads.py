"""Checks of uploaded files by their content: images, zip archives of images, point clouds.

Nothing here trusts a file name or a declared header: an image is what its magic bytes and a full
decode say, a zip entry is extracted only while its bytes stay within the caps, a point cloud is read
and must hold finite points. Every refusal raises an :class:`UploadRejected` whose message names the
file and says what is wrong, and whose ``code`` says which rule it broke (the API's error code).
"""

from __future__ import annotations

import re
import stat
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from PIL import Image

from phenomvs.errors import PhenoMVSError

#: Image formats a photo upload may hold: magic bytes → Pillow format name.
IMAGE_MAGIC = ((b"\xff\xd8\xff", "JPEG"), (b"\x89PNG\r\n\x1a\n", "PNG"), (b"II*\x00", "TIFF"), (b"MM\x00*", "TIFF"))
ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a local file header, or the end record of an empty archive
MEDIA_TYPES = {"JPEG": "image/jpeg", "PNG": "image/png", "TIFF": "image/tiff"}
#: Files that archivers add beside the photos; skipped, not refused.
ARCHIVE_JUNK = re.compile(r"(^|/)(__MACOSX/|\._[^/]*$|\.DS_Store$|Thumbs\.db$|desktop\.ini$)", re.IGNORECASE)
_UNSAFE_CHARS = re.compile(r"[^\w.\- ]", re.UNICODE)


class UploadRejected(PhenoMVSError):
    """An upload that breaks a rule; ``code`` names the rule."""

    code = "invalid_upload"

    def __init__(self, message: str, code: str | None = None) -> None:
        super().__init__(message)
        if code:
            self.code = code


class UploadTooLarge(UploadRejected):
    """Over a byte cap (request body, file, total uncompressed size)."""

    code = "too_large"


class UnsupportedMedia(UploadRejected):
    """Not a kind of file this upload takes (e.g. a PDF among the photos)."""

    code = "unsupported_media_type"


@dataclass(frozen=True)
class ImageInfo:
    format: str  # Pillow's name: JPEG, PNG, TIFF
    width: int
    height: int

    @property
    def media_type(self) -> str:
        return MEDIA_TYPES[self.format]


@dataclass(frozen=True)
class ZipLimits:
    max_entries: int = 5000
    max_total_bytes: int = 4 << 30  # uncompressed, all entries together
    max_ratio: int = 200  # uncompressed / compressed size of one entry


@dataclass(frozen=True)
class ExtractedFile:
    name: str  # the entry's safe relative POSIX path inside the archive
    path: Path  # where it was written


def head(path: Path, n: int = 16) -> bytes:
    with open(path, "rb") as handle:
        return handle.read(n)


def image_format(first_bytes: bytes) -> str | None:
    """The image format the magic bytes say (JPEG, PNG, TIFF), else None."""
    for magic, name in IMAGE_MAGIC:
        if first_bytes.startswith(magic):
            return name
    return None


def is_zip(first_bytes: bytes) -> bool:
    return first_bytes.startswith(ZIP_MAGIC)


def describe(first_bytes: bytes) -> str:
    """A few words on what a file looks like, for messages: 'a PDF document', 'empty', 'unknown content'."""
    if not first_bytes:
        return "an empty file"
    kinds = ((b"%PDF", "a PDF document"), (b"PK\x03\x04", "a ZIP archive"), (b"\x1f\x8b", "a gzip file"),
             (b"GIF8", "a GIF image"), (b"RIFF", "a RIFF (WebP/AVI) file"), (b"ply", "a PLY point cloud"),
             (b"LASF", "a LAS point cloud"), (b"BM", "a BMP image"))
    for magic, what in kinds:
        if first_bytes.startswith(magic):
            return what
    return "unknown content"


def check_image(path: Path, name: str, max_pixels: int) -> ImageInfo:
    """Check that ``path`` is a whole JPEG/PNG/TIFF of at most ``max_pixels`` pixels.

    The order matters for safety: magic bytes first, then the header's size (Pillow reads only the
    header on open) against ``max_pixels`` BEFORE any pixel is decoded, so a 100k × 100k PNG costs
    nothing; then ``verify()`` (chunk CRCs) and a full decode, which finds a truncated or corrupt file.
    ``name`` is the file's name in messages.
    """
    first = head(path)
    fmt = image_format(first)
    if fmt is None:
        raise UnsupportedMedia(f"{name}: not a JPEG, PNG or TIFF image (it is {describe(first)})")
    try:
        with warnings.catch_warnings():
            # Pillow's own decompression-bomb limit is a global; ours is the setting, checked just below.
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(path) as image:
                width, height = image.size
    except Image.DecompressionBombError:
        raise UploadRejected(f"{name}: the image header claims more pixels than allowed "
                             f"({max_pixels} at most)", "image_too_large") from None
    except Exception as exc:  # noqa: BLE001 - Pillow raises many kinds for a bad header
        raise UploadRejected(f"{name}: not a readable {fmt} image ({_one_line(exc, path, name)})",
                             "corrupt_image") from None
    if width <= 0 or height <= 0:
        raise UploadRejected(f"{name}: the image has no pixels ({width} × {height})", "corrupt_image")
    if width * height > max_pixels:
        raise UploadRejected(f"{name}: {width} × {height} = {width * height} pixels, more than the limit of "
                             f"{max_pixels}", "image_too_large")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(path) as image:
                image.verify()
            with Image.open(path) as image:
                if fmt == "JPEG":
                    # Decoding at 1/8 scale still reads every entropy-coded byte, so truncation shows,
                    # at a fraction of the cost of a full-size decode.
                    image.draft("RGB", (max(1, width // 8), max(1, height // 8)))
                image.load()
    except Exception as exc:  # noqa: BLE001 - truncated, bad CRC, bad Huffman table ...
        raise UploadRejected(f"{name}: the {fmt} image is corrupt or truncated ({_one_line(exc, path, name)})",
                             "corrupt_image") from None
    return ImageInfo(fmt, width, height)


def safe_name(name: str) -> str:
    """A safe relative POSIX path for a client-given name, or UploadRejected.

    Refuses absolute paths (``/x``, ``C:\\x``), ``..`` parts and control characters; backslashes count
    as separators (zips made on Windows); other characters outside letters, digits, ``. _ - space``
    become ``_``.
    """
    text = name.replace("\\", "/")
    if any(ord(c) < 32 or ord(c) == 127 for c in text):
        raise UploadRejected(f"{name!r}: control characters in the file name", "unsafe_path")
    if text.startswith("/") or re.match(r"^[A-Za-z]:", text):
        raise UploadRejected(f"{name!r}: absolute paths are not allowed", "unsafe_path")
    parts = [p for p in PurePosixPath(text).parts if p not in ("", ".")]
    if ".." in parts:
        raise UploadRejected(f"{name!r}: '..' in a path is not allowed", "unsafe_path")
    if not parts:
        raise UploadRejected(f"{name!r}: an empty file name", "unsafe_path")
    cleaned = [_UNSAFE_CHARS.sub("_", p).strip() or "_" for p in parts]
    if any(p.startswith(".") for p in cleaned):
        cleaned = [p if not p.startswith(".") else "_" + p[1:] for p in cleaned]
    result = "/".join(cleaned)
    if len(result) > 240:
        raise UploadRejected(f"{name[:60]!r}...: file name longer than 240 characters", "unsafe_path")
    return result


def _entry_kind(info: zipfile.ZipInfo) -> str:
    mode = info.external_attr >> 16
    if info.is_dir():
        return "dir"
    if mode and stat.S_ISLNK(mode):
        return "symlink"
    if mode and not stat.S_ISREG(mode) and stat.S_IFMT(mode):
        return "special"
    return "file"


def extract_zip(source: Path, dest: Path, limits: ZipLimits, *, archive_name: str = "archive.zip",
                skipped: list[str] | None = None) -> list[ExtractedFile]:
    """Extract the regular files of the zip ``source`` under ``dest``, refusing anything unsafe.

    Refused: a path with ``..`` or an absolute one; symlinks and other special entries (Unix mode in
    ``external_attr``); encrypted entries; a zip inside the zip; more than ``max_entries`` files; more
    than ``max_total_bytes`` uncompressed (declared, and again counted while extracting, so a lying
    header stops at the cap); an entry whose uncompressed/compressed ratio exceeds ``max_ratio``.
    Archiver junk (``__MACOSX/``, ``._*``, ``.DS_Store``) is skipped (its names appended to ``skipped``).
    Partial output is the caller's to delete (it extracts into a staging folder).
    """
    try:
        archive = zipfile.ZipFile(source)
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise UploadRejected(f"{archive_name}: not a readable zip archive ({_one_line(exc, source, archive_name)})",
                             "corrupt_zip") from None
    with archive:
        entries = []
        declared_total = 0
        seen: set[str] = set()
        for info in archive.infolist():
            kind = _entry_kind(info)
            if kind == "dir":
                continue
            if ARCHIVE_JUNK.search(info.filename.replace("\\", "/")):
                if skipped is not None:
                    skipped.append(f"{archive_name}:{info.filename}")
                continue
            where = f"{archive_name}: entry {info.filename!r}"
            if kind == "symlink":
                raise UploadRejected(f"{where} is a symbolic link; links are not allowed", "zip_link")
            if kind == "special":
                raise UploadRejected(f"{where} is not a regular file", "zip_link")
            if info.flag_bits & 0x1:
                raise UploadRejected(f"{where} is encrypted", "zip_encrypted")
            try:
                name = safe_name(info.filename)
            except UploadRejected as exc:
                raise UploadRejected(f"{archive_name}: {exc}", exc.code) from None
            if name.lower() in seen:
                raise UploadRejected(f"{where} appears twice", "duplicate_name")
            seen.add(name.lower())
            entries.append((info, name))
            if len(entries) > limits.max_entries:
                raise UploadRejected(f"{archive_name}: more than {limits.max_entries} files", "zip_too_many_entries")
            declared_total += info.file_size
            if declared_total > limits.max_total_bytes:
                raise UploadTooLarge(f"{archive_name}: more than {limits.max_total_bytes} bytes uncompressed")
            if info.file_size > limits.max_ratio * max(info.compress_size, 1):
                raise UploadRejected(f"{where} expands {info.file_size / max(info.compress_size, 1):.0f}× "
                                     f"(at most {limits.max_ratio}× allowed): a zip bomb?", "zip_bomb")
        out: list[ExtractedFile] = []
        written_total = 0
        for info, name in entries:
            target = dest.joinpath(*PurePosixPath(name).parts)
            target.parent.mkdir(parents=True, exist_ok=True)
            written = 0
            # Caps counted on the bytes actually produced: a header that lies about sizes stops here.
            cap = min(info.file_size, limits.max_ratio * max(info.compress_size, 1))
            try:
                with archive.open(info) as stream, open(target, "wb") as handle:
                    first = True
                    while chunk := stream.read(1 << 20):
                        if first and is_zip(chunk):
                            raise UploadRejected(f"{archive_name}: entry {info.filename!r} is itself a zip; "
                                                 f"nested archives are not accepted", "zip_nested")
                        first = False
                        written += len(chunk)
                        written_total += len(chunk)
                        if written > cap:
                            raise UploadRejected(f"{archive_name}: entry {info.filename!r} holds more than its "
                                                 f"header declares", "zip_bomb")
                        if written_total > limits.max_total_bytes:
                            raise UploadTooLarge(f"{archive_name}: more than {limits.max_total_bytes} bytes "
                                                 f"uncompressed")
                        handle.write(chunk)
            except UploadRejected:
                raise
            except (zipfile.BadZipFile, OSError, EOFError, ValueError, NotImplementedError) as exc:
                # zipfile's own checks: a bad CRC, a size that does not match, an unknown compression method.
                raise UploadRejected(f"{archive_name}: entry {info.filename!r} cannot be extracted "
                                     f"({_one_line(exc, target, name)})", "corrupt_zip") from None
            out.append(ExtractedFile(name, target))
        return out


@dataclass(frozen=True)
class CloudInfo:
    format: str  # the file suffix without the dot: ply, pcd, las, laz, xyz, txt, csv, pts
    points: int
    finite_points: int


def check_cloud(path: Path, name: str) -> CloudInfo:
    """Check an uploaded point cloud by reading it: the header must match the data, some point must be finite.

    ``path`` must carry the suffix that names the format (``.ply``, ``.pcd``, ``.las`` ...): the
    readers of :mod:`phenomvs.cloud.io` check each header against the bytes that follow (a header
    that claims more points than the file holds is refused) and name the content when it is not the
    format its name says.
    """
    import numpy as np

    from phenomvs.cloud.io import read_cloud

    first = head(path)
    if image_format(first) or is_zip(first):
        raise UnsupportedMedia(f"{name}: not a point cloud (it is {describe(first) if is_zip(first) else 'an image'})")
    try:
        cloud = read_cloud(path)
    except PhenoMVSError as exc:
        message = str(exc).replace(str(path), name)
        raise UploadRejected(message, "invalid_cloud") from None
    finite = int(np.count_nonzero(np.isfinite(cloud.points).all(axis=1)))
    if finite == 0:
        raise UploadRejected(f"{name}: none of its {len(cloud)} points has finite coordinates (all NaN or "
                             f"infinite)", "invalid_cloud")
    return CloudInfo(path.suffix.lower().lstrip("."), len(cloud), finite)


def _one_line(exc: BaseException, path: Path | None = None, name: str = "") -> str:
    """The exception's text on one line of at most 160 characters; the server-side ``path`` (Pillow and
    zipfile put it in some messages) is replaced by the client's ``name`` first, so no message leaks it."""
    text = str(exc)
    if path is not None:
        text = text.replace(str(path), name)
    text = " ".join(text.split()) or type(exc).__name__
    return text if len(text) <= 160 else text[:157] + "..."
