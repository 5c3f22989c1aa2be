"""Real photos: the 11 Sceaux castle photos (openMVG's sample) all register, also as two cameras."""

import shutil

import pytest
from PIL import Image

from phenomvs.reconstruct import ReconstructOptions, reconstruct
from phenomvs.settings import data_dir

SCEAUX = data_dir() / "sceaux_castle" / "images"

pytestmark = [
    pytest.mark.realdata,
    pytest.mark.slow,
    pytest.mark.skipif(not SCEAUX.is_dir(), reason=f"real data set absent: {SCEAUX} (see ../shared/data)"),
]

QUICK = dict(working_size=800, dense="none")


def test_sceaux_all_photos_register(tmp_path):
    seen = []
    result = reconstruct(SCEAUX, tmp_path / "out", ReconstructOptions(**QUICK),
                         progress=lambda stage, fraction: seen.append((stage, fraction)))
    fractions = [f for _, f in seen]
    assert fractions == sorted(fractions) and fractions[-1] == pytest.approx(1.0)
    assert [s for s, _ in seen if s == "mapping"]
    summary = result.report["summary"]
    assert summary["photos_used"] == 11 and summary["registered"] == 11
    assert summary["mean_reprojection_error_px"] < 1.0
    assert summary["sparse_points"] > 1000
    assert summary["metric"] is False and summary["scale_source"] == "none"  # no markers: said so
    assert any("not metric" in note for note in summary["notes"])
    assert result.cameras_path.exists() and (result.sparse_dir / "images.bin").exists()
    assert result.cloud_path.exists()
    for stage in ("features", "matching", "mapping"):
        cost = result.report["stages"][stage]["cost"]
        assert cost["seconds"] > 0 and cost["peak_rss_mb"] > 0


def test_mixed_cameras_and_a_corrupt_photo(tmp_path):
    """Four photos from 'another camera' (another size), one corrupt file: rejected, the rest registers."""
    photos = tmp_path / "photos"
    photos.mkdir()
    for k, path in enumerate(sorted(SCEAUX.glob("*.JPG"))):
        if k % 3 == 0:
            with Image.open(path) as im:
                im.resize((1200, 900)).save(photos / path.name, quality=92)  # no EXIF: default focal prior
        else:
            shutil.copyfile(path, photos / path.name)
    (photos / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a JPEG")
    result = reconstruct(photos, tmp_path / "out", ReconstructOptions(**QUICK))
    summary = result.report["summary"]
    assert [r["reason"].split(":")[0] for r in summary["rejected"]] == ["unreadable"]
    assert result.report["stages"]["features"]["stats"]["cameras"] == 2
    assert summary["registered"] == 11
