"""Registration of the pedicle-front capture (B) of a fruit onto its pedicle-up capture (A).

Both fruits are given in their own table frames (``z`` up, table at ``z = 0``). A fruit is nearly
round and nearly smooth, so features alone match it poorly; the protocol says more: in B the
fruit's axis lies along the table, so B's table normal is horizontal in A's frame. The rotations
that do that form a two-parameter family (where B's normal points in A's horizontal plane, and the
turn about it); a grid of them, centred by fitted spheres and each polished by a short ICP, joins
the general FPFH + RANSAC candidate; the best few (by the overlap score of
:func:`phenomvs.cloud.register.overlap_score`) are refined by :func:`register_clouds` and the best
kept. Manual pairs replace all of it.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from phenomvs.cloud.filters import median_spacing
from phenomvs.cloud.register import (
    MAX_RMSE_RATIO,
    MIN_FITNESS,
    Registration,
    RegistrationError,
    overlap_score,
    register_clouds,
)
from phenomvs.fruit.shape import feret_diameters, fit_sphere

#: ``Registration.method`` of the candidates: the grid of protocol poses, the general feature match.
POSE_GRID_METHOD = "fruit-poses"
FEATURE_METHOD = "fpfh-ransac"
#: How far (in point spacings of the fixed cloud) the final, full-resolution ICP looks for a partner.
FINE_REACH = 6.0


def fruit_voxel(fixed: np.ndarray, moving: np.ndarray, fraction: float = 1.0 / 25.0) -> float:
    """Registration voxel (m) for two fruit clouds: ``fraction`` of the fruit's width (ICP then runs
    at half of it: a few thousand points on a fruit), at least twice the point spacing."""
    width = feret_diameters(fixed[:, :2])[0]
    spacing = max(median_spacing(fixed), median_spacing(moving))
    return max(width * fraction, 2.0 * spacing)


def register_captures(moving: np.ndarray, fixed: np.ndarray, *, pairs: np.ndarray | None = None,
                      spins: int = 12, turns: int = 12, keep: int = 4, seed: int = 0, min_fitness: float = MIN_FITNESS,
                      max_rmse_ratio: float = MAX_RMSE_RATIO) -> Registration:
    """Move ``moving`` (B's fruit, (N, 3) m, B's table frame) onto ``fixed`` (A's fruit, A's table frame).

    ``pairs`` (K, 2, 3): manual correspondences B -> A in those frames. ``spins``: grid steps of
    the rotation about A's vertical (nearly a symmetry of a fruit: few), ``turns``: of the turn
    about B's table normal (which side of B comes up); 0 leaves the grid out, and the feature
    match alone is refined. ``keep``: candidates refined in full. Raises :class:`RegistrationError`
    (with the advice to give pairs) when no candidate reaches ``min_fitness``.
    """
    voxel = fruit_voxel(fixed, moving)
    if pairs is not None:
        return register_clouds(moving, fixed, voxel=voxel, pairs=pairs, min_fitness=min_fitness,
                               max_rmse_ratio=max_rmse_ratio, seed=seed)
    # Each candidate: (screening score, initial transform, the method that proposed it).
    candidates: list[tuple[float, np.ndarray, str]] = []
    screen = fruit_voxel(fixed, moving, 1.0 / 15.0)  # candidates are screened on coarser clouds
    coarse_m = np.asarray(_down(moving, screen).points)
    coarse_f = _down(fixed, screen)
    coarse_f.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * screen, max_nn=30))
    target, normals = np.asarray(coarse_f.points), np.asarray(coarse_f.normals)
    tree = cKDTree(target)
    # Candidates are ranked against the full fixed cloud at a fine distance: on the coarse clouds
    # the sampling alone puts points a millimetre apart, and a wrong turn of a round fruit scores
    # as well as the right one there.
    full_tree = cKDTree(fixed)
    fine = 0.5 * voxel
    centre_m, _ = fit_sphere(moving)
    centre_f, _ = fit_sphere(fixed)
    to_horizontal = Rotation.from_euler("x", 90, degrees=True).as_matrix()
    for alpha in np.arange(spins) * (2 * np.pi / max(spins, 1)):
        spin = Rotation.from_euler("z", alpha).as_matrix()
        for gamma in np.arange(turns) * (2 * np.pi / max(turns, 1)):
            rotation = spin @ to_horizontal @ Rotation.from_euler("z", gamma).as_matrix()
            init = np.eye(4)
            init[:3, :3] = rotation
            init[:3, 3] = centre_f - rotation @ centre_m
            transform = point_to_plane_icp(coarse_m, tree, normals, init, 3.0 * screen, iterations=10)
            moved = coarse_m @ transform[:3, :3].T + transform[:3, 3]
            candidates.append((overlap_score(moved, full_tree, fine)[3], transform, POSE_GRID_METHOD))
    try:
        general = register_clouds(moving, fixed, voxel=screen, min_fitness=0.0, max_rmse_ratio=np.inf, tries=1,
                                  ransac_iterations=20_000, seed=seed)
        candidates.append((np.inf, general.transform, FEATURE_METHOD))  # always refined
    except RegistrationError:
        pass
    candidates.sort(key=lambda c: -c[0])
    best: Registration | None = None
    best_score = -np.inf
    best_method = POSE_GRID_METHOD
    for _, init, method in candidates[: keep + 1]:
        refined = register_clouds(moving, fixed, voxel=voxel, init=init, min_fitness=0.0, max_rmse_ratio=np.inf,
                                  seed=seed)
        score = mutual_score(refined.apply(moving), fixed, full_tree, fine)
        if score > best_score:
            best, best_score, best_method = refined, score, method
    assert best is not None
    best.method = f"{best_method}+icp"  # the candidate that won, refined by ICP
    best.transform = refine_at_full_resolution(moving, fixed, best.transform, tree=full_tree)
    thinned = np.asarray(_down(moving, 0.5 * best.voxel).points)  # the fit reported as register_clouds reports it
    best.fitness, best.inlier_rmse, best.correspondences, best.score = overlap_score(
        thinned @ best.transform[:3, :3].T + best.transform[:3, 3], full_tree, best.threshold)
    if best.fitness < min_fitness or best.inlier_rmse > max_rmse_ratio * best.threshold:
        raise RegistrationError(
            f"the two captures could not be registered (fitness {best.fitness:.2f}, inlier RMSE "
            f"{1000 * best.inlier_rmse:.2f} mm at a {1000 * best.threshold:.1f} mm inlier distance): check that both "
            f"show the same fruit, or give three or more corresponding points with --pairs")
    return best


def refine_at_full_resolution(moving: np.ndarray, fixed: np.ndarray, transform: np.ndarray,
                              reach: float = FINE_REACH, tree: cKDTree | None = None) -> np.ndarray:
    """``transform`` (4, 4) of ``moving`` onto ``fixed`` refined by point-to-plane ICP on all their points,
    within ``reach`` then ``reach / 2`` point spacings of the fixed cloud.

    :func:`register_clouds` polishes on clouds thinned to half its voxel (about a millimetre on a fruit) and
    counts as inliers points within a voxel: there B's overlap with A sat 0.3-0.7 mm off A's surface, and
    B's underside, which A does not see and so nothing held, 1-1.8 mm outside the true fruit; its convex hull
    (the fruit's volume) came out 4.7 % too large on the test fruit of ``tests/test_fruit_photos.py``. On
    every point, within a few spacings, B's overlap lies on A's surface to a tenth of a millimetre.
    ``tree``: a KD-tree of ``fixed`` already built, else one is.
    """
    spacing = median_spacing(fixed)
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(fixed, dtype=np.float64)))
    target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=6.0 * spacing, max_nn=30))
    tree, normals = tree if tree is not None else cKDTree(fixed), np.asarray(target.normals)
    for distance in (reach * spacing, 0.5 * reach * spacing):
        transform = point_to_plane_icp(moving, tree, normals, transform, distance, iterations=15)
    return transform


def mutual_score(moved: np.ndarray, fixed: np.ndarray, fixed_tree: cKDTree, threshold: float) -> float:
    """Mean of the overlap scores both ways (moved onto fixed, fixed onto moved).

    One way only, a pose that hides the moving fruit's pedicle in the fixed capture's unseen
    underside costs nothing; both ways, the fixed capture's pedicle then has no partner.
    """
    there = overlap_score(moved, fixed_tree, threshold)[3]
    back = overlap_score(fixed, cKDTree(moved), threshold)[3]
    return 0.5 * (there + back)


def point_to_plane_icp(source: np.ndarray, target_tree: cKDTree, target_normals: np.ndarray, init: np.ndarray,
                       distance: float, iterations: int = 10) -> np.ndarray:
    """A short point-to-plane ICP (small-angle Gauss-Newton steps, Tukey weights at ``distance``).

    ``source`` (N, 3), the target as a KD-tree of its points with their normals (M, 3); returns the
    refined (4, 4). The target's tree is built once for the many starts of a pose grid, where
    Open3D's ICP would rebuild it on every call.
    """
    transform = np.array(init, dtype=np.float64)
    target = target_tree.data
    centre = source.mean(axis=0)
    for _ in range(iterations):
        moved = source @ transform[:3, :3].T + transform[:3, 3]
        gap, match = target_tree.query(moved, distance_upper_bound=distance)
        close = np.isfinite(gap)
        if close.sum() < 6:
            break
        p, q, n = moved[close], target[match[close]], target_normals[match[close]]
        residual = np.einsum("ij,ij->i", p - q, n)
        weight = (1.0 - np.clip(gap[close] / distance, 0, 1) ** 2) ** 2
        # Linearise about the moved cloud's centre: d(residual) = [ (p - c) x n , n ] . [w, t]
        jacobian = np.column_stack([np.cross(p - (centre @ transform[:3, :3].T + transform[:3, 3]), n), n])
        lhs = jacobian.T @ (jacobian * weight[:, None])
        rhs = -jacobian.T @ (residual * weight)
        try:
            step = np.linalg.solve(lhs + 1e-12 * np.eye(6), rhs)
        except np.linalg.LinAlgError:
            break
        pivot = centre @ transform[:3, :3].T + transform[:3, 3]
        rotation = Rotation.from_rotvec(step[:3]).as_matrix()
        update = np.eye(4)
        update[:3, :3] = rotation
        update[:3, 3] = pivot - rotation @ pivot + step[3:]
        transform = update @ transform
        if np.linalg.norm(step[:3]) < 1e-5 and np.linalg.norm(step[3:]) < 1e-6:
            break
    return transform


def _down(points: np.ndarray, voxel: float) -> o3d.geometry.PointCloud:
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))
    return cloud.voxel_down_sample(voxel)
