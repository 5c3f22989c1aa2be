"""Dense matching on rig photos, with the visual hull as a mask: :func:`dense_rig`.

The visual hull (:mod:`phenomvs.rig.carve`) is the largest shape the silhouettes allow, so it fills
the concave space between leaves. Dense stereo finds the surface itself. Here the moving-camera
dense stage (:func:`phenomvs.reconstruct.dense.sgbm_depth_maps`, :func:`phenomvs.reconstruct.fusion.fuse`)
runs on the rig's photos with the given poses:

1. every photo (and its silhouette) is undistorted into a pinhole image (:mod:`phenomvs.rig.undistort`);
2. a COLMAP workspace is written: those images, a ``pycolmap.Reconstruction`` with the pinhole
   cameras and the known poses, and the hull's surface voxels as 3D points, each observed by the
   views that see it (z-buffer), so pair selection, depth ranges and the region of interest come
   from the hull;
3. SGBM depth maps of neighbouring pairs, each depth kept only between the hull's nearest and
   farthest depth along that pixel's ray (the hull as a mask for matching), then fusion;
4. the fused points kept where the hull supports them: inside the carved volume grown by
   ``grow`` voxels, and inside every view's silhouette (grown by ``grow`` pixels);
5. and the hull refined by the depth maps: a hull voxel that some view's depth map puts more than
   ``free_margin`` voxels in front of the surface it measured is free space (the concave space
   between leaves, which every silhouette allows but a depth map sees through); the surface of
   what is left is the "carved" cloud. SGBM's depths are sparse on smooth leaves, so this keeps the
   hull's completeness where nothing was matched and removes phantom volume where something was.

All lengths in metres, in the frame of the cameras given, where the hull's voxel grid must be axis-aligned
(the pipeline works in the rig's world and moves the clouds to its gravity frame afterwards).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phenomvs.rig.model import Camera


@dataclass(frozen=True)
class DenseView:
    """One undistorted view: its pinhole ``camera``, ``image`` (H, W, 3) uint8, ``silhouette`` (H, W) bool."""

    name: str
    camera: Camera
    image: np.ndarray
    silhouette: np.ndarray


def pinhole_camera(camera: Camera, max_size: int | None = None) -> Camera:
    """The pinhole camera of a photo's undistorted image, scaled down so its longer side is at most
    ``max_size`` pixels (None: the photo's size, focal lengths and principal point)."""
    scale = 1.0 if not max_size else min(1.0, max_size / max(camera.width, camera.height))
    if scale == 1.0:
        return camera.as_pinhole()
    width, height = max(1, round(camera.width * scale)), max(1, round(camera.height * scale))
    sx, sy = width / camera.width, height / camera.height  # pixel-centre convention: cx scales with the size
    return camera.as_pinhole(width=width, height=height, fx=camera.fx * sx, fy=camera.fy * sy, cx=camera.cx * sx,
                             cy=camera.cy * sy)


def pinhole_views(cameras: list[Camera], images: list[np.ndarray], silhouettes: list[np.ndarray],
                  max_size: int | None = None) -> list[DenseView]:
    """Photos and silhouettes undistorted into pinhole images (:func:`pinhole_camera`).

    Large photos are scaled down: SGBM's disparity range is bounded (320 px), and a cabinet's wide
    baselines give disparity ranges of several hundred pixels at full size.
    """
    from phenomvs.rig.undistort import undistort_image

    views = []
    for cam, image, sil in zip(cameras, images, silhouettes):
        target = pinhole_camera(cam, max_size)
        if cam.model == "pinhole" and (target.width, target.height) == (cam.width, cam.height):
            views.append(DenseView(cam.name, cam, np.asarray(image[..., :3]), np.asarray(sil, bool)))
            continue
        image = np.asarray(image[..., :3])
        shrink = cam.width / target.width
        if shrink > 1.2:  # resampling samples points: blur first, or fine texture aliases
            import cv2

            image = cv2.GaussianBlur(image, (0, 0), 0.5 * shrink)
        img, pin = undistort_image(image, cam, target)
        mask, _ = undistort_image(np.asarray(sil, bool), cam, target)
        views.append(DenseView(cam.name, pin, img, mask))
    return views


def footprint_px(camera: Camera, voxel: float, z: np.ndarray) -> float:
    """Median projected edge (pixels) of a ``voxel`` at depths ``z`` (metres)."""
    return float(np.median(max(camera.fx, camera.fy) * voxel / np.maximum(z, 1e-6))) if len(z) else 1.0


def visible_points(points: np.ndarray, camera: Camera, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """(N,) bool: which surface points (N, 3) a pinhole ``camera`` sees, and their (N, 2) pixels.

    A z-buffer of the points themselves on cells of about one voxel footprint: a point is seen when it
    lies within two voxels of the nearest point of its cell (the hull's far side is hidden).
    """
    uv, z = camera.project(points, distorted=False)
    with np.errstate(invalid="ignore"):
        ok = (z > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
    seen = np.zeros(len(points), dtype=bool)
    idx = np.nonzero(ok)[0]
    if len(idx) == 0:
        return seen, uv
    cell = max(1.0, footprint_px(camera, voxel, z[idx]))
    cols = int(camera.width / cell) + 2
    flat = (uv[idx, 1] / cell).astype(np.int64) * cols + (uv[idx, 0] / cell).astype(np.int64)
    zbuf = np.full(flat.max() + 1, np.inf)
    np.minimum.at(zbuf, flat, z[idx])
    seen[idx] = z[idx] <= zbuf[flat] + 2.0 * voxel
    return seen, uv


def hull_depth_range(centres: np.ndarray, voxel: float, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 ``near`` and ``far``: the depth range (metres) of the hull's voxels (N, 3) along
    each pixel of a pinhole ``camera`` (``near`` = inf, ``far`` = 0 where the ray misses the hull).

    Voxel centres are splatted to their pixel, then spread over the voxel's footprint (a min / max
    filter), and widened by half a voxel's diagonal so the hull's own boundary stays inside.
    """
    import cv2

    h, w = camera.height, camera.width
    uv, z = camera.project(centres, distorted=False)
    with np.errstate(invalid="ignore"):
        ok = (z > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    near = np.full(h * w, np.inf, dtype=np.float32)
    far = np.zeros(h * w, dtype=np.float32)
    flat = uv[ok, 1].astype(np.int64) * w + uv[ok, 0].astype(np.int64)
    np.minimum.at(near, flat, z[ok].astype(np.float32))
    np.maximum.at(far, flat, z[ok].astype(np.float32))
    k = 2 * int(np.ceil(0.5 * footprint_px(camera, voxel, z[ok]))) + 1
    kernel = np.ones((k, k), np.uint8)
    near = cv2.erode(near.reshape(h, w), kernel)  # min filter
    far = cv2.dilate(far.reshape(h, w), kernel)  # max filter
    half = float(np.sqrt(3) / 2 * voxel)
    return near - half, np.where(far > 0, far + half, 0).astype(np.float32)


def occupancy(centres: np.ndarray, voxel: float, grow: int) -> tuple[np.ndarray, np.ndarray]:
    """The hull (voxel centres (N, 3), edge ``voxel``) as a bool grid dilated by ``grow`` voxels, and the
    grid's origin (the centre of voxel (0, 0, 0))."""
    from scipy import ndimage

    origin = centres.min(axis=0) - (grow + 1) * voxel
    ijk = np.round((centres - origin) / voxel).astype(np.int64)
    grid = np.zeros(ijk.max(axis=0) + grow + 2, dtype=bool)
    grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    if grow > 0:
        grid = ndimage.binary_dilation(grid, np.ones((3, 3, 3), bool), iterations=grow)
    return grid, origin


def in_grid(points: np.ndarray, grid: np.ndarray, origin: np.ndarray, voxel: float) -> np.ndarray:
    """(N,) bool: points (N, 3) whose voxel is set in ``grid``."""
    ijk = np.round((points - origin) / voxel).astype(np.int64)
    inside = np.all((ijk >= 0) & (ijk < np.array(grid.shape)), axis=1)
    out = np.zeros(len(points), dtype=bool)
    out[inside] = grid[ijk[inside, 0], ijk[inside, 1], ijk[inside, 2]]
    return out


def in_silhouettes(points: np.ndarray, views: list[DenseView], grow_px: int) -> np.ndarray:
    """(N,) bool: points (N, 3) inside every view's silhouette (grown by ``grow_px``) that they project into."""
    import cv2

    keep = np.ones(len(points), dtype=bool)
    for view in views:
        sil = view.silhouette.astype(np.uint8)
        if grow_px > 0:
            sil = cv2.dilate(sil, np.ones((2 * grow_px + 1, 2 * grow_px + 1), np.uint8))
        uv, z = view.camera.project(points, distorted=False)
        h, w = sil.shape
        with np.errstate(invalid="ignore"):
            ok = (z > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        idx = np.nonzero(ok)[0]
        keep[idx[sil[uv[idx, 1].astype(np.int64), uv[idx, 0].astype(np.int64)] == 0]] = False
    return keep


def silhouette_coverage(points: np.ndarray, views: list[DenseView], voxel: float) -> float:
    """Mean over views of the share of silhouette pixels that the points (N, 3) cover when each is drawn
    as a disc of one voxel's footprint: 1 for the hull (by construction), less for a dense cloud
    with holes. Tells whether a dense cloud covers the plant, without any ground truth."""
    import cv2

    shares = []
    for view in views:
        sil = view.silhouette
        if not sil.any():
            continue
        uv, z = view.camera.project(points, distorted=False)
        h, w = sil.shape
        with np.errstate(invalid="ignore"):
            ok = (z > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        drawn = np.zeros((h, w), np.uint8)
        drawn[uv[ok, 1].astype(np.int64), uv[ok, 0].astype(np.int64)] = 1
        k = 2 * int(np.ceil(0.5 * footprint_px(view.camera, voxel, z[ok]))) + 1
        drawn = cv2.dilate(drawn, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
        shares.append(float((drawn.astype(bool) & sil).sum() / sil.sum()))
    return float(np.mean(shares)) if shares else 0.0


def read_depth_maps(dense_dir: Path, views: list[DenseView]) -> dict[str, np.ndarray]:
    """The (H, W) float32 depth maps (metres, 0 = none) the dense stage wrote, by view name."""
    import pycolmap

    out = {}
    for view in views:
        path = Path(dense_dir) / "stereo" / "depth_maps" / f"{view.name}.png.geometric.bin"
        if path.exists():
            depth_map = pycolmap.DepthMap()
            depth_map.read(str(path))
            out[view.name] = np.asarray(depth_map.to_array(), dtype=np.float32)
    return out


def seen_through(centres: np.ndarray, views: list[DenseView], depths: dict[str, np.ndarray],
                 margin: float) -> np.ndarray:
    """(N,) int: for each hull voxel (centres (N, 3)), the views whose depth map puts a surface more than
    ``margin`` metres behind it along its ray, i.e. that see through it (free space)."""
    count = np.zeros(len(centres), dtype=np.int32)
    for view in views:
        depth = depths.get(view.name)
        if depth is None:
            continue
        uv, z = view.camera.project(centres, distorted=False)
        h, w = depth.shape
        with np.errstate(invalid="ignore"):
            ok = (z > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        idx = np.nonzero(ok)[0]
        d = depth[uv[idx, 1].astype(np.int64), uv[idx, 0].astype(np.int64)]
        count[idx[(d > 0) & (z[idx] < d - margin)]] += 1
    return count


def write_workspace(dense_dir: Path, views: list[DenseView], points: np.ndarray, colors: np.ndarray | None,
                    voxel: float, max_points: int = 20_000, seed: int = 0) -> dict:
    """COLMAP dense workspace in ``dense_dir``: ``images/NAME.png``, ``sparse/`` (pinhole cameras, the given
    poses, up to ``max_points`` of the hull's surface ``points`` (N, 3) as 3D points observed by the views
    that see them), empty ``stereo/``. Returns counts."""
    import pycolmap
    from PIL import Image

    dense_dir = Path(dense_dir)
    if dense_dir.exists():
        shutil.rmtree(dense_dir)
    (dense_dir / "images").mkdir(parents=True)
    (dense_dir / "sparse").mkdir()
    (dense_dir / "stereo" / "depth_maps").mkdir(parents=True)
    (dense_dir / "stereo" / "normal_maps").mkdir(parents=True)
    if len(points) > max_points:  # pair selection and depth ranges need a sample, not every voxel
        pick = np.sort(np.random.default_rng(seed).choice(len(points), max_points, replace=False))
        points = points[pick]
        colors = None if colors is None else colors[pick]
    rec = pycolmap.Reconstruction()
    seen = np.zeros((len(views), len(points)), dtype=bool)
    keypoint = np.full((len(views), len(points)), -1, dtype=np.int64)  # point -> its 2D point in each image
    for k, view in enumerate(views):
        cam = view.camera
        Image.fromarray(view.image).save(dense_dir / "images" / f"{view.name}.png")
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=cam.width, height=cam.height,
                                                        params=[cam.fx, cam.fy, cam.cx, cam.cy], camera_id=k + 1))
        seen[k], uv = visible_points(points, cam, voxel)
        keypoint[k, seen[k]] = np.arange(int(seen[k].sum()))
        image = pycolmap.Image(name=f"{view.name}.png", keypoints=uv[seen[k]].astype(np.float64), camera_id=k + 1,
                               image_id=k + 1)
        pose = pycolmap.Rigid3d(np.hstack([cam.rotation, cam.translation[:, None]]))
        rec.add_image_with_trivial_frame(image, pose)
    rgb = (np.full((len(points), 3), 128, np.uint8) if colors is None
           else (np.clip(colors, 0, 1) * 255 + 0.5).astype(np.uint8))
    tracks = 0
    for i in np.nonzero(seen.sum(axis=0) >= 2)[0]:
        elements = [pycolmap.TrackElement(k + 1, int(keypoint[k, i])) for k in np.nonzero(seen[:, i])[0]]
        rec.add_point3D(points[i].astype(np.float64), pycolmap.Track(elements), rgb[i])
        tracks += 1
    rec.write(str(dense_dir / "sparse"))
    return {"images": len(views), "points3D": tracks, "mean_track_length": round(float(seen.sum(axis=0).mean()), 2)}


@dataclass
class DenseResult:
    """What :func:`dense_rig` found (clouds in the frame of the views' cameras, metres).

    ``fused``: the fused points the hull supports (None when matching or fusion found nothing);
    ``carved``: the surface of the hull less the voxels the depth maps see through, coloured (None
    without depth maps); ``stats``: counts, coverage, and ``error`` when something failed.
    """

    fused: object | None
    carved: object | None
    stats: dict


def dense_rig(dense_dir: str | Path, views: list[DenseView], hull_centres: np.ndarray, hull_surface: np.ndarray,
              hull_colors: np.ndarray | None, voxel: float, neighbours: int = 4, max_angle: float = 40.0,
              max_tilt: float = 30.0, max_disparities: int = 320, grow: int = 1, fusion_min_pixels: int = 2,
              free_margin: int = 3, progress=None) -> DenseResult:
    """Dense matching of the rig's undistorted ``views`` inside the hull (see the module docstring).

    ``hull_centres`` (N, 3): every hull voxel (edge ``voxel``); ``hull_surface`` (M, 3) and its colours:
    the surface voxels, the workspace's 3D points. ``neighbours``, ``max_angle``, ``max_tilt``: pairs per
    image, the widest pair and the largest tilt of a view from the rectified one (degrees; a cabinet's
    converging cameras at different distances need more than the moving path's 30);
    ``max_disparities``: the widest SGBM search (px). ``grow``: voxels (and pixels) the hull and
    silhouettes are grown by before the fused points are tested against them. ``free_margin``: voxels
    a depth must lie behind a hull voxel for its view to see through it (the carved cloud).
    """
    from phenomvs.cloud.pointcloud import PointCloud
    from phenomvs.errors import PhenoMVSError
    from phenomvs.reconstruct.dense import sgbm_depth_maps
    from phenomvs.reconstruct.fusion import fuse
    from phenomvs.rig.carve import surface_voxels, voxel_colors

    dense_dir = Path(dense_dir)
    stats: dict = {"workspace": write_workspace(dense_dir, views, hull_surface, hull_colors, voxel)}
    ranges = {f"{v.name}.png": hull_depth_range(hull_centres, voxel, v.camera) for v in views}
    margin = grow * voxel

    def within_hull(name: str, depth: np.ndarray) -> np.ndarray:
        near, far = ranges[name]
        return np.where((depth >= near - margin) & (depth <= far + margin), depth, 0).astype(np.float32)

    box = np.stack([hull_centres.min(axis=0) - (grow + 1) * voxel, hull_centres.max(axis=0) + (grow + 1) * voxel])
    try:
        # The hull's box for the pairs: its corners bound each pair's depth range exactly (the hull's
        # points would be widened by a quarter at either end, for outliers a hull does not have).
        # No edge trimming: it also drops every depth beside a hole, most of a speckled SGBM map; the
        # hull's depth range rejects what smears over the background.
        stats["matching"] = sgbm_depth_maps(dense_dir, neighbours, box=box, progress=progress, trim=False,
                                            depth_filter=within_hull, max_angle=max_angle,
                                            max_tilt=max_tilt, max_disparities=max_disparities)
    except PhenoMVSError as exc:
        stats["error"] = str(exc)
        return DenseResult(None, None, stats)

    # The hull less what the depth maps see through: a voxel in front of a measured surface is empty.
    # Concave space between leaves is seen through from some view; the true surface is not (beyond
    # the margin), so the hull's recall side mostly survives.
    through = seen_through(hull_centres, views, read_depth_maps(dense_dir, views), free_margin * voxel)
    kept = hull_centres[through == 0]
    carved = None
    if len(kept):
        surface = kept[surface_voxels(kept, voxel, hull_centres.min(axis=0))]
        carved = PointCloud(points=surface, colors=voxel_colors(surface, views, voxel))
    stats["carved"] = {"seen_through_voxels": int((through > 0).sum()), "voxels_left": int(len(kept)),
                       "points": 0 if carved is None else int(len(carved.points)),
                       "silhouette_coverage": 0.0 if carved is None else
                       round(silhouette_coverage(carved.points, views, voxel), 4)}

    try:
        fused = fuse(dense_dir, min_pixels=fusion_min_pixels, box=box)
    except PhenoMVSError as exc:
        stats["error"] = str(exc)
        return DenseResult(None, carved, stats)
    finally:
        (dense_dir / "fused.ply").unlink(missing_ok=True)
    grid, origin = occupancy(hull_centres, voxel, grow)
    keep = in_grid(fused.points, grid, origin, voxel) & in_silhouettes(fused.points, views, grow)
    cloud = fused.select(keep)
    stats.update({"fused_points": int(len(fused.points)), "points": int(keep.sum()),
                  "outside_hull": int((~keep).sum()),
                  "silhouette_coverage": round(silhouette_coverage(cloud.points, views, voxel), 4)})
    return DenseResult(cloud, carved, stats)
