"""The reconstruction stage by stage, and :func:`reconstruct`, which runs them in order.

Each stage reads the files of the stages before it and writes its own under ``out_dir``, with a
``stage.json`` (its numbers and cost), so a run resumes from any named stage:

============  ==============================================  =====================================
stage         writes                                          reads
============  ==============================================  =====================================
intake        ``intake/images/``, ``intake/intake.json``      the photo folder
features      ``features/database.db``                        intake
matching      ``matching/database.db``, ``matching/pairs.txt``  features
mapping       ``mapping/model/`` (COLMAP, model frame)        matching, intake images
scale         ``sparse/`` (COLMAP, metres, z up),             mapping, intake images
              ``cameras.json``, ``scale/scale.json``
undistort     ``dense/`` (COLMAP dense workspace)             sparse, intake images
dense         ``dense/stereo/*_maps/``                        dense workspace
fusion        ``cloud.ply`` (metres, z up, ground z = 0)      dense workspace
============  ==============================================  =====================================

``report.json`` gathers every stage's numbers.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from phenomvs.errors import PhenoMVSError
from phenomvs.reconstruct.options import ReconstructOptions
from phenomvs.reconstruct.progress import CancelWatch, Progress, StageMeter

STAGES = ("intake", "features", "matching", "mapping", "scale", "undistort", "dense", "fusion")


@dataclass(frozen=True)
class ReconstructionResult:
    """Paths of the outputs and the report (JSON-able dict, also in ``report_path``)."""

    out_dir: Path
    cloud_path: Path
    sparse_dir: Path
    cameras_path: Path
    report_path: Path
    report: dict


class _Context:
    """What the stages share: folders, options, progress and cancellation."""

    def __init__(self, photo_dir: Path, out_dir: Path, options: ReconstructOptions, progress: Progress,
                 watch: CancelWatch) -> None:
        self.photo_dir, self.out_dir, self.options = Path(photo_dir), Path(out_dir), options
        self.progress, self.watch = progress, watch

    @property
    def token(self):
        return self.watch.token

    def intake_result(self):
        from phenomvs.reconstruct.intake import IntakeResult

        path = self.out_dir / "intake" / "intake.json"
        if not path.exists():
            raise PhenoMVSError(f"{path}: missing; run the intake stage first")
        return IntakeResult.load(path)

    def need(self, path: Path, stage: str) -> Path:
        if not path.exists():
            raise PhenoMVSError(f"{path}: missing; run the {stage} stage first")
        return path


# ----------------------------------------------------------------------------- stages


def stage_intake(ctx: _Context) -> dict:
    from phenomvs.reconstruct.intake import intake

    o = ctx.options
    result = intake(ctx.photo_dir, ctx.out_dir / "intake", o.working_size, o.blur_ratio, o.min_photos)
    return {"photos_found": len(result.photos) + len(result.rejected), "photos_used": len(result.photos),
            "rejected": [{"photo": r.source, "reason": r.reason} for r in result.rejected],
            "groups": {g or ".": len(p) for g, p in result.groups().items()},
            "focal_sources": sorted({p.focal_source for p in result.photos}),
            "cameras": len({p.camera_key for p in result.photos})}


def stage_features(ctx: _Context) -> dict:
    from phenomvs.reconstruct.features import extract

    return extract(ctx.intake_result(), ctx.out_dir / "features" / "database.db", ctx.options.max_features,
                   ctx.options.num_threads, ctx.token, ctx.options.feature_size)


def stage_matching(ctx: _Context) -> dict:
    from phenomvs.reconstruct.matching import match

    source = ctx.need(ctx.out_dir / "features" / "database.db", "features")
    work = ctx.out_dir / "matching"
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    shutil.copyfile(source, work / "database.db")
    o = ctx.options
    stats = match(ctx.intake_result(), work / "database.db", work, o.matcher, o.exhaustive_max, o.overlap,
                  o.num_threads, ctx.token)
    if stats["verified_pairs"] == 0:
        raise PhenoMVSError("no two photos match (too little overlap or texture: take photos 10-15 degrees apart "
                            "round the plant, against a textured background)")
    return stats


def stage_mapping(ctx: _Context) -> dict:
    from phenomvs.reconstruct.mapping import map_sparse

    intake = ctx.intake_result()
    database = ctx.need(ctx.out_dir / "matching" / "database.db", "matching")
    _, stats = map_sparse(database, intake.image_dir, ctx.out_dir / "mapping", len(intake.photos), ctx.options.mapper,
                          ctx.options.num_threads, ctx.options.seed, ctx.token)
    registered = stats["registered"]
    names = {p.name for p in intake.photos}
    stats["unregistered"] = sorted(names - _registered_names(ctx.out_dir / "mapping" / "model"))
    if registered < 0.5 * len(intake.photos):
        raise PhenoMVSError(f"only {registered} of {len(intake.photos)} photos could be placed in one model (too little "
                            "overlap between photos; take more photos, closer together, of an unmoving plant)")
    return stats


def stage_scale(ctx: _Context) -> dict:
    import pycolmap

    from phenomvs.reconstruct.mapping import camera_table, model_stats
    from phenomvs.reconstruct.scale import apply_frame, estimate_frame

    o = ctx.options
    intake = ctx.intake_result()
    model = pycolmap.Reconstruction(str(ctx.need(ctx.out_dir / "mapping" / "model", "mapping")))
    frame = estimate_frame(model, intake.image_dir, o.marker_side, o.marker_dictionary, o.marker_height,
                           o.marker_distance, o.scale_factor)
    apply_frame(model, frame.world_from_model)
    sparse = ctx.out_dir / "sparse"
    if sparse.exists():
        shutil.rmtree(sparse)
    sparse.mkdir(parents=True)
    model.write_binary(str(sparse))
    cameras = {"frame": "gravity frame: metres, z up, ground z = 0" if frame.metric and frame.ground
               else "model frame (see scale report)", "metric": frame.metric,
               "pixel_convention": "COLMAP (centre of the top-left pixel at 0.5, 0.5)",
               "images": camera_table(model)}
    (ctx.out_dir / "cameras.json").write_text(json.dumps(cameras, indent=1))
    (ctx.out_dir / "scale").mkdir(exist_ok=True)
    (ctx.out_dir / "scale" / "scale.json").write_text(json.dumps(frame.as_dict(), indent=1))
    stats = frame.as_dict()
    stats["sparse"] = model_stats(model, len(intake.photos))
    return stats


def stage_undistort(ctx: _Context) -> dict:
    from phenomvs.reconstruct.dense import undistort

    if ctx.options.dense == "none":
        return {"skipped": True}
    undistort(ctx.need(ctx.out_dir / "sparse", "scale"), ctx.intake_result().image_dir, ctx.out_dir / "dense",
              ctx.options.dense_size)
    return {"max_image_size": ctx.options.dense_size}


def dense_method(requested: str) -> str:
    import pycolmap

    if requested == "auto":
        return "patch_match" if pycolmap.has_cuda else "sgbm"
    if requested == "patch_match" and not pycolmap.has_cuda:
        raise PhenoMVSError("dense 'patch_match' needs pycolmap built with CUDA; use 'sgbm' on a CPU")
    return requested


def stage_dense(ctx: _Context) -> dict:
    import pycolmap

    from phenomvs.reconstruct.dense import patch_match, region_of_interest, sgbm_depth_maps

    method = dense_method(ctx.options.dense)
    if method == "none":
        return {"skipped": True}
    dense_dir = ctx.need(ctx.out_dir / "dense" / "sparse", "undistort").parent
    frame = json.loads(ctx.need(ctx.out_dir / "scale" / "scale.json", "scale").read_text())
    box = None
    if frame["gravity"] != "none":
        floor_z = ctx.options.marker_height if frame["ground"] and frame["metric"] else None
        box = region_of_interest(pycolmap.Reconstruction(str(dense_dir / "sparse")), floor_z)
    (dense_dir / "roi.json").write_text(json.dumps(None if box is None else box.tolist()))
    if method == "patch_match":
        stats = patch_match(dense_dir)
    else:
        neighbours = ctx.options.dense_neighbours or (4 if len(ctx.intake_result().photos) <= 40 else 2)
        # The box is a radius round the ring's axis: the pairs search the cylinder inside it.
        stats = sgbm_depth_maps(dense_dir, neighbours, box=box, cylinder=True, workers=ctx.options.num_threads,
                                progress=lambda f: ctx.progress("dense", f), should_cancel=ctx.watch.should_cancel)
    stats["region_of_interest"] = None if box is None else box.tolist()
    return stats


def stage_fusion(ctx: _Context) -> dict:
    from phenomvs.cloud.io import write_cloud
    from phenomvs.reconstruct.fusion import fuse

    target = ctx.out_dir / "cloud.ply"
    if ctx.options.dense == "none":
        cloud = _sparse_cloud(ctx.need(ctx.out_dir / "sparse", "scale"))
    else:
        dense_dir = ctx.need(ctx.out_dir / "dense" / "stereo", "dense").parent
        roi = dense_dir / "roi.json"
        box = json.loads(roi.read_text()) if roi.exists() else None
        cloud = fuse(dense_dir, ctx.options.fusion_normal_error, ctx.options.fusion_min_pixels,
                     ctx.options.num_threads, box, ctx.options.fusion_reprojection_error,
                     ctx.options.fusion_check_images)
        (dense_dir / "fused.ply").unlink(missing_ok=True)
    write_cloud(target, cloud)
    lo, hi = cloud.points.min(axis=0), cloud.points.max(axis=0)
    return {"points": int(len(cloud.points)), "bounds_min": lo.tolist(), "bounds_max": hi.tolist()}


STAGE_FUNCTIONS: dict[str, Callable[[_Context], dict]] = {
    "intake": stage_intake, "features": stage_features, "matching": stage_matching, "mapping": stage_mapping,
    "scale": stage_scale, "undistort": stage_undistort, "dense": stage_dense, "fusion": stage_fusion}


# ----------------------------------------------------------------------------- the whole run


def reconstruct(photo_dir: Path, out_dir: Path, options: ReconstructOptions | None = None,
                progress: Callable[[str, float], None] | None = None,
                should_cancel: Callable[[], bool] | None = None) -> ReconstructionResult:
    """Photos of one plant (``photo_dir``, or its subfolders, one per ring) to a metric coloured cloud.

    ``progress(stage, fraction)`` gets the running stage and the fraction (0..1) of the whole run;
    ``should_cancel()`` returning True stops the run with :class:`~phenomvs.reconstruct.progress.Cancelled`
    (a PhenoMVSError). Raises PhenoMVSError with what went wrong and what to do (too few photos,
    too little overlap, no texture ...). ``options.start_stage`` resumes a run in ``out_dir``.
    """
    import pycolmap

    from phenomvs.reconstruct.report import build_report

    options = options or ReconstructOptions()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    first = 0
    if options.start_stage is not None:
        if options.start_stage not in STAGES:
            raise PhenoMVSError(f"start_stage must be one of {', '.join(STAGES)}, got {options.start_stage!r}")
        first = STAGES.index(options.start_stage)
    meter_progress = Progress(progress, list(STAGES[first:]))
    stages: dict[str, dict] = {}
    for stage in STAGES[:first]:
        path = out_dir / "stages" / f"{stage}.json"
        if not path.exists():
            raise PhenoMVSError(f"cannot resume from {options.start_stage}: stage {stage} has not run in {out_dir}")
        stages[stage] = json.loads(path.read_text())
    (out_dir / "stages").mkdir(exist_ok=True)
    previous_level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 2  # COLMAP's INFO lines would drown the progress bar
    try:
        with CancelWatch(should_cancel) as watch:
            ctx = _Context(photo_dir, out_dir, options, meter_progress, watch)
            for stage in STAGES[first:]:
                watch.check()
                meter_progress(stage, 0.0)
                with StageMeter() as meter:
                    try:
                        stats = STAGE_FUNCTIONS[stage](ctx)
                    except PhenoMVSError:
                        raise
                    except Exception as exc:  # noqa: BLE001 - COLMAP signals cancellation and failures alike
                        watch.check()
                        raise PhenoMVSError(f"{stage} failed: {str(exc).splitlines()[0] if str(exc) else exc!r}") \
                            from exc
                watch.check()
                stages[stage] = {"stats": stats, "cost": meter.as_dict()}
                (out_dir / "stages" / f"{stage}.json").write_text(json.dumps(stages[stage], indent=1))
                meter_progress(stage, 1.0)
    finally:
        pycolmap.logging.minloglevel = previous_level
    report = build_report(stages, options)
    report_path = out_dir / "report.json"
    report_path.write_text(json.dumps(report, indent=1))
    return ReconstructionResult(out_dir, out_dir / "cloud.ply", out_dir / "sparse", out_dir / "cameras.json",
                                report_path, report)


def _registered_names(model_dir: Path) -> set[str]:
    import pycolmap

    model = pycolmap.Reconstruction(str(model_dir))
    return {model.image(i).name for i in model.reg_image_ids()}


def _sparse_cloud(model_dir: Path):
    import numpy as np
    import pycolmap

    from phenomvs.cloud.pointcloud import PointCloud

    model = pycolmap.Reconstruction(str(model_dir))
    points = model.points3D
    xyz = np.array([p.xyz for p in points.values()], dtype=np.float64).reshape(-1, 3)
    rgb = np.array([p.color for p in points.values()], dtype=np.float32).reshape(-1, 3) / 255.0
    return PointCloud(xyz, colors=rgb)


#: Points this far below the soil surface (m) are the floor round the pot and the markers, not plant.
BELOW_GROUND = 0.02
#: Gaps (m) bridged when the plant is cut out of a reconstruction. Thin stems come out of multi-view
#: stereo as dotted points (at 640 px a 5 mm stem is a pixel or two wide), so the plant falls apart in
#: pieces several centimetres apart; the dense stage has already cropped the scene to the plant's region,
#: so there is little else to take in by bridging wider gaps than a scanned cloud needs.
ATTACH_DISTANCE = 0.10
#: Where the stem is lost over a longer stretch, whole leaves float 10-15 cm apart (seen on the 30-photo 640 px
#: twin, whose upper stem is 3 px wide): large pieces (a tenth of the core or more) join across this much.
LARGE_ATTACH_DISTANCE = 0.20


def traits_input(out_dir: Path):
    """The cloud the traits stage measures after a reconstruction in ``out_dir``, and how to measure it.

    Returns ``(cloud, MeasureOptions)``. Where the markers gave gravity and the ground (``z = 0`` is
    the soil surface), ``up`` is ``+z`` and the points below the soil (floor, markers) are dropped;
    otherwise ``up`` is ``None`` and the traits stage finds the ground itself.
    """
    from phenomvs.cloud.io import read_cloud
    from phenomvs.cloud.isolate import IsolationOptions
    from phenomvs.pipeline import MeasureOptions

    out_dir = Path(out_dir)
    summary = json.loads((out_dir / "report.json").read_text())["summary"]
    cloud = read_cloud(out_dir / "cloud.ply")
    up = (0.0, 0.0, 1.0) if summary.get("gravity") == "markers" else None
    if summary.get("ground_at_z0"):
        cloud = cloud.select(cloud.points[:, 2] > -BELOW_GROUND)
    return cloud, MeasureOptions(up=up, isolation=IsolationOptions(
        attach_distance=ATTACH_DISTANCE, large_attach_distance=LARGE_ATTACH_DISTANCE))
