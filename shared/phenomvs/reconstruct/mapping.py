"""Sparse reconstruction from the verified matches: cameras, poses and 3D points (COLMAP model)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from phenomvs.errors import PhenoMVSError

#: ``auto`` maps captures of at least this many photos with the global mapper (None: never; see
#: :func:`choose_mapper`).
GLOBAL_MIN_PHOTOS: int | None = None


def choose_mapper(n_photos: int, mapper: str = "auto") -> str:
    """``auto``: the incremental mapper, or the global one (GLOMAP) from ``GLOBAL_MIN_PHOTOS`` photos.

    The global mapper was not faster on any capture measured (2 cores, the same matches, alternating
    runs): 30 photos at 640 px, 9-15 s against incremental 4.5-6.4 s; 100 photos at 1600 px (ring
    pairs, 2048 features), 57.4 and 57.2 s (85 CPU s) against 57.0 and 57.9 s (76 CPU s). It was as
    good: every photo registered, camera centres within 0.21 % / 0.056 % of the ring radius against
    0.24 % / 0.071 %. So ``auto`` stays incremental, which also stops on cancellation (the global
    mapper takes no cancellation token); set ``GLOBAL_MIN_PHOTOS`` where larger captures show it faster.
    """
    if mapper != "auto":
        return mapper
    return "global" if GLOBAL_MIN_PHOTOS is not None and n_photos >= GLOBAL_MIN_PHOTOS else "incremental"


def incremental_options(num_threads: int = -1, seed: int = 0):
    """COLMAP's incremental mapper, with fewer and smaller global bundle adjustments.

    A global adjustment runs when the registered photos (or points) grew by 30 %, not 10 %, and leaves out
    the points whose photos are already tied by better-observed points (COLMAP's
    ``ba_global_ignore_redundant_points3D``). On the 100-photo 1600 px twin's matches that halved the
    mapping (131 -> 68 s on 2 cores), all 100 photos registered, the camera centres within 0.04 % of the
    ring radius of the default settings' and the reprojection error 0.342 against 0.340 px.
    """
    import pycolmap

    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = num_threads
    options.random_seed = seed
    options.min_model_size = 3
    options.ba_global_frames_ratio = 1.3
    options.ba_global_points_ratio = 1.3
    options.mapper.ba_global_ignore_redundant_points3D = True
    return options


def map_sparse(database_path: Path, image_dir: Path, out_dir: Path, n_photos: int, mapper: str = "incremental",
               num_threads: int = -1, seed: int = 0, cancellation_token=None):
    """Run COLMAP's mapper and keep the largest model, written to ``out_dir/model`` (binary).

    Returns ``(reconstruction, stats)``, ``stats`` with ``registered``, ``mean_reprojection_error``
    (px), ``mean_track_length``, ``points`` and ``models`` (how many disconnected models came out).
    Raises PhenoMVSError when nothing reconstructs (no initial pair: too little overlap or texture).
    """
    import pycolmap

    out_dir = Path(out_dir)
    if out_dir.exists():
        shutil.rmtree(out_dir)
    (out_dir / "mapper").mkdir(parents=True)
    if seed is not None:
        pycolmap.set_random_seed(seed)
    mapper = choose_mapper(n_photos, mapper)
    if mapper == "global":
        options = pycolmap.GlobalPipelineOptions()
        options.num_threads = num_threads
        options.random_seed = seed
        options.min_model_size = 3
        models = pycolmap.global_mapping(database_path, image_dir, out_dir / "mapper", options)
    else:
        options = incremental_options(num_threads, seed)
        models = pycolmap.incremental_mapping(database_path, image_dir, out_dir / "mapper", options,
                                              cancellation_token=cancellation_token)
    if not models:
        raise PhenoMVSError("no reconstruction: no pair of photos with enough matches to start from (too little "
                            "overlap or texture; take photos 10-15 degrees apart round the plant, in focus, "
                            "against a textured background)")
    best = max(models.values(), key=lambda r: (r.num_reg_images(), r.num_points3D()))
    if best.num_reg_images() < 3:
        raise PhenoMVSError(f"only {best.num_reg_images()} photos of {n_photos} could be placed (too little overlap "
                            "between neighbouring photos; take them closer together)")
    model_dir = out_dir / "model"
    model_dir.mkdir()
    best.write_binary(str(model_dir))
    shutil.rmtree(out_dir / "mapper")
    return best, model_stats(best, n_photos, len(models)) | {"mapper": mapper}


def model_stats(reconstruction, n_photos: int, n_models: int = 1) -> dict:
    """Registered images, mean reprojection error (px), mean track length and point count of a model."""
    return {
        "registered": int(reconstruction.num_reg_images()),
        "photos": int(n_photos),
        "mean_reprojection_error": float(reconstruction.compute_mean_reprojection_error()),
        "mean_track_length": float(reconstruction.compute_mean_track_length()),
        "points": int(reconstruction.num_points3D()),
        "models": int(n_models),
    }


def camera_table(reconstruction) -> list[dict]:
    """Per registered image: name, width, height, fx fy cx cy (COLMAP pixel convention: centre of the
    top-left pixel at 0.5), world-to-camera ``R`` (3x3) and ``t``, and the centre (world frame)."""
    rows = []
    for image_id in sorted(reconstruction.reg_image_ids()):
        image = reconstruction.image(image_id)
        camera = reconstruction.camera(image.camera_id)
        K = camera.calibration_matrix()
        pose = image.cam_from_world()
        R = pose.rotation.matrix()
        t = np.asarray(pose.translation, dtype=float)
        rows.append({"name": image.name, "width": int(camera.width), "height": int(camera.height),
                     "model": camera.model_name, "params": [float(v) for v in camera.params],
                     "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
                     "R": R.tolist(), "t": t.tolist(), "centre": (-R.T @ t).tolist()})
    return rows
