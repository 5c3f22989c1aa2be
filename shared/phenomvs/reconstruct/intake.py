"""Image intake: find the photos, read them upright, downscale, reject the unusable ones with a reason.

Photos lie directly in the photo folder or one level of subfolders (each subfolder a group, e.g.
``upper``/``lower`` rings). Every usable photo is written, upright and at the working size, to
``out_dir/images/<group>/<name>.jpg`` (COLMAP ignores the EXIF orientation tag, so the pixels
themselves are turned); its focal length prior in working pixels comes from EXIF.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from phenomvs.errors import PhenoMVSError

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp"}
_EXIF_IFD = 0x8769
_FOCAL_35MM = 0xA405
_ORIENTATION = 0x0112
_MAKE, _MODEL = 0x010F, 0x0110


@dataclass(frozen=True)
class Photo:
    """One accepted photo.

    ``name``: path relative to the intake image folder (``group/file.jpg``, or ``file.jpg``);
    ``source``: the original file; ``width``/``height``: working size (px); ``scale``: working
    pixels per original pixel; ``focal_px``: focal length prior in working pixels;
    ``focal_source``: where the prior came from (``exif``, ``exif_35mm`` or ``default``);
    ``camera_key``: photos with the same key share one COLMAP camera; ``sharpness``: variance
    of the Laplacian of the grey working image.
    """

    name: str
    source: str
    group: str
    width: int
    height: int
    scale: float
    focal_px: float
    focal_source: str
    camera_key: str
    sharpness: float


@dataclass(frozen=True)
class Rejected:
    source: str
    reason: str


@dataclass(frozen=True)
class IntakeResult:
    image_dir: Path
    photos: list[Photo]
    rejected: list[Rejected]

    def groups(self) -> dict[str, list[Photo]]:
        """Photos by group, each group sorted by name (capture order for numbered files)."""
        out: dict[str, list[Photo]] = {}
        for photo in sorted(self.photos, key=lambda p: p.name):
            out.setdefault(photo.group, []).append(photo)
        return out

    def as_dict(self) -> dict:
        return {"image_dir": str(self.image_dir), "photos": [asdict(p) for p in self.photos],
                "rejected": [asdict(r) for r in self.rejected]}

    @classmethod
    def load(cls, path: Path) -> IntakeResult:
        data = json.loads(Path(path).read_text())
        return cls(Path(data["image_dir"]), [Photo(**p) for p in data["photos"]],
                   [Rejected(**r) for r in data["rejected"]])


def list_photos(photo_dir: Path) -> list[tuple[str, Path]]:
    """``(group, path)`` of the image files directly in ``photo_dir`` (group ``""``) or one level below."""
    photo_dir = Path(photo_dir)
    if not photo_dir.is_dir():
        raise PhenoMVSError(f"{photo_dir}: not a folder of photos")
    found = []
    for entry in sorted(photo_dir.iterdir()):
        if entry.is_file() and entry.suffix.lower() in IMAGE_SUFFIXES:
            found.append(("", entry))
        elif entry.is_dir() and not entry.name.startswith("."):
            found += [(entry.name, f) for f in sorted(entry.iterdir())
                      if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES]
    return found


def focal_prior(image: Image.Image, path: Path, width: int, height: int) -> tuple[float, str]:
    """Focal length (pixels of the upright ``width`` x ``height`` image) and where it came from.

    COLMAP's own EXIF reading first (focal length in mm and its sensor-width table), then the
    35 mm equivalent focal length (35 mm along the longer side, as COLMAP reads it), else 1.2 x the longer side
    (COLMAP's default, a ~45 degree field of view).
    """
    import pycolmap

    longer = max(width, height)
    try:
        camera = pycolmap.infer_camera_from_image(str(path))
        if camera.has_prior_focal_length and camera.focal_length > 0:
            return float(camera.focal_length) * longer / max(camera.width, camera.height), "exif"
    except Exception:  # noqa: BLE001 - an EXIF block COLMAP cannot parse is no reason to reject
        pass
    try:
        f35 = float(image.getexif().get_ifd(_EXIF_IFD).get(_FOCAL_35MM) or 0)
    except Exception:  # noqa: BLE001
        f35 = 0.0
    if f35 > 0:
        return f35 / 35.0 * longer, "exif_35mm"  # COLMAP reads the tag this way
    return 1.2 * longer, "default"


def sharpness(gray: np.ndarray) -> float:
    """Variance of the Laplacian of a grey (H, W) uint8 image (larger is sharper)."""
    return float(cv2.Laplacian(gray, cv2.CV_32F).var())


def intake(photo_dir: Path, out_dir: Path, working_size: int = 1600, blur_ratio: float = 0.15,
           min_photos: int = 3) -> IntakeResult:
    """Read, check and downscale the photos of ``photo_dir`` into ``out_dir/images``.

    Rejected (with the reason in the result): unreadable or corrupt files, blank photos (grey
    level standard deviation under 2), exact or near duplicates (same 32 x 32 thumbnail within
    one grey level), and blurred photos (sharpness under ``blur_ratio`` x the median, checked
    from 5 photos on). Writes ``out_dir/intake.json``. Raises PhenoMVSError when fewer than
    ``min_photos`` remain, saying which were rejected.
    """
    out_dir = Path(out_dir)
    image_dir = out_dir / "images"
    if image_dir.exists():
        shutil.rmtree(image_dir)
    image_dir.mkdir(parents=True)
    candidates = list_photos(photo_dir)
    if not candidates:
        raise PhenoMVSError(f"{photo_dir}: no photos (.jpg, .png, .tif) in it or its subfolders")
    rejected: list[Rejected] = []
    accepted: list[tuple[Photo, np.ndarray]] = []
    seen_hashes: dict[str, str] = {}
    thumbs: list[tuple[np.ndarray, str]] = []
    for group, path in candidates:
        try:
            with Image.open(path) as raw:
                raw.load()
                exif_orientation = raw.getexif().get(_ORIENTATION, 1)
                upright = ImageOps.exif_transpose(raw).convert("RGB")
                original_w, original_h = upright.size
                camera_id = f"{raw.getexif().get(_MAKE, '')}|{raw.getexif().get(_MODEL, '')}"
                focal, focal_source = focal_prior(raw, path, original_w, original_h)
        except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
            rejected.append(Rejected(str(path), f"unreadable: {str(exc).splitlines()[0] if str(exc) else 'corrupt'}"))
            continue
        rgb = np.asarray(upright)
        digest = hashlib.sha1(rgb.tobytes()).hexdigest()
        if digest in seen_hashes:
            rejected.append(Rejected(str(path), f"duplicate of {seen_hashes[digest]}"))
            continue
        seen_hashes[digest] = str(path)
        gray_full = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        if float(gray_full.std()) < 2.0:
            rejected.append(Rejected(str(path), "blank: no texture (uniform grey levels)"))
            continue
        thumb = cv2.resize(gray_full, (32, 32), interpolation=cv2.INTER_AREA).astype(np.float32)
        twin = next((src for t, src in thumbs if float(np.abs(t - thumb).mean()) < 1.0), None)
        if twin is not None:
            rejected.append(Rejected(str(path), f"near duplicate of {twin}"))
            continue
        thumbs.append((thumb, str(path)))
        scale = 1.0
        if working_size and max(original_w, original_h) > working_size:
            scale = working_size / max(original_w, original_h)
        width, height = round(original_w * scale), round(original_h * scale)
        if scale != 1.0:
            rgb = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if scale != 1.0 else gray_full
        name = f"{group}/{path.stem}.jpg" if group else f"{path.stem}.jpg"
        focal_px = focal * scale
        key = f"{camera_id}|{width}x{height}|{focal_px:.1f}"
        photo = Photo(name=name, source=str(path), group=group, width=width, height=height, scale=scale,
                      focal_px=focal_px, focal_source=focal_source, camera_key=key, sharpness=sharpness(gray))
        target = image_dir / name
        target.parent.mkdir(parents=True, exist_ok=True)
        if scale == 1.0 and exif_orientation in (None, 1) and path.suffix.lower() in (".jpg", ".jpeg"):
            shutil.copyfile(path, target)  # already upright at the working size: keep the bytes
        else:
            cv2.imwrite(str(target), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
        accepted.append((photo, gray))
    photos = [p for p, _ in accepted]
    if len(photos) >= 5 and blur_ratio > 0:
        median = float(np.median([p.sharpness for p in photos]))
        kept = []
        for photo in photos:
            if photo.sharpness < blur_ratio * median:
                rejected.append(Rejected(photo.source, f"blurred: sharpness {photo.sharpness:.1f} is under "
                                                       f"{blur_ratio:g} x the set's median {median:.1f}"))
                (image_dir / photo.name).unlink()
            else:
                kept.append(photo)
        photos = kept
    result = IntakeResult(image_dir, photos, rejected)
    (out_dir / "intake.json").write_text(json.dumps(result.as_dict(), indent=1))
    if len(photos) < min_photos:
        why = "; ".join(f"{Path(r.source).name}: {r.reason}" for r in rejected[:5])
        raise PhenoMVSError(f"only {len(photos)} usable photo(s) of {len(candidates)} (need at least {min_photos}; "
                            f"take 30 or more around the plant, overlapping)" + (f"; rejected {why}" if why else ""))
    return result
