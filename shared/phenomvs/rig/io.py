"""Read and write camera rigs: PhenoMVS YAML/JSON, COLMAP text models, HALCON calibration files.

PhenoMVS rig file (YAML or JSON, the same keys; also in ``docs/rig.md``)::

    format: phenomvs-rig          # required
    version: 1
    units: metres                 # poses are in metres
    up: [0, 0, 1]                 # optional: the world's up direction
    cameras:                      # a fixed rig ...
      - name: cam01
        photo: "*-cam_01.png"     # file name or glob pattern of its photo (default: NAME.*)
        width: 1080               # image size, pixels
        height: 1920
        fx: 3639.6                # focal lengths, pixels
        fy: 3644.8
        cx: 536.1                 # principal point; the top-left pixel's centre is (0.5, 0.5)
        cy: 921.9
        model: division           # pinhole | opencv | division
        distortion: {k: -0.0244}  # opencv: {k1, k2, p1, p2, k3}; division: {k} (normalised coordinates)
        rotation: [[...], [...], [...]]   # world -> camera, x_cam = R x_world + t
        translation: [x, y, z]            # metres
    turntable:                    # ... or one camera and a turntable (instead of cameras:)
      camera: {same keys as a camera above, pose at angle 0}
      axis: [0, 0, 1]             # rotation axis (world), right-handed
      centre: [0, 0, 0]           # a point on the axis, metres
      angles_deg: [0, 30, 60]     # turntable angle of each photo
      photos: [a.jpg, b.jpg, c.jpg]

HALCON (``read_halcon_dir``): one ``<name>_param.dat`` (area-scan division model: ``Focus``, ``Kappa``,
``Sx``, ``Sy``, ``Cx``, ``Cy``, ``ImageWidth``, ``ImageHeight``; ``Kappa`` in 1/m^2 on the sensor, so
the dimensionless ``k = Kappa * Focus^2``) and one ``<name>_pose.dat`` (``f CODE``, ``r A B C``,
``t X Y Z``) per camera. Pose type codes (HALCON's ``create_pose``): ``CODE = transform + rotation``
with transform 0 = ``Rp+T``, 8 = ``R(p-T)`` and rotation 0 = ``gba`` (``R = Rx(A) Ry(B) Rz(C)``),
2 = ``abg`` (``R = Rz(C) Ry(B) Rx(A)``), 4 = Rodrigues vector; angles in degrees; codes with the
``coordinate_system`` view (+16) are refused. HALCON's pixel centre of the top-left pixel is (0, 0):
0.5 is added to ``Cx, Cy``. The MaxiMarvin poses map **camera to world** (the pose of the camera in
the calibration-plate frame): checked by carving the human masks of 11 views, where only this
reading gives a hull whose projections cover the masks (``tests/test_rig_real.py``).

COLMAP (``read_colmap_text``): ``cameras.txt`` (models SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL,
OPENCV) and ``images.txt`` (quaternion ``QW QX QY QZ`` and ``TX TY TZ``, world to camera). COLMAP
already uses the +0.5 pixel-centre convention. The model's units are kept (metres only if it is metric).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from phenomvs.errors import PhenoMVSError
from phenomvs.rig.model import (
    MODELS,
    Camera,
    Rig,
    Turntable,
    axis_angle,
    check_model,
    check_rotation,
    rotation_x,
    rotation_y,
    rotation_z,
)

FORMAT = "phenomvs-rig"


# ------------------------------------------------------------------ PhenoMVS YAML / JSON


def camera_to_dict(cam: Camera) -> dict:
    out = {"name": cam.name}
    if cam.photo is not None:
        out["photo"] = cam.photo
    out.update(width=int(cam.width), height=int(cam.height), fx=float(cam.fx), fy=float(cam.fy),
               cx=float(cam.cx), cy=float(cam.cy), model=cam.model,
               distortion={k: float(v) for k, v in cam.distortion.items()},
               rotation=[[float(v) for v in row] for row in cam.rotation],
               translation=[float(v) for v in cam.translation])
    return out


def rig_to_dict(rig: Rig | Turntable) -> dict:
    out: dict = {"format": FORMAT, "version": 1, "units": "metres"}
    if rig.up is not None:
        out["up"] = [float(v) for v in rig.up]
    if isinstance(rig, Turntable):
        out["turntable"] = {"camera": camera_to_dict(rig.camera), "axis": [float(v) for v in rig.axis],
                            "centre": [float(v) for v in rig.centre],
                            "angles_deg": [float(a) for a in rig.angles_deg]}
        if rig.photos is not None:
            out["turntable"]["photos"] = list(rig.photos)
    else:
        out["cameras"] = [camera_to_dict(c) for c in rig.cameras]
    return out


def write_rig(path: str | Path, rig: Rig | Turntable) -> Path:
    """Write a rig as YAML (``.yaml``/``.yml``) or JSON (``.json``)."""
    path = Path(path)
    data = rig_to_dict(rig)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".json":
        path.write_text(json.dumps(data, indent=1) + "\n")
    elif path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        path.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=200))
    else:
        raise PhenoMVSError(f"{path}: rig files end in .yaml, .yml or .json")
    return path


def camera_from_dict(data: dict, what: str) -> Camera:
    if not isinstance(data, dict):
        raise PhenoMVSError(f"{what}: a camera must be a mapping of keys (name, width, height, fx, ...)")
    missing = [k for k in ("width", "height", "fx", "fy", "cx", "cy", "rotation", "translation") if k not in data]
    name = str(data.get("name", what))
    if missing:
        raise PhenoMVSError(f"{what} ({name}): missing {', '.join(missing)}")
    model = str(data.get("model", "pinhole"))
    distortion = data.get("distortion") or {}
    if not isinstance(distortion, dict):
        raise PhenoMVSError(f"{what} ({name}): distortion must be a mapping of coefficient names to numbers")
    try:
        rotation = np.asarray(data["rotation"], dtype=np.float64)
        translation = np.asarray(data["translation"], dtype=np.float64)
        numbers = {k: float(data[k]) for k in ("fx", "fy", "cx", "cy")}
        width, height = int(data["width"]), int(data["height"])
        distortion = {str(k): float(v) for k, v in distortion.items()}
    except (TypeError, ValueError):
        raise PhenoMVSError(f"{what} ({name}): intrinsics, size and pose must be numbers") from None
    if rotation.shape != (3, 3) or translation.shape != (3,):
        raise PhenoMVSError(f"{what} ({name}): rotation must be 3x3 and translation 3 numbers")
    check_model(model, distortion, f"{what} ({name})")
    check_rotation(rotation, f"{what} ({name})")
    return Camera(name=name, width=width, height=height, rotation=rotation, translation=translation,
                  model=model, distortion=distortion, photo=data.get("photo"), **numbers)


def rig_from_dict(data: dict, source: str = "") -> Rig:
    """A :class:`Rig` from the parsed file (a turntable is expanded to one camera per photo)."""
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise PhenoMVSError(f"{source or 'rig'}: not a PhenoMVS rig file (needs 'format: {FORMAT}')")
    up = data.get("up")
    if "turntable" in data:
        tt = data["turntable"]
        for key in ("camera", "axis", "centre", "angles_deg"):
            if key not in tt:
                raise PhenoMVSError(f"{source}: turntable needs '{key}'")
        table = Turntable(camera=camera_from_dict(tt["camera"], "turntable camera"),
                          axis=np.asarray(tt["axis"], dtype=np.float64), centre=np.asarray(tt["centre"], dtype=np.float64),
                          angles_deg=tuple(float(a) for a in tt["angles_deg"]),
                          photos=tuple(tt["photos"]) if tt.get("photos") is not None else None, up=up)
        rig = table.expand()
        return Rig(rig.cameras, up=rig.up, source=source)
    cams = data.get("cameras")
    if not cams:
        raise PhenoMVSError(f"{source}: rig file has neither 'cameras' nor 'turntable'")
    cameras = tuple(camera_from_dict(c, f"camera {i}") for i, c in enumerate(cams))
    names = [c.name for c in cameras]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise PhenoMVSError(f"{source}: camera names must be unique, repeated: {', '.join(dupes)}")
    return Rig(cameras, up=up, source=source)


def read_rig(path: str | Path) -> Rig:
    """Read a rig: a PhenoMVS ``.yaml``/``.json`` file, a HALCON folder or a COLMAP text model folder."""
    path = Path(path)
    if not path.exists():
        raise PhenoMVSError(f"{path}: no such rig file or folder")
    if path.is_dir():
        if list(path.glob("*_param.dat")):
            return read_halcon_dir(path)
        if (path / "cameras.txt").exists() and (path / "images.txt").exists():
            return read_colmap_text(path)
        raise PhenoMVSError(f"{path}: folder holds neither HALCON *_param.dat/*_pose.dat nor COLMAP "
                            "cameras.txt/images.txt")
    text = path.read_text()
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as exc:  # yaml and json raise many kinds
        raise PhenoMVSError(f"{path}: cannot parse the rig file ({str(exc).splitlines()[0]})") from None
    return rig_from_dict(data, source=str(path))


# ------------------------------------------------------------------ HALCON


def _halcon_values(path: Path) -> dict[str, str]:
    """``Name:short: value;`` lines of a HALCON parameter file, by name (lower case)."""
    values = {}
    for line in path.read_text(errors="replace").splitlines():
        m = re.match(r"^\s*([A-Za-z_]\w*)\s*:\s*\w+\s*:\s*([^;]+);", line)
        if m:
            values[m.group(1).lower()] = m.group(2).strip()
    return values


def read_halcon_param(path: str | Path) -> dict:
    """A HALCON area-scan division camera file -> ``{width, height, fx, fy, cx, cy, model, distortion}``."""
    path = Path(path)
    values = _halcon_values(path)
    need = ("focus", "kappa", "sx", "sy", "cx", "cy", "imagewidth", "imageheight")
    missing = [n for n in need if n not in values]
    if missing:
        raise PhenoMVSError(f"{path}: not a HALCON area-scan (division) camera file, missing {', '.join(missing)}")
    try:
        focus, kappa, sx, sy, cx, cy = (float(values[n]) for n in need[:6])
        width, height = int(values["imagewidth"]), int(values["imageheight"])
    except ValueError:
        raise PhenoMVSError(f"{path}: camera parameters are not numbers") from None
    if focus <= 0 or sx <= 0 or sy <= 0:
        raise PhenoMVSError(f"{path}: Focus {focus} (0 = telecentric) and cell sizes must be positive")
    # Normalised coordinates are (u_sensor / Focus): kappa (1/m^2 on the sensor) times Focus^2.
    return dict(width=width, height=height, fx=focus / sx, fy=focus / sy, cx=cx + 0.5, cy=cy + 0.5,
                model="division", distortion={"k": kappa * focus * focus})


def halcon_pose_matrix(code: int, angles: tuple[float, float, float], trans: tuple[float, float, float],
                       what: str = "pose") -> np.ndarray:
    """(4, 4) transform ``p' = M p`` of a HALCON pose (type ``code``, angles in degrees, metres)."""
    if code & 16:
        raise PhenoMVSError(f"{what}: HALCON pose type {code} ('coordinate_system' view) is not supported; "
                            "convert it to type 0 with convert_pose_type")
    rot_code, order = code & 7, code & 8
    a, b, c = angles
    if rot_code == 0:
        R = rotation_x(np.radians(a)) @ rotation_y(np.radians(b)) @ rotation_z(np.radians(c))
    elif rot_code == 2:
        R = rotation_z(np.radians(c)) @ rotation_y(np.radians(b)) @ rotation_x(np.radians(a))
    elif rot_code == 4:
        v = np.array([a, b, c], dtype=np.float64)
        # HALCON's Rodriguez vector: axis * tan(angle / 2).
        tan_half = np.linalg.norm(v)
        R = np.eye(3) if tan_half == 0 else axis_angle(v / tan_half, 2.0 * np.arctan(tan_half))
    else:
        raise PhenoMVSError(f"{what}: unknown HALCON pose type {code}")
    T = np.eye(4)
    T[:3, :3] = R
    t = np.asarray(trans, dtype=np.float64)
    T[:3, 3] = -R @ t if order else t
    return T


def read_halcon_pose(path: str | Path) -> np.ndarray:
    """A HALCON ``*_pose.dat`` -> (4, 4) transform ``p' = M p`` exactly as HALCON defines the pose."""
    path = Path(path)
    code, rot, trans = None, None, None
    for line in path.read_text(errors="replace").splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0] == "f":
            code = int(parts[1])
        elif len(parts) == 4 and parts[0] == "r":
            rot = tuple(float(v) for v in parts[1:])
        elif len(parts) == 4 and parts[0] == "t":
            trans = tuple(float(v) for v in parts[1:])
    if code is None or rot is None or trans is None:
        raise PhenoMVSError(f"{path}: not a HALCON pose file (needs 'f CODE', 'r A B C' and 't X Y Z' lines)")
    return halcon_pose_matrix(code, rot, trans, what=str(path))


def read_halcon_dir(folder: str | Path, pose_maps: str = "camera_to_world", photo_pattern: str | None = None) -> Rig:
    """Every ``NAME_param.dat`` + ``NAME_pose.dat`` pair of a folder as one camera named ``NAME``.

    ``pose_maps`` says what the poses transform: ``camera_to_world`` (MaxiMarvin's files: see the
    module docstring) or ``world_to_camera`` (HALCON's calibration-plate-in-camera poses).
    ``photo_pattern`` gives each camera's photo glob from its number, e.g. ``*cam_{n:02d}.png``; by
    default a name like ``cam003`` gets ``*cam_03.*``.
    """
    folder = Path(folder)
    if pose_maps not in ("camera_to_world", "world_to_camera"):
        raise PhenoMVSError(f"pose_maps must be camera_to_world or world_to_camera, got {pose_maps!r}")
    params = sorted(folder.glob("*_param.dat"))
    if not params:
        raise PhenoMVSError(f"{folder}: no HALCON *_param.dat files")
    cameras = []
    for param in params:
        name = param.name[: -len("_param.dat")]
        pose_path = folder / f"{name}_pose.dat"
        if not pose_path.exists():
            raise PhenoMVSError(f"{param}: camera {name} has no pose file {pose_path.name}")
        intr = read_halcon_param(param)
        M = read_halcon_pose(pose_path)
        if pose_maps == "camera_to_world":
            M = np.linalg.inv(M)
        number = re.search(r"(\d+)$", name)
        if photo_pattern is not None and number:
            photo = photo_pattern.format(n=int(number.group(1)), name=name)
        elif number:
            photo = f"*cam_{int(number.group(1)):02d}.*"
        else:
            photo = f"{name}.*"
        cameras.append(Camera(name=name, rotation=M[:3, :3], translation=M[:3, 3], photo=photo, **intr))
    return Rig(tuple(cameras), source=str(folder))


# ------------------------------------------------------------------ COLMAP text


def _quat_to_rotation(qw: float, qx: float, qy: float, qz: float) -> np.ndarray:
    q = np.array([qw, qx, qy, qz], dtype=np.float64)
    n = np.linalg.norm(q)
    if not n > 0:
        raise PhenoMVSError("images.txt: zero quaternion")
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _colmap_intrinsics(model: str, p: list[float], what: str) -> dict:
    if model == "SIMPLE_PINHOLE":
        f, cx, cy = p
        return dict(fx=f, fy=f, cx=cx, cy=cy, model="pinhole", distortion={})
    if model == "PINHOLE":
        fx, fy, cx, cy = p
        return dict(fx=fx, fy=fy, cx=cx, cy=cy, model="pinhole", distortion={})
    if model == "SIMPLE_RADIAL":
        f, cx, cy, k = p
        return dict(fx=f, fy=f, cx=cx, cy=cy, model="opencv", distortion={"k1": k})
    if model == "RADIAL":
        f, cx, cy, k1, k2 = p
        return dict(fx=f, fy=f, cx=cx, cy=cy, model="opencv", distortion={"k1": k1, "k2": k2})
    if model == "OPENCV":
        fx, fy, cx, cy, k1, k2, p1, p2 = p
        return dict(fx=fx, fy=fy, cx=cx, cy=cy, model="opencv", distortion={"k1": k1, "k2": k2, "p1": p1, "p2": p2})
    if model == "FULL_OPENCV" and not any(p[8:]):
        fx, fy, cx, cy, k1, k2, p1, p2, k3 = p[:9]
        return dict(fx=fx, fy=fy, cx=cx, cy=cy, model="opencv",
                    distortion={"k1": k1, "k2": k2, "p1": p1, "p2": p2, "k3": k3})
    raise PhenoMVSError(f"{what}: COLMAP camera model {model} is not supported (use PINHOLE, SIMPLE_RADIAL, "
                        f"RADIAL or OPENCV; PhenoMVS models: {', '.join(MODELS)})")


def read_colmap_text(folder: str | Path) -> Rig:
    """A COLMAP text model (``cameras.txt``, ``images.txt``): one rig camera per image, named by its file."""
    folder = Path(folder)
    cams_path, imgs_path = folder / "cameras.txt", folder / "images.txt"
    for p in (cams_path, imgs_path):
        if not p.exists():
            raise PhenoMVSError(f"{p}: missing (a COLMAP text model needs cameras.txt and images.txt)")
    intrinsics = {}
    for i, line in enumerate(cams_path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        what = f"{cams_path}:{i}"
        try:
            cam_id, model, width, height = int(parts[0]), parts[1], int(parts[2]), int(parts[3])
            params = [float(v) for v in parts[4:]]
        except (IndexError, ValueError):
            raise PhenoMVSError(f"{what}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...'") from None
        try:
            intrinsics[cam_id] = dict(width=width, height=height, **_colmap_intrinsics(model, params, what))
        except ValueError:
            raise PhenoMVSError(f"{what}: wrong number of parameters for {model}") from None
    # images.txt alternates a pose line and a line of 2D points (empty when the image has none).
    lines = [ln for ln in imgs_path.read_text().splitlines() if not ln.lstrip().startswith("#")]
    cameras = []
    for i, line in enumerate(lines[0::2]):
        parts = line.split()
        if not parts:
            continue
        try:
            qw, qx, qy, qz, tx, ty, tz = (float(v) for v in parts[1:8])
            cam_id = int(parts[8])
            name = " ".join(parts[9:])
        except (IndexError, ValueError):
            raise PhenoMVSError(f"{imgs_path}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', "
                                f"got {line[:60]!r}") from None
        if cam_id not in intrinsics:
            raise PhenoMVSError(f"{imgs_path}: image {parts[9]} uses camera {cam_id}, absent from cameras.txt")
        cameras.append(Camera(name=Path(name).stem, photo=name, rotation=_quat_to_rotation(qw, qx, qy, qz),
                              translation=(tx, ty, tz), **intrinsics[cam_id]))
    if not cameras:
        raise PhenoMVSError(f"{imgs_path}: no images")
    return Rig(tuple(cameras), source=str(folder))
