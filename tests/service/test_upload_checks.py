"""The content checks of phenomvs.store.uploads on their own (no database, no HTTP)."""

from __future__ import annotations

import pytest
from corpus import corrupt_png, jpeg, png, png_claiming, truncated_jpeg, zip_bomb, zip_of, zip_with_symlink

from phenomvs.store.uploads import (
    UnsupportedMedia,
    UploadRejected,
    UploadTooLarge,
    ZipLimits,
    check_image,
    extract_zip,
    safe_name,
)


def _write(tmp_path, name, data):
    path = tmp_path / name
    path.write_bytes(data)
    return path


def test_good_images_pass_with_their_size(tmp_path):
    info = check_image(_write(tmp_path, "a", jpeg(64, 48)), "a.jpg", 10_000)
    assert (info.format, info.width, info.height, info.media_type) == ("JPEG", 64, 48, "image/jpeg")
    assert check_image(_write(tmp_path, "b", png(40, 30)), "b.png", 10_000).format == "PNG"


@pytest.mark.parametrize("data, code", [
    (truncated_jpeg(), "corrupt_image"),
    (corrupt_png(), "corrupt_image"),
    (png_claiming(100_000, 100_000), "image_too_large"),
    (png_claiming(2000, 2000), "image_too_large"),  # under Pillow's own limit, over ours
])
def test_bad_images_are_refused_with_the_rule_they_break(tmp_path, data, code):
    with pytest.raises(UploadRejected) as caught:
        check_image(_write(tmp_path, "x", data), "x.png", 1_000_000)
    assert caught.value.code == code
    assert "x.png" in str(caught.value)


def test_content_not_name_decides(tmp_path):
    with pytest.raises(UnsupportedMedia, match="PDF"):
        check_image(_write(tmp_path, "fake.jpg", b"%PDF-1.7 not an image"), "fake.jpg", 10_000)
    # A PNG named .jpg is a PNG.
    assert check_image(_write(tmp_path, "really-png.jpg", png()), "really-png.jpg", 10_000).format == "PNG"


@pytest.mark.parametrize("name", ["../etc/passwd", "a/../../b.jpg", "/abs/a.jpg", "C:\\x\\a.jpg", "a\x00b.jpg"])
def test_unsafe_names_are_refused(name):
    with pytest.raises(UploadRejected) as caught:
        safe_name(name)
    assert caught.value.code == "unsafe_path"


def test_safe_names_keep_folders_and_lose_odd_characters():
    assert safe_name("upper\\img 01.jpg") == "upper/img 01.jpg"
    assert safe_name("./upper/.hidden.jpg") == "upper/_hidden.jpg"
    assert safe_name("lower/é;rm -rf.jpg") == "lower/é_rm -rf.jpg"


LIMITS = ZipLimits(max_entries=5, max_total_bytes=2 << 20, max_ratio=50)


def test_a_good_zip_extracts_and_skips_archiver_junk(tmp_path):
    data = zip_of([("upper/a.jpg", jpeg()), ("lower/b.jpg", jpeg()), ("__MACOSX/upper/._a.jpg", b"junk"),
                   (".DS_Store", b"junk")])
    files = extract_zip(_write(tmp_path, "z.zip", data), tmp_path / "out", LIMITS)
    assert sorted(f.name for f in files) == ["lower/b.jpg", "upper/a.jpg"]
    assert all(f.path.read_bytes()[:3] == b"\xff\xd8\xff" for f in files)


@pytest.mark.parametrize("data, code", [
    (zip_of([("../evil.jpg", jpeg())]), "unsafe_path"),
    (zip_of([("/abs/evil.jpg", jpeg())]), "unsafe_path"),
    (zip_with_symlink(), "zip_link"),
    (zip_bomb(), "zip_bomb"),
    (zip_of([(f"a{i}.jpg", jpeg()) for i in range(6)]), "zip_too_many_entries"),
    (zip_of([("inner.zip", zip_of([("a.jpg", jpeg())]))], compression=0), "zip_nested"),
    (b"PK\x03\x04 not really a zip", "corrupt_zip"),
])
def test_unsafe_zips_are_refused_and_nothing_escapes(tmp_path, data, code):
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(UploadRejected) as caught:
        extract_zip(_write(tmp_path, "z.zip", data), out, LIMITS)
    assert caught.value.code == code
    assert not (tmp_path / "evil.jpg").exists()
    assert not any(p.is_symlink() for p in out.rglob("*"))


def test_total_uncompressed_size_is_capped(tmp_path):
    data = zip_of([(f"a{i}.bin", bytes(range(256)) * 4096) for i in range(3)])  # 3 MiB, ratio ~ 100× less
    with pytest.raises(UploadTooLarge):
        extract_zip(_write(tmp_path, "z.zip", data), tmp_path / "out", ZipLimits(5, 2 << 20, 1000))
