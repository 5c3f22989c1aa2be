"""The digital twin photographed by a fixed, calibrated rig (a MaxiMarvin-like cabinet): white background.

:func:`cabinet_rig` places cameras in rings around the plant (15 = 3 rings of 5, portrait images,
each camera looking at the plant's axis); :func:`render_rig_capture` ray-casts the twin's mesh (plant,
pot and soil) through each camera, lens distortion included (every pixel's ray goes through the
exact lens model, so the photos are distorted like a real camera's and the rig path must undistort),
and writes into ``out_dir``::

    images/<camera>.png     the photos (white cabinet, Lambert-shaded organs)
    labels/<camera>.png     TomatoWUR-like classes: 0 background, 1 leaves, 2 stem, 255 pot/soil (unlabeled)
    rig.yaml                the cameras (PhenoMVS rig file, world = the twin's model frame: z up, soil z = 0)
    mesh.ply                the true mesh (``label`` per face), same frame
    truth.json              the twin's true traits

Rendering uses Open3D's RaycastingScene directly (the moving-camera renderer of
:mod:`phenomvs.synth.photos` draws a textured floor and backdrop; a cabinet's photo is the plant on
white), vectorised over all pixels of a photo.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phenomvs.errors import PhenoMVSError
from phenomvs.labels import Organ
from phenomvs.rig.model import Camera, Rig, look_at

#: Albedo per organ class (linear RGB).
ORGAN_ALBEDO = {
    int(Organ.BACKGROUND): (0.08, 0.08, 0.09),  # black pot, dark soil
    int(Organ.STEM): (0.10, 0.18, 0.06),  # dark like the backlit plants of a cabinet's photos
    int(Organ.LEAF): (0.05, 0.14, 0.03),
    int(Organ.FRUIT): (0.70, 0.12, 0.08),
    int(Organ.FLOWER): (0.85, 0.80, 0.15),
    int(Organ.PEDUNCLE): (0.10, 0.18, 0.06),
}
#: Twin organ class -> TomatoWUR annotation class.
TOMATOWUR_CLASS = {int(Organ.BACKGROUND): 255, int(Organ.STEM): 2, int(Organ.LEAF): 1, int(Organ.FRUIT): 1,
                   int(Organ.FLOWER): 1, int(Organ.PEDUNCLE): 4}
BACKGROUND_RGB = (0.93, 0.93, 0.92)


@dataclass(frozen=True)
class RigCapture:
    out_dir: Path
    rig: Rig
    image_dir: Path
    label_dir: Path
    rig_path: Path
    mesh_path: Path


def cabinet_rig(target_height: float, radius: float = 1.05, rings: tuple[float, ...] = (-0.35, 0.25, 0.85),
                per_ring: int = 5, width: int = 270, height: int = 480, fov_vertical_deg: float = 48.0,
                aim_height: float | None = None, kappa: float = 0.0, ring_offset_deg: float = 0.0) -> Rig:
    """A fixed rig of ``len(rings) * per_ring`` portrait cameras on rings of ``radius`` metres.

    ``rings`` are camera heights as fractions of ``target_height`` above the soil (z = 0); every camera
    looks at the point ``aim_height`` (default half the plant) on the z axis. ``kappa`` is the
    division-model coefficient of every lens (0: pinhole). Cameras are spread evenly in azimuth, each
    ring turned by ``ring_offset_deg`` from the one below.
    """
    if per_ring < 1 or not rings:
        raise PhenoMVSError("a cabinet rig needs at least one ring of at least one camera")
    f = 0.5 * height / np.tan(np.radians(fov_vertical_deg) / 2.0)
    aim = np.array([0.0, 0.0, target_height * 0.5 if aim_height is None else aim_height])
    cams = []
    for r, frac in enumerate(rings):
        for k in range(per_ring):
            az = np.radians(360.0 * k / per_ring + r * ring_offset_deg + 90.0)
            centre = np.array([radius * np.cos(az), radius * np.sin(az), frac * target_height])
            R, t = look_at(centre, aim, up=(0.0, 0.0, 1.0))
            model, dist = ("division", {"k": kappa}) if kappa else ("pinhole", {})
            name = f"cam{r * per_ring + k:02d}"
            cams.append(Camera(name=name, width=width, height=height, fx=f, fy=f, cx=width / 2.0, cy=height / 2.0,
                               rotation=R, translation=t, model=model, distortion=dist, photo=f"{name}.png"))
    return Rig(tuple(cams), up=np.array([0.0, 0.0, 1.0]), source="cabinet_rig")


def _scene(mesh):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
    return scene


def render_camera(scene, mesh, camera: Camera, light=(0.3, -0.4, 0.87)) -> tuple[np.ndarray, np.ndarray]:
    """((H, W, 3) uint8 photo, (H, W) int face labels, -1 where the ray hits nothing) of one camera."""
    import open3d as o3d

    cols, rows = np.meshgrid(np.arange(camera.width) + 0.5, np.arange(camera.height) + 0.5)
    uv = np.stack([cols.ravel(), rows.ravel()], axis=1)
    dirs = camera.pixel_rays(uv)  # through the lens model: the photo is distorted like a real one
    origin = np.broadcast_to(camera.centre, dirs.shape)
    rays = o3d.core.Tensor(np.hstack([origin, dirs]).astype(np.float32))
    hit = scene.cast_rays(rays)
    t_hit = hit["t_hit"].numpy()
    prim = hit["primitive_ids"].numpy().astype(np.int64)
    normals = hit["primitive_normals"].numpy()
    ok = np.isfinite(t_hit)
    labels = np.full(len(uv), -1, dtype=np.int64)
    face_label = mesh.face_fields.get("label", np.zeros(len(mesh.triangles), dtype=np.int64))
    labels[ok] = face_label[prim[ok]]
    rgb = np.tile(np.asarray(BACKGROUND_RGB, dtype=np.float64), (len(uv), 1))
    albedo = np.array([ORGAN_ALBEDO.get(int(v), ORGAN_ALBEDO[int(Organ.LEAF)]) for v in range(6)])
    light = np.asarray(light, dtype=np.float64)
    light /= np.linalg.norm(light)
    shade = 0.45 + 0.55 * np.abs(normals[ok] @ light)  # two-sided leaves, soft cabinet light
    rgb[ok] = albedo[np.clip(labels[ok], 0, 5)] * shade[:, None]
    image = (np.clip(rgb, 0, 1) ** (1 / 2.2) * 255.0 + 0.5).astype(np.uint8)
    return image.reshape(camera.height, camera.width, 3), labels.reshape(camera.height, camera.width)


def render_rig_capture(twin, out_dir: str | Path, rig: Rig | None = None) -> RigCapture:
    """Photograph ``twin`` (a :class:`phenomvs.synth.twin.Twin`, model frame) with ``rig`` (default
    :func:`cabinet_rig` around its height) and write the capture (see the module docstring)."""
    from PIL import Image

    from phenomvs.cloud.io import write_mesh
    from phenomvs.rig.io import write_rig

    out_dir = Path(out_dir)
    mesh = twin.mesh
    plant_top = float(mesh.vertices[:, 2].max())
    rig = rig if rig is not None else cabinet_rig(plant_top)
    image_dir, label_dir = out_dir / "images", out_dir / "labels"
    image_dir.mkdir(parents=True, exist_ok=True)
    label_dir.mkdir(parents=True, exist_ok=True)
    scene = _scene(mesh)
    lut = np.full(7, 0, dtype=np.uint8)
    for organ, cls in TOMATOWUR_CLASS.items():
        lut[organ + 1] = cls
    for cam in rig:
        image, labels = render_camera(scene, mesh, cam)
        Image.fromarray(image).save(image_dir / f"{cam.name}.png")
        Image.fromarray(lut[np.clip(labels, -1, 5) + 1]).save(label_dir / f"{cam.name}.png")
    rig_path = write_rig(out_dir / "rig.yaml", rig)
    mesh_path = write_mesh(out_dir / "mesh.ply", mesh)
    (out_dir / "truth.json").write_text(json.dumps(twin.truth, indent=1, default=float) + "\n")
    return RigCapture(out_dir=out_dir, rig=rig, image_dir=image_dir, label_dir=label_dir, rig_path=rig_path,
                      mesh_path=mesh_path)


def plant_surface_points(mesh, n: int = 200_000, seed: int = 0) -> np.ndarray:
    """(n, 3) points sampled uniformly (by area) on the plant faces (label > 0) of a twin mesh."""
    labels = mesh.face_fields.get("label")
    faces = mesh.triangles if labels is None else mesh.triangles[np.asarray(labels) > 0]
    v = mesh.vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(faces), size=n, p=area / area.sum())
    a, b = rng.random((2, n))
    swap = a + b > 1
    a[swap], b[swap] = 1 - a[swap], 1 - b[swap]
    tri = v[pick]
    return tri[:, 0] + a[:, None] * (tri[:, 1] - tri[:, 0]) + b[:, None] * (tri[:, 2] - tri[:, 0])
