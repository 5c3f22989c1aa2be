"""Reconstruction with known cameras (fixed rig or turntable): :func:`reconstruct_rig`.

Stages (each timed in the report):

``photos``      pair photos with cameras (:func:`phenomvs.rig.validate.assign_photos`), read them.
``silhouettes`` plant silhouettes from the plain background (:mod:`phenomvs.rig.silhouette`), or masks
                given in ``options.mask_dir`` (same file names, non-zero = object).
``carve``       voxel carving of the box the cameras look at (:mod:`phenomvs.rig.carve`); the lens
                model is honoured exactly by projecting through it (equivalent to carving the
                undistorted pinhole images, without resampling the masks).
``frame``       world -> gravity frame: ``up`` from the rig file, else minus the cameras' mean image-down
                axis (upright cabinet cameras); ``z = 0`` at the lowest reconstructed point (the pot or the
                bottom of the captured volume); ``x`` keeps the world's horizontal direction.
``dense``       (``options.dense``) SGBM depth maps and fusion on the undistorted photos with the given
                poses, the hull as a mask (:mod:`phenomvs.rig.dense`); the hull less what the depth
                maps see through (or the fused points) replaces the hull's surface voxels when it
                covers the silhouettes, else the hull is kept and the report says why.
``pole``        the support pole found and removed (:mod:`phenomvs.rig.pole`).
``triangulate`` (``options.triangulate``) SIFT matches between neighbouring views, filtered with the
                known epipolar geometry and triangulated with the given poses (:mod:`phenomvs.rig.triangulate`).
``evaluate``    (``options.labels_dir``) per-view IoU and stem coverage against 2D annotations.
``traits``      (``options.traits``) :func:`phenomvs.pipeline.measure_plant` on the pole-free cloud.

Outputs in ``out_dir``: ``cloud.ply`` (coloured surface voxels, or the dense cloud where the dense
stage replaced them; metres, z up, z = 0 at the lowest point; with the pole), ``plant.ply`` (pole
removed), ``rig.yaml`` (the cameras used, in the gravity frame), ``report.json``; with
``options.dense``, ``dense.ply`` (the dense cloud, used or not).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from phenomvs.errors import PhenoMVSError
from phenomvs.rig.model import Camera, Rig

STAGES = ("photos", "silhouettes", "carve", "frame", "dense", "pole", "triangulate", "evaluate", "traits")


@dataclass
class RigOptions:
    """Options of :func:`reconstruct_rig` (lengths in metres).

    ``photos``: glob that picks the photos of the folder (default all); ``voxel``: finest voxel edge;
    ``min_views``: views that must see a voxel for it to count as captured; ``final_reach``: share of
    a finest voxel's projected radius its centre may lie from a silhouette (0 = centre test, 1 =
    conservative, inflates the hull by a voxel; 0.5 keeps stems about a voxel thick connected: on
    the rig twin at 4 mm, Chamfer 10.9 mm against 15.2 mm at 0.25, stem length 0.53 m against 0.32 m
    for a true 0.57 m); ``bounds``: ((3,), (3,)) world box to carve (default:
    ``box_half`` around the point the cameras look at); ``silhouette_threshold``: brightness ratio
    to the background below which a pixel is plant; ``mask_dir``: given masks instead;
    ``labels_dir``: 2D annotations (TomatoWUR classes) to score against; ``remove_pole``;
    ``traits``: measure the plant; ``triangulate``: also triangulate SIFT matches; ``up``: the
    world's up (default: the rig file's, else from the cameras); ``ground``: ``world`` keeps the
    world's z (a rig file whose world is z up with the ground at z = 0), ``lowest`` puts z = 0 at the
    lowest reconstructed point, ``auto`` = ``world`` when the rig file says up is +z, else ``lowest``.
    ``dense``: replace the hull by a dense cloud (:mod:`phenomvs.rig.dense`) when it has at least
    ``dense_min_points`` points and covers ``dense_min_coverage`` of the silhouettes' pixels (mean
    over the views; the hull covers them all); ``dense_output``: ``carved`` (the hull less the voxels
    the depth maps see through by more than ``dense_free_margin`` voxels) or ``fused`` (the fused
    points inside the hull); ``dense_neighbours``: stereo partners per photo;
    ``dense_max_angle``, ``dense_max_tilt``: widest pair and largest tilt of a view from the
    rectified one, degrees; ``dense_grow``: voxels (and pixels) by which the hull and silhouettes
    are grown to accept a fused point; ``dense_max_size``: longer side (pixels) of the undistorted
    images matched (larger photos are scaled down); ``dense_max_disparities``: widest SGBM search,
    pixels.
    """

    photos: str | None = None
    voxel: float = 0.004
    min_views: int = 4
    final_reach: float = 0.5
    misses_allowed: int = 0
    bounds: tuple | None = None
    box_half: tuple[float, float, float] = (0.5, 0.5, 0.8)
    silhouette_threshold: float = 0.75
    mask_dir: str | None = None
    labels_dir: str | None = None
    remove_pole: bool = True
    traits: bool = True
    triangulate: bool = False
    up: tuple[float, float, float] | None = None
    ground: str = "auto"
    dense: bool = False
    dense_neighbours: int = 4
    dense_max_angle: float = 40.0
    dense_max_tilt: float = 45.0
    dense_grow: int = 1
    dense_min_points: int = 2000
    dense_min_coverage: float = 0.8
    dense_output: str = "carved"
    dense_free_margin: int = 3
    dense_max_size: int = 640
    dense_max_disparities: int = 512
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class RigResult:
    """Paths of the outputs and the report (also in ``report_path``)."""

    out_dir: Path
    cloud_path: Path
    plant_path: Path
    rig_path: Path
    report_path: Path
    report: dict


def gravity_transform(up: np.ndarray, reference_x: np.ndarray | None = None) -> np.ndarray:
    """(3, 3) rotation whose rows are the new x, y, z axes in the world: ``z`` = ``up``."""
    z = np.asarray(up, dtype=np.float64)
    z = z / np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if reference_x is None else np.asarray(reference_x, dtype=np.float64)
    x = ref - (ref @ z) * z
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 1.0, 0.0]) - z[1] * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def camera_in_frame(cam: Camera, rotation: np.ndarray, offset: np.ndarray) -> Camera:
    """The camera re-expressed for points ``q = rotation @ p + offset`` (new frame)."""
    from dataclasses import replace

    # x_cam = R p + t = R rotation^T (q - offset) + t
    R = cam.rotation @ rotation.T
    return replace(cam, rotation=R, translation=cam.translation - R @ offset)


def load_image(path: Path) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))
    except Exception:
        raise PhenoMVSError(f"{path.name}: cannot be read as an image") from None


def load_mask(path: Path, shape: tuple[int, int]) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        mask = np.asarray(im)
    if mask.ndim == 3:
        mask = mask[..., :3].max(axis=2)
    if mask.shape != shape:
        raise PhenoMVSError(f"{path.name}: mask is {mask.shape[1]}x{mask.shape[0]}, photo is {shape[1]}x{shape[0]}")
    return mask


def _find_beside(folder: Path, photo: Path) -> Path:
    for cand in (folder / photo.name, *sorted(folder.glob(photo.stem + ".*"))):
        if cand.exists():
            return cand
    raise PhenoMVSError(f"{folder}: no mask or label file for photo {photo.name}")


def reconstruct_rig(photo_dir: str | Path, rig: Rig | str | Path, out_dir: str | Path,
                    options: RigOptions | None = None,
                    progress: Callable[[str, float], None] | None = None) -> RigResult:
    """Photos of one plant taken by calibrated cameras -> metric, z-up cloud, pole removed, traits.

    ``rig`` is a :class:`Rig` or a path :func:`phenomvs.rig.io.read_rig` reads; ``progress(stage,
    fraction)`` gets the running stage and the fraction of the whole run.
    """
    from phenomvs.cloud.io import write_cloud
    from phenomvs.cloud.pointcloud import PointCloud
    from phenomvs.rig.carve import CarveView, carve
    from phenomvs.rig.io import read_rig, write_rig
    from phenomvs.rig.pole import pole_from_views, pole_points
    from phenomvs.rig.silhouette import plant_silhouette
    from phenomvs.rig.validate import assign_photos, check_rig, up_from_cameras, view_centre

    options = options or RigOptions()
    if not isinstance(rig, Rig):
        rig = read_rig(rig)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    times: dict[str, float] = {}
    report: dict = {"options": {k: v for k, v in asdict(options).items() if k != "extra"}}
    stage_weight = {"photos": 0.1, "silhouettes": 0.15, "carve": 0.4, "frame": 0.02, "dense": 0.0, "pole": 0.03,
                    "triangulate": 0.1, "evaluate": 0.1, "traits": 0.1}
    if options.dense:  # about as long as the rest together
        stage_weight = {k: 0.5 * v for k, v in stage_weight.items()} | {"dense": 0.5}
    done = {"acc": 0.0}

    def tick(stage: str, fraction: float = 0.0) -> None:
        if progress is not None:
            progress(stage, min(1.0, done["acc"] + stage_weight[stage] * fraction))

    def finish(stage: str, start: float) -> None:
        times[stage] = round(time.perf_counter() - start, 3)
        done["acc"] += stage_weight[stage]
        tick(stage, 0.0)

    # -- photos
    t0 = time.perf_counter()
    tick("photos")
    report["rig"] = check_rig(rig)
    pairs = assign_photos(rig, Path(photo_dir), options.photos)
    images = [load_image(p) for _, p in pairs]
    cameras = [c for c, _ in pairs]
    report["photos"] = {"used": [p.name for _, p in pairs], "cameras": [c.name for c in cameras],
                        "cameras_without_photo": [c.name for c in rig if c.name not in {x.name for x in cameras}]}
    finish("photos", t0)

    # -- silhouettes
    t0 = time.perf_counter()
    silhouettes = []
    for i, ((cam, path), image) in enumerate(zip(pairs, images)):
        if options.mask_dir:
            silhouettes.append(load_mask(_find_beside(Path(options.mask_dir), path), image.shape[:2]) > 0)
        else:
            silhouettes.append(plant_silhouette(image, options.silhouette_threshold))
        tick("silhouettes", (i + 1) / len(pairs))
    empty = [c.name for c, s in zip(cameras, silhouettes) if not s.any()]
    if empty:
        raise PhenoMVSError(f"no plant found in the photo of camera {empty[0]}: is the background plain and light?")
    report["silhouettes"] = {"source": "masks" if options.mask_dir else "background",
                             "pixels": {c.name: int(s.sum()) for c, s in zip(cameras, silhouettes)}}
    finish("silhouettes", t0)

    # -- carve
    t0 = time.perf_counter()
    if options.bounds is not None:
        bounds = np.asarray(options.bounds, dtype=np.float64).reshape(2, 3)
    else:
        centre = view_centre(rig.subset([c.name for c in cameras]) if len(cameras) >= 2 else rig)
        up_w = np.asarray(options.up, dtype=np.float64) if options.up is not None else (
            rig.up if rig.up is not None else up_from_cameras(rig))
        half = np.abs(gravity_transform(up_w).T) @ np.asarray(options.box_half)
        bounds = np.stack([centre - half, centre + half])
    views = [CarveView(c, s, im) for c, s, im in zip(cameras, silhouettes, images)]
    result = carve(views, bounds, voxel=options.voxel, min_views=min(options.min_views, len(views)),
                   misses_allowed=options.misses_allowed, final_reach=options.final_reach,
                   progress=lambda f: tick("carve", f))
    points_w = result.centres[result.surface]
    colors = result.colors
    report["carve"] = {"bounds_m": bounds.round(4).tolist(), "voxel_m": result.voxel, "voxels": len(result.centres),
                       "surface_points": int(len(points_w)), "hull_volume_m3": round(result.volume, 6),
                       "levels": result.levels}
    finish("carve", t0)

    # -- gravity frame
    t0 = time.perf_counter()
    if options.up is not None:
        up, up_source = np.asarray(options.up, dtype=np.float64), "options"
    elif rig.up is not None:
        up, up_source = rig.up, "rig file"
    else:
        up, up_source = up_from_cameras(rig), "cameras (minus their mean image-down axis)"
    if options.ground not in ("auto", "world", "lowest"):
        raise PhenoMVSError(f"ground must be auto, world or lowest, got {options.ground!r}")
    world_is_frame = options.ground == "world" or (
        options.ground == "auto" and options.up is None and rig.up is not None
        and np.allclose(rig.up / np.linalg.norm(rig.up), [0.0, 0.0, 1.0], atol=1e-6))
    rotation = np.eye(3) if world_is_frame else gravity_transform(up)
    rotated = points_w @ rotation.T
    offset = np.zeros(3) if world_is_frame else np.array([0.0, 0.0, -rotated[:, 2].min()])
    points = rotated + offset
    frame_cams = [camera_in_frame(c, rotation, offset) for c in cameras]
    rig_path = write_rig(out_dir / "rig.yaml", Rig(tuple(frame_cams), up=np.array([0.0, 0.0, 1.0]),
                                                   source="gravity frame"))
    cloud = PointCloud(points=points, colors=colors)
    cloud_path = write_cloud(out_dir / "cloud.ply", cloud)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rotation, offset
    report["frame"] = {"up_world": np.asarray(up).round(5).tolist(), "up_source": up_source,
                       "ground_at_z0": bool(world_is_frame),
                       "world_to_frame": T.round(6).tolist(),
                       "ground": ("the rig's world (z up, ground at z = 0)" if world_is_frame else
                                  "z = 0 at the lowest reconstructed point (the pot or the bottom of the captured "
                                  "volume); the traits stage looks for the ground plane itself"),
                       "extent_m": (points.max(axis=0) - points.min(axis=0)).round(4).tolist()}
    finish("frame", t0)

    # -- dense
    t0 = time.perf_counter()
    if options.dense:
        # In the world frame, where the hull's voxel grid is axis-aligned; the result is moved after.
        cloud, report["dense"] = dense_stage(out_dir, cameras, images, silhouettes, result.centres, points_w,
                                             colors, result.voxel, options, to_frame=(rotation, offset),
                                             progress=lambda f: tick("dense", f))
        if report["dense"]["used"]:
            points = cloud.points
            cloud_path = write_cloud(out_dir / "cloud.ply", cloud)
        else:
            cloud = PointCloud(points=points, colors=colors)
    finish("dense", t0)

    # -- pole
    t0 = time.perf_counter()
    on_pole = np.zeros(len(points), dtype=bool)
    pole = None
    if options.remove_pole:
        pole, pole_details = pole_from_views(frame_cams, images, silhouettes)
        if pole is not None:
            on_pole = pole_points(points, pole, margin=result.voxel)
        report["pole_views"] = pole_details
    report["pole"] = {"found": pole is not None, "removed_points": int(on_pole.sum()),
                      **(pole.as_dict() if pole is not None else {})}
    plant = cloud.select(~on_pole)
    plant_path = write_cloud(out_dir / "plant.ply", plant)
    finish("pole", t0)

    # -- triangulate
    t0 = time.perf_counter()
    if options.triangulate:
        from phenomvs.rig.triangulate import triangulate_views

        tri = triangulate_views(frame_cams, images, silhouettes)
        if len(tri.points):
            write_cloud(out_dir / "sparse.ply", PointCloud(points=tri.points, colors=tri.colors))
        report["triangulate"] = tri.stats
    finish("triangulate", t0)

    # -- evaluate
    t0 = time.perf_counter()
    if options.labels_dir:
        from phenomvs.rig.evaluate import POLE_CLASSES, score_views

        labels = [load_mask(_find_beside(Path(options.labels_dir), p), im.shape[:2]) for (_, p), im in zip(pairs, images)]
        report["evaluate"] = {
            "plant_without_pole": score_views(plant.points, frame_cams, labels, result.voxel),
            "cloud_with_pole": score_views(cloud.points, frame_cams, labels, result.voxel,
                                           plant_classes=(1, 2, 3, 4)),
        }
        if pole is not None:
            removed = cloud.points[on_pole]
            pole_scores = score_views(removed, frame_cams, labels, result.voxel, plant_classes=POLE_CLASSES,
                                      stem_classes=POLE_CLASSES)
            report["evaluate"]["pole"] = {"removed_points_vs_pole_pixels": {"mean": pole_scores["mean"],
                                                                           "min": pole_scores["min"]},
                                          "axis_vs_pole_pixels": pole_axis_check(pole, frame_cams, labels)}
    finish("evaluate", t0)

    # -- traits
    t0 = time.perf_counter()
    if options.traits:
        from phenomvs.pipeline import MeasureOptions, measure_plant

        subject = _above_ground(plant, world_is_frame, result.voxel)
        if world_is_frame:
            report["traits_input"] = "points above the rig's ground (z > one voxel)"
        try:
            measurement = measure_plant(subject, MeasureOptions(up=(0.0, 0.0, 1.0)))
            report["traits"] = measurement.result
            (out_dir / "traits.json").write_text(json.dumps(measurement.result, indent=1, default=float) + "\n")
        except PhenoMVSError as exc:
            report["traits"] = {"error": str(exc)}
    finish("traits", t0)

    report["seconds"] = times
    report["seconds_total"] = round(sum(times.values()), 3)
    report_path = out_dir / "report.json"
    report_path.write_text(json.dumps(report, indent=1, default=_jsonable) + "\n")
    if progress is not None:
        progress("done", 1.0)
    return RigResult(out_dir=out_dir, cloud_path=cloud_path, plant_path=plant_path, rig_path=rig_path,
                     report_path=report_path, report=report)


def dense_stage(out_dir: Path, cameras: list[Camera], images: list[np.ndarray], silhouettes: list[np.ndarray],
                hull_centres: np.ndarray, hull_surface: np.ndarray, hull_colors: np.ndarray | None, voxel: float,
                options: RigOptions, to_frame: tuple | None = None, progress=None) -> tuple:
    """The dense stage: ``(cloud or None, report)``; ``report["used"]`` says whether the cloud replaces
    the hull's surface voxels, ``report["cloud"]`` which cloud the later stages get and why.

    ``options.dense_output``: ``carved`` (the hull less the voxels the depth maps see through) or
    ``fused`` (the fused points inside the hull); either is used when it has ``dense_min_points``
    points and covers ``dense_min_coverage`` of the silhouettes. Cameras and hull in the world frame
    (metres, the hull's grid axis-aligned); the clouds returned and written are moved by ``to_frame``
    = ``(rotation (3, 3), offset (3,))`` (``q = rotation @ p + offset``, the gravity frame).
    ``dense.ply`` gets the fused points (used or not); the workspace (``out_dir/dense``) is removed
    afterwards.
    """
    import shutil

    from phenomvs.cloud.io import write_cloud
    from phenomvs.rig.dense import dense_rig, pinhole_views

    if options.dense_output not in ("carved", "fused"):
        raise PhenoMVSError(f"dense_output must be carved or fused, got {options.dense_output!r}")
    workspace = out_dir / "dense"
    try:
        views = pinhole_views(cameras, images, silhouettes, options.dense_max_size)
        result = dense_rig(workspace, views, hull_centres, hull_surface, hull_colors, voxel,
                           neighbours=options.dense_neighbours, max_angle=options.dense_max_angle,
                           max_tilt=options.dense_max_tilt, max_disparities=options.dense_max_disparities,
                           grow=options.dense_grow, free_margin=options.dense_free_margin, progress=progress)
    finally:
        shutil.rmtree(workspace, ignore_errors=True)
    stats = result.stats
    if to_frame is not None:
        from dataclasses import replace

        rotation, offset = to_frame
        for name in ("fused", "carved"):
            moved = getattr(result, name)
            if moved is not None:
                R = np.asarray(rotation)
                setattr(result, name, replace(moved, points=moved.points @ R.T + offset,
                                              normals=None if moved.normals is None else moved.normals @ R.T))
    if result.fused is not None and len(result.fused.points):
        write_cloud(out_dir / "dense.ply", result.fused)  # kept for inspection, used or not
    if options.dense_output == "carved":
        cloud, coverage = result.carved, stats.get("carved", {}).get("silhouette_coverage", 0.0)
        what = "the hull less the voxels the dense depth maps see through"
    else:
        cloud, coverage = result.fused, stats.get("silhouette_coverage", 0.0)
        what = "the fused dense points inside the hull"
    found = 0 if cloud is None else len(cloud.points)
    used = found >= options.dense_min_points and coverage >= options.dense_min_coverage
    stats["output"] = options.dense_output
    stats["used"] = used
    stats["cloud_points"] = found
    if used:
        stats["cloud"] = f"dense: {what} ({found} points, silhouette coverage {coverage:.2f})"
    elif cloud is None:
        stats["cloud"] = f"visual hull kept: the dense stage failed ({stats.get('error', 'no depth')})"
    else:
        stats["cloud"] = (f"visual hull kept: {what} ({found} points) covers {coverage:.2f} of the silhouettes "
                          f"(needs {options.dense_min_coverage:g}, and {options.dense_min_points} points)")
    return (cloud if used else None), stats


def _above_ground(plant, ground_at_z0: bool, voxel: float):
    """What the traits stage measures of the pole-free cloud.

    Where the ground is known (z = 0), what is below it (pot, soil) is not plant, and leaving it out
    spares the traits stage a search for the ground among the hull's flat patches.
    """
    return plant.select(plant.points[:, 2] > voxel) if ground_at_z0 else plant


def traits_input(out_dir: str | Path, plant_file: str = "plant.ply"):
    """The cloud the service's traits stage measures after :func:`reconstruct_rig` wrote ``out_dir``, and how.

    Returns ``(cloud, MeasureOptions)``: the plant without its pole (``plant_file``), in the z-up frame of
    the run, as the run's own traits step measures it.
    """
    from phenomvs.cloud.io import read_cloud
    from phenomvs.pipeline import MeasureOptions

    out_dir = Path(out_dir)
    report = json.loads((out_dir / "report.json").read_text())
    plant = _above_ground(read_cloud(out_dir / plant_file), bool(report["frame"].get("ground_at_z0")),
                          float(report["carve"]["voxel_m"]))
    return plant, MeasureOptions(up=(0.0, 0.0, 1.0))


def pole_axis_check(pole, cameras, labels, pole_class: int = 3) -> dict:
    """Per view: median pixel distance of annotated pole pixels to the projected pole axis, and the
    share of them within the pole's projected radius + 3 px."""
    out = {}
    for cam, lab in zip(cameras, labels):
        rows, cols = np.nonzero(lab == pole_class)
        if len(rows) == 0:
            continue
        ts = np.linspace(-2.0, 2.0, 4001)[:, None]
        uv, z = cam.project(pole.point + ts * pole.direction)
        ok = np.isfinite(uv[:, 0]) & (z > 0)
        uv, z = uv[ok], z[ok]
        order = np.argsort(uv[:, 1])
        axis_x = np.interp(rows + 0.5, uv[order, 1], uv[order, 0])
        dist = np.abs(cols + 0.5 - axis_x)
        radius_px = pole.radius * max(cam.fx, cam.fy) / float(np.median(z))
        out[cam.name] = {"median_px": round(float(np.median(dist)), 2),
                         "within_radius": round(float(np.mean(dist <= radius_px + 3.0)), 4)}
    if out:
        out["mean_within_radius"] = round(float(np.mean([v["within_radius"] for v in out.values()])), 4)
    return out


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return str(value)
