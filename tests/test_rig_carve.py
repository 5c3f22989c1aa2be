"""Voxel carving of analytic shapes seen by a synthetic rig; the pole filter on a rendered pole."""

from __future__ import annotations

import numpy as np
import pytest

from phenomvs.cloud.mesh import TriangleMesh
from phenomvs.errors import PhenoMVSError
from phenomvs.rig.carve import CarveView, carve
from phenomvs.rig.pole import pole_from_views, pole_points
from phenomvs.rig.silhouette import plant_silhouette
from phenomvs.synth.rig_capture import _scene, cabinet_rig, render_camera


def sphere_silhouette(cam, centre, radius) -> np.ndarray:
    """Exact silhouette of a sphere: pixels whose ray (through the lens model) passes within ``radius``."""
    cols, rows = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    rays = cam.pixel_rays(np.stack([cols.ravel(), rows.ravel()], axis=1))
    v = centre - cam.centre
    along = rays @ v
    miss = np.linalg.norm(v) ** 2 - along ** 2
    return ((miss <= radius ** 2) & (along > 0)).reshape(cam.height, cam.width)


def cylinder_silhouette(cam, base, top_z, radius) -> np.ndarray:
    """Silhouette of a vertical solid cylinder (axis through ``base``, from base z to ``top_z``), by sampling."""
    z, a, r = np.meshgrid(np.linspace(base[2], top_z, 200), np.linspace(0, 2 * np.pi, 72, endpoint=False),
                          np.linspace(0, radius, 12), indexing="ij")
    pts = np.column_stack([(base[0] + r * np.cos(a)).ravel(), (base[1] + r * np.sin(a)).ravel(), z.ravel()])
    uv, _ = cam.project(pts)
    mask = np.zeros((cam.height, cam.width), bool)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    mask[uv[ok, 1].astype(int), uv[ok, 0].astype(int)] = True
    import cv2

    return cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0


@pytest.fixture(scope="module")
def rig():
    # 15 cameras in 3 rings, division-model lenses, 120x160 portrait photos of a 0.6 m tall volume.
    return cabinet_rig(0.6, width=120, height=160, kappa=-0.02, fov_vertical_deg=50.0)


def test_carve_sphere_volume(rig):
    centre, radius = np.array([0.03, -0.02, 0.3]), 0.1
    views = [CarveView(c, sphere_silhouette(c, centre, radius)) for c in rig]
    bounds = np.array([[-0.4, -0.4, -0.1], [0.4, 0.4, 0.7]])
    hull = carve(views, bounds, voxel=0.005, min_views=4, final_reach=0.25)
    true_volume = 4 / 3 * np.pi * radius ** 3
    # A visual hull contains the object; the last level's centre test (final_reach 0.25) trims a
    # fraction of a voxel off its surface, and 15 views in three rings leave little extra volume:
    # measured 0.984 of the true volume at 5 mm voxels (a 10 cm sphere).
    assert 0.95 * true_volume < hull.volume < 1.05 * true_volume
    d = np.linalg.norm(hull.centres - centre, axis=1)
    assert d.max() < radius + 0.02
    assert np.allclose(hull.centres.mean(axis=0), centre, atol=0.003)
    # Surface voxels lie near the sphere's surface.
    s = np.linalg.norm(hull.centres[hull.surface] - centre, axis=1)
    assert np.median(np.abs(s - radius)) < 0.006


def test_carve_cylinder_volume(rig):
    base, top, radius = np.array([0.0, 0.0, 0.05]), 0.45, 0.04
    views = [CarveView(c, cylinder_silhouette(c, base, top, radius)) for c in rig]
    hull = carve(views, np.array([[-0.3, -0.3, 0.0], [0.3, 0.3, 0.6]]), voxel=0.005, min_views=4, final_reach=0.25)
    true_volume = np.pi * radius ** 2 * (top - base[2])
    # The cylinder's flat ends are seen obliquely by every ring, which leaves caps on the hull: the
    # volume bar is wider than the sphere's (measured 1.15 of the true volume).
    assert 0.95 * true_volume < hull.volume < 1.25 * true_volume
    z = hull.centres[:, 2]
    assert abs(z.min() - base[2]) < 0.02 and abs(z.max() - top) < 0.03


def test_carve_rejects_inconsistent_views(rig):
    # Silhouettes of two different spheres: nothing is consistent with all views.
    views = [CarveView(c, sphere_silhouette(c, np.array([0.25 if i % 2 else -0.25, 0, 0.3]), 0.03))
             for i, c in enumerate(rig)]
    with pytest.raises(PhenoMVSError, match="left nothing"):
        carve(views, np.array([[-0.4, -0.4, 0.0], [0.4, 0.4, 0.6]]), voxel=0.01, min_views=6)


def _cylinder_mesh(centre_xy, radius, z0, z1, label, segments=24):
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([centre_xy[0] + radius * np.cos(a), centre_xy[1] + radius * np.sin(a)], axis=1)
    verts = np.vstack([np.column_stack([ring, np.full(segments, z0)]), np.column_stack([ring, np.full(segments, z1)])])
    tris = []
    for i in range(segments):
        j = (i + 1) % segments
        tris += [[i, j, segments + i], [j, segments + j, segments + i]]
    return verts, np.array(tris), np.full(len(tris), label)


def _sphere_mesh(centre, radius, label, n=20):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=n)
    v = np.asarray(m.vertices) + centre
    t = np.asarray(m.triangles)
    return v, t, np.full(len(t), label)


def test_pole_from_rendered_views():
    """A black pole beside a green blob (a 'plant'): the pole's 3D axis from its image lines."""
    pv, pt, pl = _cylinder_mesh((0.05, -0.03), 0.006, 0.0, 0.55, 0)  # label 0: dark like a pole
    sv, st, sl = _sphere_mesh(np.array([-0.05, 0.02, 0.3]), 0.08, 2)
    mesh = TriangleMesh(vertices=np.vstack([pv, sv]), triangles=np.vstack([pt, st + len(pv)]),
                        face_fields={"label": np.concatenate([pl, sl])})
    rig = cabinet_rig(0.6, width=240, height=320, kappa=-0.02, fov_vertical_deg=50.0)
    scene = _scene(mesh)
    images, sils = [], []
    for cam in rig:
        img, _ = render_camera(scene, mesh, cam)
        images.append(img)
        sils.append(plant_silhouette(img))
    pole, details = pole_from_views(list(rig), images, sils)
    assert pole is not None and len(details["views_used"]) >= 6
    # Axis: vertical, through (0.05, -0.03), within 3 mm along its height.
    assert abs(pole.direction[2]) > 0.999
    for z in (0.1, 0.3, 0.5):
        p = pole.point + (z - pole.point[2]) / pole.direction[2] * pole.direction
        assert np.hypot(p[0] - 0.05, p[1] + 0.03) < 0.003
    assert 0.003 < pole.radius < 0.012
    # Removal takes the pole's points and spares the blob.
    rng = np.random.default_rng(1)
    pole_pts = np.column_stack([0.05 + 0.006 * np.cos(a := rng.uniform(0, 2 * np.pi, 300)),
                                -0.03 + 0.006 * np.sin(a), rng.uniform(0.0, 0.55, 300)])
    blob = sv[np.linalg.norm(sv[:, :2] - [0.05, -0.03], axis=1) > 0.03]
    assert pole_points(pole_pts, pole, margin=0.004).mean() > 0.98
    assert pole_points(blob, pole, margin=0.004).mean() == 0.0


def test_no_pole_without_one():
    sv, st, sl = _sphere_mesh(np.array([0.0, 0.0, 0.3]), 0.1, 2)
    mesh = TriangleMesh(vertices=sv, triangles=st, face_fields={"label": sl})
    rig = cabinet_rig(0.6, width=120, height=160, fov_vertical_deg=50.0)
    scene = _scene(mesh)
    images = [render_camera(scene, mesh, c)[0] for c in rig]
    pole, _ = pole_from_views(list(rig), images, [plant_silhouette(i) for i in images])
    assert pole is None
