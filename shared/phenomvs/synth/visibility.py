"""Which virtual cameras see a surface point: the holes of a multi-view-stereo cloud.

MVS reconstructs a surface point only where at least two cameras see it
(triangulation needs two rays), and sees it better the more cameras do. The
twin places 24 - 60 cameras in rings around and above the plant, as a
capture turntable or a walk around the bench would, and tests each point's
line of sight to each camera with Embree (``open3d.t.geometry.RaycastingScene``),
one vectorised batch of rays per camera.

Rays are the cost. :func:`estimated_view_counts` tests each point against a
third of the cameras to estimate its views (all the density needs) and the
whole set only for points that might fall short of two, which keeps a
stage-7 plant at a million points to a few seconds on two cores.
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


def sees(scene: o3d.t.geometry.RaycastingScene, points: np.ndarray, normals: np.ndarray, two_sided: np.ndarray,
         camera: np.ndarray, max_view_angle: float = 80.0) -> np.ndarray:
    """Whether one camera (3,) sees each surface point (N,): faces it and has a clear line of sight.

    Parameters
    ----------
    points, normals : (N, 3) float32 surface points and their unit face normals
    two_sided : (N,) bool, the point lies on a zero-thickness surface (a
        blade) that shows both faces; other surfaces are seen from the side
        their normal points to only
    max_view_angle : a camera further than this (degrees) from the surface
        normal sees the surface too obliquely to match it
    """
    to_camera = camera - points
    facing = np.einsum("ij,ij->i", normals, to_camera) / np.linalg.norm(to_camera, axis=1)
    faced = np.flatnonzero(np.where(two_sided, np.abs(facing), facing) >= np.cos(np.radians(max_view_angle)))
    origins = points[faced] + (RAY_OFFSET * np.sign(facing[faced]))[:, None] * normals[faced]
    rays = np.hstack([origins, camera - origins]).astype(np.float32)
    # The direction spans origin to camera, so t in (0, 1) is the segment between them.
    blocked = scene.test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=1.0).numpy()
    visible = np.zeros(len(points), dtype=bool)
    visible[faced[~blocked]] = True
    return visible


def view_counts(scene: o3d.t.geometry.RaycastingScene, points: np.ndarray, normals: np.ndarray,
                two_sided: np.ndarray, cameras: np.ndarray, *, max_view_angle: float = 80.0,
                saturation: int | None = None, skip: np.ndarray | None = None) -> np.ndarray:
    """How many cameras (N,) see each surface point (arguments as :func:`sees`; ``cameras`` is (C, 3)).

    ``saturation`` stops counting a point's views at that number (saving
    the rays that could not change a decision); ``skip`` (C, N) bool, if
    given, leaves camera c out for the points it marks. One vectorised
    batch of rays per camera.
    """
    points, normals = _as_float32(points), _as_float32(normals)
    counts = np.zeros(len(points), dtype=np.int32)
    for index, camera in enumerate(_as_float32(cameras)):
        todo = np.ones(len(points), dtype=bool) if saturation is None else counts < saturation
        if skip is not None:
            todo &= ~skip[index]
        todo = np.flatnonzero(todo)
        counts[todo] += sees(scene, points[todo], normals[todo], two_sided[todo], camera, max_view_angle)
    return counts


def estimated_view_counts(scene: o3d.t.geometry.RaycastingScene, points: np.ndarray, normals: np.ndarray,
                          two_sided: np.ndarray, cameras: np.ndarray, rng: np.random.Generator, *,
                          min_views: int = 2, max_view_angle: float = 80.0,
                          strata: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Views of each point estimated from a share of the cameras, and the exact test for ``min_views``.

    Each point is tested against one of ``strata`` interleaved subsets of
    the cameras (every third camera of each ring, for three strata), and its
    views estimated as hits times cameras over the subset's size: about a
    third of the rays for a density that only needs to be roughly right.
    Points with fewer than ``min_views`` hits get the other cameras too,
    until they reach it, so the reconstruct-or-not decision stays exact.

    Returns
    -------
    views : (N,) float, estimated number of cameras that see each point
    enough : (N,) bool, at least ``min_views`` cameras see it
    """
    points, normals = _as_float32(points), _as_float32(normals)
    stratum = rng.integers(strata, size=len(points))
    camera_stratum = np.arange(len(cameras)) % strata
    others = camera_stratum[:, None] != stratum[None, :]  # (C, N): the cameras a point was not tested with
    hits = view_counts(scene, points, normals, two_sided, cameras, max_view_angle=max_view_angle, skip=others)
    subset_size = np.bincount(camera_stratum, minlength=strata)[stratum]
    views = hits * (len(cameras) / subset_size)

    short = np.flatnonzero(hits < min_views)
    more = view_counts(scene, points[short], normals[short], two_sided[short], cameras,
                       max_view_angle=max_view_angle, saturation=min_views, skip=~others[:, short])
    enough = hits >= min_views
    enough[short] = hits[short] + more >= min_views
    return views, enough


def _as_float32(values: np.ndarray) -> np.ndarray:
    """Embree works in float32; converting once also halves the memory traffic of each camera's batch."""
    return np.ascontiguousarray(values, dtype=np.float32)
