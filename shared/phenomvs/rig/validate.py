"""Check a rig and pair its cameras with the photos of a folder, with errors a person can act on."""

from __future__ import annotations

import fnmatch
from pathlib import Path

import numpy as np

from phenomvs.errors import PhenoMVSError
from phenomvs.rig.model import Camera, Rig, check_model, check_rotation

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


def check_rig(rig: Rig) -> dict:
    """Validate every camera (rotation, model, size, focal length) and summarise the rig.

    Returns ``{cameras, models, image_sizes, centre_of_views, radius_m, up}`` (metres).
    """
    if len(rig) == 0:
        raise PhenoMVSError("the rig has no cameras")
    for cam in rig:
        what = f"camera {cam.name}"
        check_rotation(cam.rotation, what)
        check_model(cam.model, cam.distortion, what)
        if cam.width < 1 or cam.height < 1:
            raise PhenoMVSError(f"{what}: image size {cam.width}x{cam.height} must be positive")
        if not (cam.fx > 0 and cam.fy > 0) or not np.all(np.isfinite([cam.cx, cam.cy])):
            raise PhenoMVSError(f"{what}: focal lengths must be positive and the principal point finite")
        if not np.all(np.isfinite(cam.translation)):
            raise PhenoMVSError(f"{what}: translation must be finite")
    target = view_centre(rig)
    distances = np.linalg.norm(rig.centres - target, axis=1)
    return {
        "cameras": len(rig),
        "names": rig.names,
        "models": sorted({c.model for c in rig}),
        "image_sizes": sorted({f"{c.width}x{c.height}" for c in rig}),
        "centre_of_views_m": target.round(4).tolist(),
        "distance_to_centre_m": [round(float(distances.min()), 4), round(float(distances.max()), 4)],
        "up": None if rig.up is None else rig.up.round(4).tolist(),
        "up_from_cameras": up_from_cameras(rig).round(4).tolist(),
    }


def view_centre(rig: Rig) -> np.ndarray:
    """(3,) the point closest (least squares) to every camera's optical axis: what the rig looks at."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for cam in rig:
        d = cam.axis
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ cam.centre
    if np.linalg.cond(A) > 1e8:
        return rig.centres.mean(axis=0)
    return np.linalg.solve(A, b)


def up_from_cameras(rig: Rig) -> np.ndarray:
    """(3,) unit up direction: minus the mean image-down axis (camera ``y``) of the cameras.

    Right for cabinets and turntables whose cameras are mounted upright (not rolled by 90 degrees).
    """
    down = np.mean([cam.rotation[1] for cam in rig], axis=0)
    n = np.linalg.norm(down)
    if n < 0.3:
        raise PhenoMVSError("cannot tell up from the cameras (their image axes disagree); give 'up' in the rig file")
    return -down / n


def list_images(photo_dir: Path, select: str | None = None) -> list[Path]:
    photo_dir = Path(photo_dir)
    if not photo_dir.is_dir():
        raise PhenoMVSError(f"{photo_dir}: not a folder of photos")
    files = sorted(p for p in photo_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if select:
        files = [p for p in files if fnmatch.fnmatch(p.name, select)]
    if not files:
        raise PhenoMVSError(f"{photo_dir}: no photos{f' matching {select!r}' if select else ''} "
                            f"({', '.join(IMAGE_SUFFIXES)})")
    return files


def assign_photos(rig: Rig, photo_dir: Path, select: str | None = None) -> list[tuple[Camera, Path]]:
    """Pair each photo of ``photo_dir`` (those matching the glob ``select``) with its camera.

    A camera's ``photo`` pattern (default ``NAME.*``) names its photo; cameras without a photo are
    left out (a rig may have more cameras than a capture). Raises when a photo has no camera, a
    camera's pattern matches two photos, or a photo's size differs from its camera's.
    """
    from PIL import Image

    files = list_images(photo_dir, select)
    pairs, owner = [], {}
    for cam in rig:
        pattern = cam.photo or f"{cam.name}.*"
        hits = [p for p in files if fnmatch.fnmatch(p.name, pattern)]
        if len(hits) > 1:
            raise PhenoMVSError(f"camera {cam.name}: its photo pattern {pattern!r} matches {len(hits)} photos "
                                f"({hits[0].name}, {hits[1].name}, ...); make it name one")
        if hits:
            if hits[0] in owner:
                raise PhenoMVSError(f"photo {hits[0].name} matches cameras {owner[hits[0]]} and {cam.name}")
            owner[hits[0]] = cam.name
            pairs.append((cam, hits[0]))
    orphans = [p.name for p in files if p not in owner]
    if orphans:
        raise PhenoMVSError(f"no camera for photo {orphans[0]}" + (f" and {len(orphans) - 1} more" if len(orphans) > 1
                            else "") + ": add it to the rig, or choose the photos with a pattern (--photos)")
    for cam, path in pairs:
        try:
            with Image.open(path) as im:
                size = im.size
        except Exception:
            raise PhenoMVSError(f"{path.name}: cannot be read as an image") from None
        if size != (cam.width, cam.height):
            raise PhenoMVSError(f"{path.name}: photo is {size[0]}x{size[1]} but camera {cam.name} is calibrated for "
                                f"{cam.width}x{cam.height}; use the original, unscaled photos")
    if len(pairs) < 2:
        raise PhenoMVSError(f"{photo_dir}: only {len(pairs)} photo pairs with a rig camera; at least 2 are needed")
    return pairs
