"""The stages of a service job, their options (with the JSON schema the API publishes) and how each runs.

A job runs an ordered list of stages on one capture. Each stage is a plain function of a
:class:`StageContext`: its inputs are files (the capture's uploads, and the outputs of the stages
before it, each in ``workdir/<stage>/``), its outputs are files in ``workdir/<its name>/`` plus,
for the measuring stages, a TRAITS.md result. Nothing here knows about the database, Celery or
HTTP; the worker turns a :class:`StageOutput` into artifacts and observations.

| stage         | needs                      | writes                                                  |
|---------------|----------------------------|---------------------------------------------------------|
| `reconstruct` | photos (capture uploads)   | `cloud.ply` (metres, z up), sparse model, cameras, report |
| `traits`      | a cloud: `reconstruct`'s or the uploaded one | `traits.json`, `plant.ply`, skeleton, `plant.png` |
| `fruit`       | one or two fruit clouds: uploaded, or `reconstruct`'s poses | `fruit.json`, `fruit.ply`     |

A plant's image groups (upper and lower ring) go into one joint reconstruction. A picked fruit's
groups are its poses (pedicle up, then pedicle to the front, in the order of their names): the fruit
was turned on the table between them, so each is reconstructed on its own into `fruit_pose_<n>.ply`.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from phenomvs.errors import PhenoMVSError
from phenomvs.reconstruct.options import ReconstructOptions as CoreReconstructOptions  # light: no pycolmap

#: Every stage a job may run, in pipeline order.
JOB_STAGES = ("reconstruct", "traits", "fruit")
#: The cloud of a fruit capture's n-th pose (from 1), as the reconstruction of its photos writes it.
FRUIT_POSE_CLOUD = "fruit_pose_{}.ply"

CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".txt", ".csv", ".pts", ".las", ".laz")
#: The rig path's cloud with the support pole removed, as a reconstruct stage stores it.
RIG_POLE_FREE = "cloud_without_pole.ply"


class CanceledError(PhenoMVSError):
    """The job was canceled while a stage ran; the stage stopped at its next check."""


class _Options(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ReconstructOptions(_Options):
    """The options of :class:`phenomvs.reconstruct.ReconstructOptions` a job may set (lengths in mm here)."""

    working_size: int = Field(CoreReconstructOptions.working_size, ge=0, le=8000, description="longer image side the photos are scaled to (px; "
                                                               "0 keeps the size)")
    dense_size: int = Field(CoreReconstructOptions.dense_size, ge=200, le=8000,
                            description="longer side of the depth maps (px)")
    matcher: Literal["auto", "exhaustive", "ring", "sequential"] = Field(
        "auto", description="auto: exhaustive for small sets, else neighbours in each ring with loop closure")
    mapper: Literal["incremental", "global"] = "incremental"
    dense: Literal["auto", "sgbm", "patch_match", "none"] = Field(
        "auto", description="auto: COLMAP's PatchMatch on a CUDA machine, else semi-global matching on the CPU")
    marker_size_mm: float = Field(40.0, gt=0, le=1000, description="side of the printed ArUco markers")
    marker_height_mm: float = Field(0.0, ge=-1000, le=1000, description="height of the markers above the soil "
                                                                        "surface (negative: on the floor)")
    scale_factor: float | None = Field(None, gt=0, description="metres per model unit, when no markers are seen")
    rig: dict | None = Field(None, description="calibrated cameras: the content of a PhenoMVS rig file as JSON "
                             "(format, cameras or turntable; docs/rig.md). Given, the photos are not posed by "
                             "structure from motion: silhouettes are carved with these cameras (a fixed rig or "
                             "a turntable); each camera names its photo")
    rig_voxel_mm: float = Field(4.0, ge=1, le=50, description="finest voxel of the carving on the rig path (mm)")

    @field_validator("rig")
    @classmethod
    def _a_valid_rig(cls, value: dict | None) -> dict | None:
        if value is not None:
            rig_from_options(value)
        return value

    def core(self):
        """These options as :class:`phenomvs.reconstruct.ReconstructOptions` (metres)."""
        return CoreReconstructOptions(working_size=self.working_size, dense_size=self.dense_size,
                                      matcher=self.matcher, mapper=self.mapper, dense=self.dense,
                                      marker_side=self.marker_size_mm / 1000,
                                      marker_height=self.marker_height_mm / 1000, scale_factor=self.scale_factor)


def rig_from_options(value: dict):
    """The :class:`phenomvs.rig.Rig` of a job's ``reconstruct.rig`` option; a bad one raises ValueError saying why."""
    from phenomvs.rig.io import rig_from_dict
    from phenomvs.rig.validate import check_rig

    try:
        rig = rig_from_dict(value, "rig")
        check_rig(rig)
    except PhenoMVSError as exc:
        raise ValueError(str(exc)) from None
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:  # a field of the wrong shape
        raise ValueError(f"rig: not a valid rig description ({type(exc).__name__}: {exc})") from None
    return rig


class TraitsOptions(_Options):
    up: Literal["auto"] | tuple[float, float, float] = Field(
        "auto", description="up direction in the cloud's frame, or 'auto' to find it from the ground")
    labels_field: str | None = Field(None, max_length=64, pattern=r"^[A-Za-z_][A-Za-z0-9_]*$",
                                     description="per-point field of the user's organ labels")
    skeleton_method: Literal["levelset", "l1medial"] = "levelset"
    organs: bool = Field(True, description="segment stem, leaves and fruit and measure them")


class JobOptions(_Options):
    """Options of a job, one section a stage; every field has a default."""

    reconstruct: ReconstructOptions = ReconstructOptions()
    traits: TraitsOptions = TraitsOptions()


def options_schema() -> dict:
    """The JSON schema of :class:`JobOptions` (what ``GET /options`` serves); a fresh copy each call."""
    return copy.deepcopy(_options_schema())


@functools.cache
def _options_schema() -> dict:
    return JobOptions.model_json_schema()  # some milliseconds: built once a process


def parse_options(raw: dict | None) -> JobOptions:
    """Validate job options; a bad value raises :class:`PhenoMVSError` naming the field and the problem."""
    try:
        return JobOptions.model_validate(raw or {})
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'options'}: {e['msg']}" for e in exc.errors())
        raise PhenoMVSError(f"invalid job options: {problems}") from None


def default_stages(source: str, kind: str = "plant") -> list[str]:
    """The stages a capture needs: photos are reconstructed first; fruit captures get fruit traits."""
    measure = "fruit" if kind == "fruit" else "traits"
    return ["reconstruct", measure] if source == "photos" else [measure]


def check_stages(stages: list[str], source: str) -> list[str]:
    """Validate a requested stage list for a capture's ``source`` (``photos`` or ``cloud``)."""
    if not stages:
        raise PhenoMVSError("a job needs at least one stage")
    unknown = [s for s in stages if s not in JOB_STAGES]
    if unknown:
        raise PhenoMVSError(f"unknown stage(s) {unknown}; stages are {list(JOB_STAGES)}")
    if len(set(stages)) != len(stages):
        raise PhenoMVSError(f"stage listed twice in {stages}")
    order = [JOB_STAGES.index(s) for s in stages]
    if order != sorted(order):
        raise PhenoMVSError(f"stages out of order: {stages}; the order is {list(JOB_STAGES)}")
    if "reconstruct" in stages and source != "photos":
        raise PhenoMVSError("'reconstruct' needs a photo capture; this capture is a point cloud")
    # A photo capture without 'reconstruct' is a rerun that reuses an earlier reconstruction;
    # the traits stage says so clearly if there is none (see stage_cloud).
    return stages


Progress = Callable[[float], None]


@dataclass
class StageContext:
    """What a stage gets: its inputs, where to write, its options and two callbacks.

    ``workdir/<stage>/`` holds the finished outputs of earlier stages; a stage writes its own into
    ``output`` (by default ``workdir/<stage>/``; the worker passes a temporary folder that it renames
    when the stage has completed, so a stage killed midway leaves nothing under the final name).
    """

    inputs: Path  # the capture's uploads: photos (in group sub-folders) or one cloud file
    workdir: Path
    options: JobOptions
    kind: Literal["plant", "fruit"] = "plant"  # the capture's: a fruit's photo groups are poses, not rings
    output: Path | None = None
    progress: Progress = lambda fraction: None
    should_cancel: Callable[[], bool] = lambda: False

    def output_dir(self, stage: str) -> Path:
        folder = self.output or self.workdir / stage
        folder.mkdir(parents=True, exist_ok=True)
        return folder

    def check_canceled(self) -> None:
        if self.should_cancel():
            raise CanceledError("the job was canceled")


@dataclass
class StageOutput:
    files: list[Path] = field(default_factory=list)
    result: dict | None = None  # the TRAITS.md result object of a measuring stage


def run_stage(name: str, context: StageContext) -> StageOutput:
    """Run stage ``name``; raises :class:`PhenoMVSError` (bad input) or :class:`CanceledError`."""
    runners = {"reconstruct": _reconstruct, "traits": _traits, "fruit": _fruit}
    if name not in runners:
        raise PhenoMVSError(f"unknown stage {name!r}")
    context.check_canceled()
    output = runners[name](context)
    context.progress(1.0)
    return output


def _reconstruct(context: StageContext) -> StageOutput:
    options = context.options.reconstruct
    if options.rig is not None:
        return _reconstruct_rig(context)
    if context.kind == "fruit":
        return _reconstruct_fruit_poses(context)
    from phenomvs.reconstruct import reconstruct  # heavy (pycolmap): imported when a job needs it

    out = context.output_dir("reconstruct")
    result = reconstruct(context.inputs, out, options.core(),
                         progress=lambda stage, fraction: context.progress(fraction),
                         should_cancel=context.should_cancel)
    return StageOutput(files=[p for p in (result.cloud_path, result.cameras_path, result.report_path) if p.is_file()])


def _reconstruct_fruit_poses(context: StageContext) -> StageOutput:
    """Each pose of a picked fruit (one image group each, in name order) reconstructed on its own."""
    import cv2

    from phenomvs.reconstruct import reconstruct
    from phenomvs.reconstruct.scale import detect_in_image

    def refusal(pose: Path, why: str) -> PhenoMVSError:
        return PhenoMVSError(f"the photos of pose {pose.name!r} {why}: no metric scale: place the printed markers "
                             "(phenomvs markers) on the table beside the fruit, or set reconstruct.scale_factor")

    def shows_a_marker(photo: Path) -> bool:
        image = cv2.imread(str(photo), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
        return image is not None and bool(detect_in_image(image, options.marker_dictionary))

    poses = sorted(p for p in Path(context.inputs).iterdir() if p.is_dir())
    if not 1 <= len(poses) <= 2:
        raise PhenoMVSError(f"a fruit's photos come in one or two image groups, one per pose (pedicle up, then "
                            f"pedicle to the front), found {len(poses)}")
    options = context.options.reconstruct.core()
    if options.scale_factor is None:
        # Checked before any pose is reconstructed (minutes that could only end in the refusal below); any() stops
        # at the first photo with a marker, usually the first photo.
        for pose in poses:
            if not any(shows_a_marker(p) for p in sorted(pose.rglob("*")) if p.is_file()):
                raise refusal(pose, "show no printed marker")
    out = context.output_dir("reconstruct")
    files = []
    for n, pose in enumerate(poses, 1):
        result = reconstruct(pose, out / pose.name, options,
                             progress=lambda stage, fraction, n=n: context.progress((n - 1 + fraction) / len(poses)),
                             should_cancel=context.should_cancel)
        if not result.report.get("summary", {}).get("metric"):
            # Fruit diameters in arbitrary units would be stored as millimetres: refuse rather than mislead.
            raise refusal(pose, "gave no metric scale")
        cloud = out / FRUIT_POSE_CLOUD.format(n)
        result.cloud_path.replace(cloud)
        report = result.report_path.replace(out / f"report_pose_{n}.json")
        files += [cloud, report]
    return StageOutput(files=files)


def _reconstruct_rig(context: StageContext) -> StageOutput:
    """The calibrated-camera path: the capture's photos, by name, to the cameras of the ``rig`` option."""
    from phenomvs.rig.pipeline import RigOptions, reconstruct_rig

    options = context.options.reconstruct
    out = context.output_dir("reconstruct")
    photos = _flat_photo_folder(context.inputs, out / "photos")

    def progress(stage: str, fraction: float) -> None:
        context.check_canceled()  # the carving has no cancel hook of its own; its progress calls are frequent
        context.progress(fraction)

    result = reconstruct_rig(photos, rig_from_options(options.rig), out,
                             RigOptions(voxel=options.rig_voxel_mm / 1000, traits=False), progress=progress)
    # Renamed: a job's artifacts have one name each, and the traits stage writes the isolated plant.ply.
    pole_free = result.plant_path.rename(out / RIG_POLE_FREE)
    return StageOutput(files=[result.cloud_path, pole_free, result.rig_path, result.report_path])


def _flat_photo_folder(inputs: Path, folder: Path) -> Path:
    """The uploaded photos (in group sub-folders) linked side by side in ``folder``: a rig names photos, not groups."""
    folder.mkdir(parents=True, exist_ok=True)
    seen: dict[str, Path] = {}
    for photo in sorted(p for p in Path(inputs).rglob("*") if p.is_file() or p.is_symlink()):
        if photo.name in seen:
            raise PhenoMVSError(f"two photos are named {photo.name} ({seen[photo.name].parent.name}/ and "
                                f"{photo.parent.name}/): a rig pairs photos with cameras by name")
        seen[photo.name] = photo
        (folder / photo.name).symlink_to(photo.resolve())
    return folder


def _measured_cloud(context: StageContext):
    """The cloud the traits stage reads and its measure options: the reconstruction's, else the uploaded one."""
    from phenomvs.cloud.io import read_cloud
    from phenomvs.pipeline.plant import MeasureOptions

    options = context.options.traits
    chosen = {"labels_field": options.labels_field, "organs": options.organs,
              "skeleton_method": options.skeleton_method}
    reconstruction = context.workdir / "reconstruct"
    if (reconstruction / "rig.yaml").is_file():  # the calibrated-camera path
        from phenomvs.rig.pipeline import traits_input as rig_traits_input

        cloud, measure = rig_traits_input(reconstruction, plant_file=RIG_POLE_FREE)
        return cloud, replace(measure, **chosen)
    if (reconstruction / "cloud.ply").is_file():
        from phenomvs.reconstruct.pipeline import traits_input

        cloud, measure = traits_input(reconstruction)
        return cloud, replace(measure, **chosen)
    up = None if options.up == "auto" else tuple(options.up)
    return read_cloud(stage_cloud(context)), MeasureOptions(up=up, **chosen)


def uploaded_clouds(context: StageContext) -> list[Path]:
    """The capture's uploaded cloud files, in upload order (the inputs are one file or a folder of them)."""
    if context.inputs.is_file():
        return [context.inputs]
    if not context.inputs.is_dir():
        return []
    return sorted(p for p in context.inputs.rglob("*") if p.suffix.lower() in CLOUD_SUFFIXES)


def reconstructed_poses(context: StageContext) -> list[Path]:
    """The clouds of a fruit's poses written by the reconstruction of its photos, in pose order."""
    reconstruction = context.workdir / "reconstruct"
    return [path for n in (1, 2) if (path := reconstruction / FRUIT_POSE_CLOUD.format(n)).is_file()]


def stage_cloud(context: StageContext) -> Path:
    """The uploaded cloud of a cloud capture."""
    clouds = uploaded_clouds(context)
    if not clouds:
        raise PhenoMVSError("no point cloud to measure: reconstruct the photos first or upload a cloud")
    return clouds[0]


def _traits(context: StageContext) -> StageOutput:
    from phenomvs.pipeline.outputs import write_plant_outputs
    from phenomvs.pipeline.plant import STAGES, measure_plant

    cloud, measure_options = _measured_cloud(context)

    def progress(stage: str, fraction: float) -> None:
        context.check_canceled()
        context.progress(min(fraction, (STAGES.index(stage) + 1) / len(STAGES)) * 0.95)

    measurement = measure_plant(cloud, measure_options, progress=progress)
    files = write_plant_outputs(context.output_dir("traits"), measurement)
    return StageOutput(files=files, result=measurement.result)


def _fruit(context: StageContext) -> StageOutput:
    from phenomvs.cloud.io import read_cloud
    from phenomvs.fruit import measure_fruit
    from phenomvs.fruit.outputs import write_fruit_outputs

    clouds = uploaded_clouds(context) or reconstructed_poses(context)
    if not 1 <= len(clouds) <= 2:
        raise PhenoMVSError(f"a fruit capture needs one or two clouds (pedicle up, then pedicle to the front), "
                            f"found {len(clouds)}: upload them, or reconstruct the photos of the poses first")
    context.progress(0.1)
    measurement = measure_fruit(*(read_cloud(path) for path in clouds), names=tuple(p.name for p in clouds))
    files = write_fruit_outputs(context.output_dir("fruit"), measurement)
    return StageOutput(files=files, result=measurement.result)
