"""Fusion of the depth maps into one coloured cloud with ``pycolmap.stereo_fusion``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phenomvs.errors import PhenoMVSError


def fuse(dense_dir: Path, normal_error: float = 80.0, min_pixels: int = 2, num_threads: int = -1,
         box=None, reprojection_error: float = 1.0, check_images: int = 50):
    """Fuse ``dense_dir/stereo`` (geometric maps) into a PointCloud (model frame of the dense workspace).

    ``normal_error`` (degrees) is loose because normals from depth gradients are noisy; pixels join
    a point within ``reprojection_error`` px; a point needs ``min_pixels`` consistent pixels (from
    different images); ``box`` ``[[min xyz], [max xyz]]`` (world) keeps only what lies inside;
    ``check_images``: the overlapping images (most shared sparse points first) a pixel is checked in.
    """
    import pycolmap

    from phenomvs.cloud.io import read_cloud

    options = pycolmap.StereoFusionOptions()
    options.max_normal_error = normal_error
    options.max_reproj_error = reprojection_error
    options.min_num_pixels = min_pixels
    options.num_threads = num_threads
    options.check_num_images = check_images
    if box is not None:
        options.bounding_box = (np.asarray(box[0], dtype=np.float32), np.asarray(box[1], dtype=np.float32))
    ply = Path(dense_dir) / "fused.ply"
    pycolmap.stereo_fusion(ply, dense_dir, workspace_format="COLMAP", input_type="geometric", options=options,
                           output_type="PLY")
    if not ply.exists():
        raise PhenoMVSError("fusion wrote no cloud")
    cloud = read_cloud(ply)
    if len(cloud.points) == 0 or not np.isfinite(cloud.points).all():
        raise PhenoMVSError("fusion kept no points: the depth maps of neighbouring photos do not agree "
                            "(moving plant, changing light, or too little texture)")
    return cloud
