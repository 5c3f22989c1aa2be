"""Photo intake and the options: what is accepted, what is rejected and why, and clean failures."""

import json

import numpy as np
import pytest
from PIL import Image

from phenomvs.errors import PhenoMVSError
from phenomvs.reconstruct import ReconstructOptions, reconstruct
from phenomvs.reconstruct.intake import intake, list_photos

EXIF_IFD, FOCAL_35MM, ORIENTATION = 0x8769, 0xA405, 0x0112


def textured(seed, size=(320, 240)):
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 255, (size[1] // 8, size[0] // 8, 3), dtype=np.uint8)
    return Image.fromarray(small).resize(size, Image.BICUBIC)


def save(image, path, focal_35mm=None, orientation=None):
    exif = Image.Exif()
    if focal_35mm is not None:
        exif.get_ifd(EXIF_IFD)[FOCAL_35MM] = focal_35mm
    if orientation is not None:
        exif[ORIENTATION] = orientation
    path.parent.mkdir(parents=True, exist_ok=True)
    image.save(path, quality=95, exif=exif)
    return path


def test_rejects_corrupt_blank_duplicate_and_blurred_photos_with_reasons(tmp_path):
    photos = tmp_path / "photos"
    for i in range(6):
        save(textured(i), photos / f"p{i}.jpg", focal_35mm=28)
    (photos / "broken.jpg").write_bytes((photos / "p0.jpg").read_bytes()[:300])  # truncated JPEG
    save(Image.new("RGB", (320, 240), (128, 128, 128)), photos / "blank.jpg")
    (photos / "zcopy.jpg").write_bytes((photos / "p1.jpg").read_bytes())
    from PIL import ImageFilter
    save(textured(2).filter(ImageFilter.GaussianBlur(6)), photos / "blurred.jpg")
    result = intake(photos, tmp_path / "out", working_size=0)
    reasons = {r.source.split("/")[-1]: r.reason for r in result.rejected}
    assert reasons["broken.jpg"].startswith("unreadable")
    assert reasons["blank.jpg"].startswith("blank")
    assert reasons["zcopy.jpg"].startswith("duplicate of")
    assert reasons["blurred.jpg"].startswith("blurred")
    assert sorted(p.name for p in result.photos) == [f"p{i}.jpg" for i in range(6)]
    assert all((result.image_dir / p.name).exists() for p in result.photos)
    saved = json.loads((tmp_path / "out" / "intake.json").read_text())
    assert len(saved["rejected"]) == 4


def test_focal_prior_from_the_35mm_tag_scales_with_the_working_size(tmp_path):
    photos = tmp_path / "photos"
    for i in range(3):
        save(textured(i, (800, 600)), photos / f"p{i}.jpg", focal_35mm=28)
    result = intake(photos, tmp_path / "out", working_size=400)
    photo = result.photos[0]
    assert (photo.width, photo.height) == (400, 300)
    # COLMAP reads the tag on the diagonal (28 / 43.27 x 500 px), the twin on the longer side: 1 % apart.
    assert photo.focal_px == pytest.approx(28 / 35 * 400, rel=0.015)
    assert photo.focal_source in ("exif", "exif_35mm")


def test_exif_orientation_is_applied_to_the_pixels(tmp_path):
    photos = tmp_path / "photos"
    for i in range(2):
        save(textured(i, (320, 240)), photos / f"p{i}.jpg")
    save(textured(9, (320, 240)), photos / "turned.jpg", orientation=6)  # phone held upright
    result = intake(photos, tmp_path / "out")
    turned = next(p for p in result.photos if p.name == "turned.jpg")
    assert (turned.width, turned.height) == (240, 320)
    with Image.open(result.image_dir / "turned.jpg") as im:
        assert im.size == (240, 320)
    assert len({p.camera_key for p in result.photos}) == 2  # another image size: another camera


def test_subfolders_are_groups(tmp_path):
    photos = tmp_path / "photos"
    for ring in ("upper", "lower"):
        for i in range(2):
            save(textured(hash((ring, i)) % 1000), photos / ring / f"{i:03d}.jpg")
    found = list_photos(photos)
    assert sorted({g for g, _ in found}) == ["lower", "upper"]
    result = intake(photos, tmp_path / "out")
    assert {g: [p.name for p in ps] for g, ps in result.groups().items()} == {
        "lower": ["lower/000.jpg", "lower/001.jpg"], "upper": ["upper/000.jpg", "upper/001.jpg"]}


def test_two_photos_fail_with_a_message(tmp_path):
    photos = tmp_path / "photos"
    for i in range(2):
        save(textured(i), photos / f"p{i}.jpg")
    with pytest.raises(PhenoMVSError, match="only 2 usable photo"):
        reconstruct(photos, tmp_path / "out")


def test_blank_photos_fail_with_the_reason(tmp_path):
    photos = tmp_path / "photos"
    for i in range(5):
        save(Image.new("RGB", (320, 240), (40 * i, 40 * i, 40 * i)), photos / f"p{i}.jpg")
    with pytest.raises(PhenoMVSError, match="blank"):
        reconstruct(photos, tmp_path / "out")


def test_not_a_folder_and_empty_folder(tmp_path):
    with pytest.raises(PhenoMVSError, match="not a folder"):
        reconstruct(tmp_path / "missing", tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(PhenoMVSError, match="no photos"):
        reconstruct(tmp_path / "empty", tmp_path / "out")


def test_options_are_checked():
    with pytest.raises(PhenoMVSError, match="matcher"):
        ReconstructOptions(matcher="magic")
    with pytest.raises(PhenoMVSError, match="unknown reconstruction option"):
        ReconstructOptions.from_dict({"workin_size": 800})
    with pytest.raises(PhenoMVSError, match="marker_distance"):
        ReconstructOptions(marker_distance=(3, 3, 0.1))
    options = ReconstructOptions.from_dict({"marker_distance": [1, 2, 0.2], "working_size": 800})
    assert options.marker_distance == (1, 2, 0.2)
    assert ReconstructOptions.from_dict(json.loads(json.dumps(options.as_dict()))) == options
    with pytest.raises(PhenoMVSError, match="feature_size"):
        ReconstructOptions(feature_size=100)
    with pytest.raises(PhenoMVSError, match="fusion_check_images"):
        ReconstructOptions(fusion_check_images=0)
    assert ReconstructOptions(mapper="auto").mapper == "auto"


def test_the_feature_count_follows_the_photo_count_unless_set(tmp_path):
    from phenomvs.reconstruct import features

    dense, sparse, many = features.DENSE_RING_FEATURES, features.SPARSE_RING_FEATURES, features.DENSE_RING_PHOTOS
    assert features.feature_count(30) == features.feature_count(many - 1) == sparse
    assert features.feature_count(many) == features.feature_count(400) == dense < sparse
    assert features.feature_count(400, max_features=8192) == 8192 and features.feature_count(3, max_features=100) == 100
    with pytest.raises(PhenoMVSError, match="max_features"):
        ReconstructOptions(max_features=-1)
    photos = tmp_path / "photos"
    for i in range(3):
        save(textured(i, (640, 480)), photos / f"p{i}.jpg")
    taken = intake(photos, tmp_path / "intake")
    capped = features.extract(taken, tmp_path / "db" / "capped.db", max_features=64)
    chosen = features.extract(taken, tmp_path / "db" / "chosen.db")
    assert capped["max_features"] == 64 and chosen["max_features"] == sparse
    # COLMAP keeps a keypoint's second orientation beside it, so the cap is not exact; but it holds SIFT back
    assert 3 * 50 <= capped["keypoints"] < chosen["keypoints"] / 2, (capped, chosen)


def test_auto_mapper_and_pool_size():
    from phenomvs.reconstruct.dense import pool_size
    from phenomvs.reconstruct.mapping import GLOBAL_MIN_PHOTOS, choose_mapper

    assert choose_mapper(10**6, "incremental") == "incremental" and choose_mapper(3, "global") == "global"
    if GLOBAL_MIN_PHOTOS is None:
        assert choose_mapper(10**6) == "incremental"  # measured: the global mapper was nowhere faster
    else:
        assert choose_mapper(GLOBAL_MIN_PHOTOS - 1) == "incremental" and choose_mapper(GLOBAL_MIN_PHOTOS) == "global"
    assert pool_size(4, 2) == 2 and pool_size(3, 100) == 3 and pool_size(-1, 1) == 1 and pool_size(-1, 100) >= 1


def test_resume_needs_the_earlier_stages(tmp_path):
    with pytest.raises(PhenoMVSError, match="cannot resume"):
        reconstruct(tmp_path, tmp_path / "out", ReconstructOptions(start_stage="dense"))


def test_cli_reports_a_bad_photo_set(tmp_path, capsys):
    from phenomvs.cli import main

    photos = tmp_path / "photos"
    for i in range(2):
        save(textured(i), photos / f"p{i}.jpg")
    assert main(["reconstruct", str(photos), "--out", str(tmp_path / "out"), "--quiet"]) == 1
    assert "usable photo" in capsys.readouterr().err


def test_cancel_stops_before_any_work(tmp_path):
    from phenomvs.reconstruct import Cancelled

    photos = tmp_path / "photos"
    for i in range(3):
        save(textured(i), photos / f"p{i}.jpg")
    with pytest.raises(Cancelled):
        reconstruct(photos, tmp_path / "out", should_cancel=lambda: True)
    assert not (tmp_path / "out" / "intake").exists()


def test_the_cancel_watch_raises_only_once_cancelation_is_asked_for():
    from phenomvs.reconstruct.progress import Cancelled, CancelWatch

    asked = {"stop": False}
    watch = CancelWatch(lambda: asked["stop"])
    watch.check()  # nothing asked: the run goes on
    watch.token.cancel()  # pycolmap's own token (a long C++ call noticed it first)
    with pytest.raises(Cancelled):
        watch.check()
    asked["stop"] = True
    with pytest.raises(Cancelled):
        CancelWatch(lambda: asked["stop"]).check()


def test_dense_method_follows_the_build_of_pycolmap():
    """``auto`` is COLMAP's PatchMatch on a CUDA build and semi-global matching elsewhere; PatchMatch asked
    for on a CPU build is refused with what to use instead (its run itself needs a GPU machine)."""
    import pycolmap

    from phenomvs.reconstruct.pipeline import dense_method

    assert dense_method("sgbm") == "sgbm" and dense_method("none") == "none"
    if pycolmap.has_cuda:
        assert dense_method("auto") == dense_method("patch_match") == "patch_match"
    else:
        assert dense_method("auto") == "sgbm"
        with pytest.raises(PhenoMVSError, match="needs pycolmap built with CUDA; use 'sgbm'"):
            dense_method("patch_match")
