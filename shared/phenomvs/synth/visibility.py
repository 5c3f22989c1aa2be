"""Which virtual cameras see a surface point: the holes of a multi-view-stereo cloud.

MVS reconstructs a surface point only where at least two cameras see it
(triangulation needs two rays), and sees it better the more cameras do. The
twin places 24 - 60 cameras in rings around and above the plant, as a
capture turntable or a walk around the bench would, and tests each point's
line of sight to each camera with Embree (``open3d.t.geometry.RaycastingScene``).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from phenomvs.cloud.mesh import TriangleMesh

#: Rays start this far off the surface, towards the camera, so they do not hit their own triangle (m).
RAY_OFFSET = 1e-4


def raycasting_scene(mesh: TriangleMesh) -> o3d.t.geometry.RaycastingScene:
    """An Embree scene of the mesh's triangles."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
    return scene


def camera_rings(low: np.ndarray, high: np.ndarray, count: int, elevations: tuple[float, ...], distance: float,
                 rng: np.random.Generator) -> np.ndarray:
    """Camera centres (count, 3) in rings around the box [low, high] (m).

    The cameras of each ring are spread evenly in azimuth from a random
    start, at ``elevations`` (degrees above the horizontal through the box's
    centre) and ``distance`` times the radius of the box's bounding sphere,
    each jittered a little as a hand-held capture would be.
    """
    low, high = np.asarray(low, float), np.asarray(high, float)
    centre, radius = 0.5 * (low + high), 0.5 * float(np.linalg.norm(high - low))
    per_ring = np.full(len(elevations), count // len(elevations))
    per_ring[: count % len(elevations)] += 1
    azimuth = np.concatenate([(np.arange(k) / k + rng.random()) * 2.0 * np.pi for k in per_ring])
    elevation = np.radians(np.repeat(elevations, per_ring) + rng.normal(0.0, 3.0, count))
    reach = distance * radius * rng.uniform(0.95, 1.05, count)
    direction = np.column_stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                 np.sin(elevation)])
    return centre + reach[:, None] * direction


def view_counts(scene: o3d.t.geometry.RaycastingScene, points: np.ndarray, normals: np.ndarray,
                two_sided: np.ndarray, cameras: np.ndarray, *, max_view_angle: float = 80.0,
                saturation: int | None = None) -> np.ndarray:
    """How many cameras (N,) see each surface point.

    Parameters
    ----------
    points, normals : (N, 3) surface points and their unit face normals
    two_sided : (N,) bool, the point lies on a zero-thickness surface (a
        blade) that shows both faces; other surfaces are seen from the side
        their normal points to only
    cameras : (C, 3) camera centres
    max_view_angle : a camera further than this (degrees) from the surface
        normal sees the surface too obliquely to match it
    saturation : stop counting a point's views at this number (saves the
        rays that could not change the result)

    One vectorised batch of rays per camera; a point's views are counted
    only while it is below ``saturation``.
    """
    counts = np.zeros(len(points), dtype=np.int32)
    cos_limit = np.cos(np.radians(max_view_angle))
    points, normals = points.astype(np.float32), normals.astype(np.float32)  # what Embree takes; half the traffic
    for camera in cameras.astype(np.float32):
        todo = np.arange(len(points)) if saturation is None else np.flatnonzero(counts < saturation)
        to_camera = camera - points[todo]
        facing = np.einsum("ij,ij->i", normals[todo], to_camera) / np.linalg.norm(to_camera, axis=1)
        faced = np.where(two_sided[todo], np.abs(facing), facing) >= cos_limit
        todo, facing = todo[faced], facing[faced]
        origins = points[todo] + (RAY_OFFSET * np.sign(facing, dtype=np.float32))[:, None] * normals[todo]
        rays = np.hstack([origins, camera - origins])
        # The direction spans origin to camera, so t in (0, 1) is the segment between them.
        blocked = scene.test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=1.0).numpy()
        counts[todo[~blocked]] += 1
    return counts
