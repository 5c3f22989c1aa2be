"""SIFT features into a fresh COLMAP database, one camera for each distinct camera of the intake."""

from __future__ import annotations

from pathlib import Path

from phenomvs.errors import PhenoMVSError
from phenomvs.reconstruct.intake import IntakeResult

#: From this many photos a capture gets DENSE_RING_FEATURES SIFT features an image, below it SPARSE_RING_FEATURES.
DENSE_RING_PHOTOS = 80
DENSE_RING_FEATURES = 2048
SPARSE_RING_FEATURES = 4096


def feature_count(n_photos: int, max_features: int = 0) -> int:
    """SIFT features an image for a capture of ``n_photos``: ``max_features`` when set (> 0), else by the count.

    Neighbouring photos of a dense ring (about 100 photos in one or two rings, 4-8 degrees apart) share
    most of what they see, and the 2048 strongest features match them: on the 100-photo 1600 px twin that
    took matching and mapping from 70 to 47 s (224 -> 206 s in all; 336 -> 241 s on a slower day), every
    photo registered, the cloud as close to the true mesh. Photos 24 degrees apart (30 in two rings) need more: 2048 left the 30-photo
    640 px twin's cameras 4.3 % of the ring radius off and its cloud 14 mm from the mesh; 4096 keeps them
    within 0.7 % and 2 mm.
    """
    if max_features > 0:
        return max_features
    return DENSE_RING_FEATURES if n_photos >= DENSE_RING_PHOTOS else SPARSE_RING_FEATURES


def extraction_options(max_features: int, max_image_size: int, num_threads: int = -1):
    """SIFT settings: no 2x upsampling (``first_octave = 0``), the main speed lever on a CPU, for images
    over 1000 px; smaller ones are upsampled (``-1``, COLMAP's default), or they keep too few features."""
    import pycolmap

    options = pycolmap.FeatureExtractionOptions()
    options.max_image_size = max_image_size
    options.num_threads = num_threads
    options.sift.max_num_features = max_features
    options.sift.first_octave = 0 if max_image_size > 1000 else -1
    return options


def extract(intake: IntakeResult, database_path: Path, max_features: int = 0, num_threads: int = -1,
            cancellation_token=None, feature_size: int = 0) -> dict:
    """Write keypoints and descriptors of every intake photo into a new database at ``database_path``.

    ``max_features``: SIFT features an image (0: :func:`feature_count` chooses by the number of photos).
    ``feature_size``: longer side (px) SIFT runs at, when smaller than the photos (0: their size);
    COLMAP scales the keypoints back to the photos' pixels, so the later stages do not change.

    Photos sharing ``camera_key`` share one SIMPLE_RADIAL camera whose focal length starts at the
    EXIF prior. Returns ``{"cameras": n, "max_features": n, "keypoints": total, "images_without_features": [...]}``.
    """
    import pycolmap

    database_path = Path(database_path)
    for stale in database_path.parent.glob(database_path.name + "*"):
        stale.unlink()  # a stale SQLite journal would be replayed into the new database
    database_path.parent.mkdir(parents=True, exist_ok=True)
    by_camera: dict[str, list] = {}
    for photo in intake.photos:
        by_camera.setdefault(photo.camera_key, []).append(photo)
    largest = max(max(p.width, p.height) for p in intake.photos)
    size = min(largest, feature_size) if feature_size > 0 else largest
    features = feature_count(len(intake.photos), max_features)
    options = extraction_options(features, size, num_threads)
    for photos in by_camera.values():
        first = photos[0]
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "SIMPLE_RADIAL"
        reader.camera_params = f"{first.focal_px:.3f},{first.width / 2:.3f},{first.height / 2:.3f},0"
        pycolmap.extract_features(database_path, intake.image_dir, image_names=[p.name for p in photos],
                                  camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                                  extraction_options=options, device=pycolmap.Device.cpu,
                                  cancellation_token=cancellation_token)
    with pycolmap.Database.open(database_path) as db:
        counts = {image.name: db.read_keypoints(image.image_id).shape[0] for image in db.read_all_images()}
        cameras = db.num_cameras()
    missing = sorted(set(p.name for p in intake.photos) - set(counts))
    empty = sorted(name for name, n in counts.items() if n < 50)
    if len(counts) - len(empty) < 3:
        raise PhenoMVSError(f"too few features: {len(counts) - len(empty)} photos with 50 or more SIFT features "
                            "(no texture? photograph a textured, well-lit scene, in focus)")
    return {"cameras": int(cameras), "max_features": features, "keypoints": int(sum(counts.values())),
            "mean_keypoints": float(sum(counts.values()) / max(len(counts), 1)),
            "images_without_features": missing + empty}
