"""Rigid (optionally similarity) registration of one point cloud onto another.

Two ways to the coarse pose, then the same refinement:

* **manual pairs**: three or more corresponding points ``source -> target`` (as the 3DPhenoMVS
  paper aligned its upper and lower rings by hand); the pose is their least-squares fit
  (Kabsch, or Umeyama with a scale);
* **automatic**: FPFH features on voxel-downsampled copies of both clouds, matched and fitted with
  RANSAC (Open3D's ``registration_ransac_based_on_feature_matching``), the best of a few seeded
  tries kept.

The coarse pose is refined by point-to-plane ICP at three shrinking correspondence distances
(point-to-point with a scale when ``with_scale``). The result says how well the clouds agree:
``fitness`` is the fraction of source points (downsampled) with a target point within
``threshold`` metres, ``inlier_rmse`` the RMS distance of those. Below ``min_fitness`` the
registration is reported as failed with a :class:`RegistrationError`, never silently accepted.

Everything is deterministic: Open3D's random generator is seeded before each RANSAC.

Pair file format (:func:`read_pairs`): plain text, one correspondence a line, six numbers
``x_src y_src z_src x_dst y_dst z_dst`` separated by spaces, tabs or commas; ``#`` starts a comment;
a first line of column names (``x_src,y_src,...``) is allowed. Units are the clouds' (metres).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.errors import EmptyCloudError, PhenoMVSError

_reg = o3d.pipelines.registration

#: Fewest points each cloud needs after downsampling for features to mean anything.
MIN_POINTS = 30

#: Default bound on ``inlier_rmse / threshold``. Inliers of unrelated surfaces are spread over the
#: whole threshold ball: 0.6-0.7 measured (tests/test_register.py); the same surface sampled twice
#: with noise below the voxel gives 0.15-0.35.
MAX_RMSE_RATIO = 0.55

#: Default fitness below which a registration is reported as failed. Two captures of the same
#: object from different sides overlap by 40-90 % (twin fruit pairs: see bench_fruit); clouds of
#: unrelated objects reach 0.05-0.25 after ICP, as the tests measure.
MIN_FITNESS = 0.3


class RegistrationError(PhenoMVSError):
    """The clouds could not be brought into agreement (too little overlap, unrelated clouds)."""


@dataclass
class Registration:
    """Where the source cloud lies in the target's frame, and how well it fits.

    Attributes
    ----------
    transform : (4, 4) float64
        Maps source coordinates into the target frame: ``p_t = R @ (s * p_s) + t`` with the
        rotation (times the scale) in ``[:3, :3]`` and the translation (m) in ``[:3, 3]``.
    fitness : float
        Fraction in [0, 1] of the (downsampled) source points with a target point within
        ``threshold`` after the move.
    inlier_rmse : float
        RMS distance (m) of those inlier correspondences.
    method : str
        ``"pairs+icp"``, ``"pairs"`` (ICP made it no better), ``"fpfh-ransac+icp"``.
    correspondences : int
        Inlier correspondences behind the fitness (for the pairs path without ICP: the pairs).
    threshold : float
        Inlier distance (m) used for fitness and RMSE.
    voxel : float
        Downsampling voxel (m) of the feature stage; ICP runs on clouds at half of it.
    scale : float
        Scale factor in the transform (1 for a rigid one).
    pairs_rmse : float or None
        RMS residual (m) of the manual pairs under the final transform.
    global_fitness : float or None
        Fitness of the coarse pose before ICP.
    score : float
        Mean over source points of ``max(0, 1 - (d / threshold)^2)`` (:func:`overlap_score`): the
        fitness weighted by how close the inliers lie; it ranks candidate poses.
    """

    transform: np.ndarray
    fitness: float
    inlier_rmse: float
    method: str
    correspondences: int
    threshold: float
    voxel: float
    scale: float = 1.0
    pairs_rmse: float | None = None
    global_fitness: float | None = None
    score: float = 0.0
    warnings: list[str] = field(default_factory=list)

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) rotation part (scale removed)."""
        return self.transform[:3, :3] / self.scale

    @property
    def translation(self) -> np.ndarray:
        """(3,) translation, metres."""
        return self.transform[:3, 3].copy()

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Source points (N, 3) moved into the target frame."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return points @ self.transform[:3, :3].T + self.transform[:3, 3]

    def as_dict(self) -> dict:
        """JSON-ready summary (lists instead of arrays)."""
        return {
            "method": self.method,
            "fitness": round(float(self.fitness), 6),
            "inlier_rmse": float(self.inlier_rmse),
            "threshold": float(self.threshold),
            "voxel": float(self.voxel),
            "correspondences": int(self.correspondences),
            "scale": float(self.scale),
            "pairs_rmse": None if self.pairs_rmse is None else float(self.pairs_rmse),
            "global_fitness": None if self.global_fitness is None else round(float(self.global_fitness), 6),
            "score": round(float(self.score), 6),
            "transform": [[float(v) for v in row] for row in self.transform],
            "warnings": list(self.warnings),
        }


def register_clouds(
    source: PointCloud | np.ndarray,
    target: PointCloud | np.ndarray,
    *,
    voxel: float | None = None,
    pairs: np.ndarray | None = None,
    init: np.ndarray | None = None,
    with_scale: bool = False,
    icp: bool = True,
    max_iterations: int = 50,
    ransac_iterations: int = 200_000,
    tries: int = 3,
    min_fitness: float = MIN_FITNESS,
    max_rmse_ratio: float = MAX_RMSE_RATIO,
    seed: int = 0,
) -> Registration:
    """Register ``source`` onto ``target`` (both metres) and say how well they agree.

    Parameters
    ----------
    source, target : PointCloud or (N, 3) array
    voxel : float, optional
        Feature voxel (m); default from the clouds: 1/60 of the smaller bounding-box diagonal,
        at least twice the median point spacing.
    pairs : (K, 2, 3) or (K, 6) array, optional
        Manual correspondences source -> target, K >= 3 not all on a line; they replace the
        global feature step.
    init : (4, 4) array, optional
        A known coarse pose; replaces the global step too (``pairs`` wins when both are given).
    with_scale : bool
        Also estimate a scale factor (pairs and ICP); for clouds of unknown relative scale.
    icp : bool
        Refine the coarse pose with ICP (point-to-plane; point-to-point with a scale).
    max_iterations : int
        ICP iterations at each of the three correspondence distances.
    ransac_iterations : int
        RANSAC iterations of each global try.
    tries : int
        Seeded RANSAC tries; the one with the best refined fitness is kept. Tries stop early once
        one reaches a fitness of 0.9.
    min_fitness : float
        Below this the registration raises :class:`RegistrationError`; 0 never raises.
    max_rmse_ratio : float
        The registration also fails when ``inlier_rmse`` exceeds this fraction of ``threshold``:
        inliers spread like chance encounters, not like one surface seen twice; ``inf`` never
        raises.
    seed : int
        Seed of Open3D's random generator (deterministic results).

    Returns
    -------
    Registration

    Raises
    ------
    EmptyCloudError
        A cloud has too few finite points.
    PhenoMVSError
        Malformed pairs.
    RegistrationError
        Fitness below ``min_fitness``: the message says so and suggests manual pairs.
    """
    src = _points_of(source, "source")
    dst = _points_of(target, "target")
    if voxel is None:
        voxel = default_voxel(src, dst)
    if not (np.isfinite(voxel) and voxel > 0):
        raise PhenoMVSError(f"registration voxel must be a positive length in metres, got {voxel}")
    voxel = float(voxel)
    threshold = voxel
    # Work about the clouds' centroids: ICP linearises the rotation about the origin, and a cloud
    # metres away from it (a greenhouse map frame) would turn a small rotation into a large error.
    src_origin, dst_origin = src.mean(axis=0), dst.mean(axis=0)
    src, dst = src - src_origin, dst - dst_origin
    to_centred, from_centred = _translation(-src_origin), _translation(dst_origin)
    fine_src, fine_dst = _o3d_cloud(src, voxel / 2), _o3d_cloud(dst, voxel / 2)
    _estimate_normals(fine_dst, voxel)  # point-to-plane ICP needs the target's normals only

    warnings: list[str] = []
    pairs_array = None if pairs is None else as_pairs(pairs)
    if pairs_array is not None:
        coarse = [_centred(fit_pairs(pairs_array, with_scale=with_scale), to_centred, from_centred)]
        method = "pairs"
    elif init is not None:
        init = np.asarray(init, dtype=np.float64)
        if init.shape != (4, 4) or not np.isfinite(init).all():
            raise PhenoMVSError(f"init must be a finite 4x4 transform, got shape {init.shape}")
        coarse = [_centred(init, to_centred, from_centred)]
        method = "init"
    else:
        coarse = None
        method = "fpfh-ransac"

    if coarse is None:
        best = _global_then_icp(src, dst, fine_src, fine_dst, voxel, threshold, with_scale, icp,
                                max_iterations, ransac_iterations, max(1, int(tries)), seed)
    else:
        best = _refine_candidate(coarse[0], fine_src, fine_dst, voxel, threshold, with_scale, icp, max_iterations)
        if best.icp_used:
            method = f"{method}+icp"
    if best.icp_used and coarse is None:
        method = f"{method}+icp"

    transform = from_centred @ best.transform @ to_centred
    scale = float(np.cbrt(abs(np.linalg.det(transform[:3, :3]))))
    pairs_rmse = None
    if pairs_array is not None:
        moved = pairs_array[:, 0] @ transform[:3, :3].T + transform[:3, 3]
        pairs_rmse = float(np.sqrt(np.mean(np.sum((moved - pairs_array[:, 1]) ** 2, axis=1))))
    result = Registration(
        transform=transform, fitness=best.fitness, inlier_rmse=best.rmse, method=method,
        correspondences=best.correspondences if best.correspondences else (0 if pairs_array is None
                                                                            else len(pairs_array)),
        threshold=threshold, voxel=voxel, scale=scale, pairs_rmse=pairs_rmse,
        global_fitness=best.coarse_fitness, score=best.score, warnings=warnings)
    if result.fitness < min_fitness:
        raise RegistrationError(
            f"registration failed: fitness {result.fitness:.2f} is below {min_fitness:.2f} (only "
            f"{100 * result.fitness:.0f} % of the source points lie within {1000 * threshold:.1f} mm of the target "
            f"after {method}); the clouds may not overlap or be at different scales: give three or more "
            f"corresponding points with --pairs")
    if result.inlier_rmse > max_rmse_ratio * threshold:
        raise RegistrationError(
            f"registration failed: the inlier RMSE {1000 * result.inlier_rmse:.2f} mm is "
            f"{result.inlier_rmse / threshold:.2f} of the {1000 * threshold:.1f} mm inlier distance (at most "
            f"{max_rmse_ratio:.2f}): the matched points lie no closer than chance would put them, so the clouds "
            f"do not show the same surface; give three or more corresponding points with --pairs (or a larger "
            f"voxel for a noisy cloud)")
    return result


def default_voxel(source: np.ndarray, target: np.ndarray) -> float:
    """Feature voxel (m) for two clouds: 1/60 of the smaller bounding-box diagonal, at least
    twice the larger median point spacing (so each voxel holds points), from (N, 3) arrays."""
    from phenomvs.cloud.filters import median_spacing

    diagonals = [float(np.linalg.norm(np.ptp(p, axis=0))) for p in (source, target)]
    spacing = max(median_spacing(source), median_spacing(target))
    voxel = max(min(diagonals) / 60.0, 2.0 * spacing)
    if not voxel > 0:
        raise EmptyCloudError("cannot register: a cloud has all its points at one place")
    return voxel


def as_pairs(pairs) -> np.ndarray:
    """Correspondences as a (K, 2, 3) float64 array from (K, 2, 3) or (K, 6); K >= 3, finite,
    not all on one line (else :class:`PhenoMVSError`)."""
    array = np.asarray(pairs, dtype=np.float64)
    if array.ndim == 2 and array.shape[1] == 6:
        array = array.reshape(-1, 2, 3)
    if array.ndim != 3 or array.shape[1:] != (2, 3):
        raise PhenoMVSError(f"pairs must be a (K, 2, 3) or (K, 6) array of source -> target points, "
                            f"got shape {array.shape}")
    if len(array) < 3:
        raise PhenoMVSError(f"registration from pairs needs at least 3 correspondences, got {len(array)}")
    if not np.isfinite(array).all():
        raise PhenoMVSError("pairs hold NaN or infinite coordinates")
    for side, name in ((0, "source"), (1, "target")):
        centred = array[:, side] - array[:, side].mean(axis=0)
        singular = np.linalg.svd(centred, compute_uv=False)
        if singular[0] == 0 or singular[1] < 1e-6 * singular[0]:
            raise PhenoMVSError(f"the {name} points of the pairs lie on one line (or one point): "
                                f"give at least 3 points that span a triangle")
    return array


def fit_pairs(pairs, *, with_scale: bool = False) -> np.ndarray:
    """Least-squares transform (4, 4) mapping ``pairs[:, 0]`` onto ``pairs[:, 1]`` (Kabsch;
    Umeyama when ``with_scale``). ``pairs``: (K, 2, 3) or (K, 6), metres."""
    pairs = as_pairs(pairs)
    src, dst = pairs[:, 0], pairs[:, 1]
    mean_src, mean_dst = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mean_src, dst - mean_dst
    u, singular, vt = np.linalg.svd(b.T @ a / len(pairs))
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:  # a reflection fits best: take the nearest rotation
        sign[2] = -1.0
    rotation = u @ np.diag(sign) @ vt
    scale = 1.0
    if with_scale:
        variance = float(np.mean(np.sum(a**2, axis=1)))
        scale = float(np.sum(singular * sign) / variance)
    transform = np.eye(4)
    transform[:3, :3] = scale * rotation
    transform[:3, 3] = mean_dst - scale * rotation @ mean_src
    return transform


def read_pairs(path: str | Path) -> np.ndarray:
    """Read a pair file (module docstring) into a (K, 2, 3) array; bad files raise PhenoMVSError."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise PhenoMVSError(f"{path}: cannot read the pair file ({exc.strerror or exc})") from None
    rows = []
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.replace(",", " ").replace(";", " ").split()
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            if not rows and not any(_is_number(t) for t in tokens):  # a header of column names
                continue
            raise PhenoMVSError(f"{path}:{number}: not six numbers: {line!r}") from None
        if len(values) != 6:
            raise PhenoMVSError(f"{path}:{number}: expected six numbers x_src y_src z_src x_dst y_dst z_dst, "
                                f"got {len(values)}")
        rows.append(values)
    if not rows:
        raise PhenoMVSError(f"{path}: no correspondences (one line each: x_src y_src z_src x_dst y_dst z_dst)")
    try:
        return as_pairs(np.array(rows))
    except PhenoMVSError as exc:
        raise PhenoMVSError(f"{path}: {exc}") from None


def write_pairs(path: str | Path, pairs) -> Path:
    """Write correspondences (K, 2, 3) or (K, 6) in the format :func:`read_pairs` reads."""
    pairs = np.asarray(pairs, dtype=np.float64).reshape(-1, 6)
    path = Path(path)
    lines = ["# x_src y_src z_src x_dst y_dst z_dst (metres)"]
    lines += [" ".join(f"{v:.9g}" for v in row) for row in pairs]
    path.write_text("\n".join(lines) + "\n")
    return path


def rotation_angle_deg(rotation: np.ndarray) -> float:
    """Angle (degrees) of a 3x3 rotation, e.g. of ``R_est @ R_true.T`` for an error."""
    cosine = (np.trace(np.asarray(rotation, dtype=np.float64)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))


# -- internals -----------------------------------------------------------------------------------

@dataclass
class _Candidate:
    transform: np.ndarray
    fitness: float
    rmse: float
    correspondences: int
    coarse_fitness: float | None
    icp_used: bool
    score: float


def _translation(offset: np.ndarray) -> np.ndarray:
    transform = np.eye(4)
    transform[:3, 3] = offset
    return transform


def _centred(transform: np.ndarray, to_centred: np.ndarray, from_centred: np.ndarray) -> np.ndarray:
    """A transform between the original frames, expressed between the centred ones."""
    return np.linalg.inv(from_centred) @ transform @ np.linalg.inv(to_centred)


def _points_of(cloud, name: str) -> np.ndarray:
    points = cloud.points if isinstance(cloud, PointCloud) else np.asarray(cloud, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise PhenoMVSError(f"{name} must be a point cloud or an (N, 3) array, got shape {points.shape}")
    points = points[np.isfinite(points).all(axis=1)]
    if len(points) < MIN_POINTS:
        raise EmptyCloudError(f"cannot register: the {name} cloud has {len(points)} finite points "
                              f"(at least {MIN_POINTS} needed)")
    return np.ascontiguousarray(points, dtype=np.float64)


def _o3d_cloud(points: np.ndarray, voxel: float) -> o3d.geometry.PointCloud:
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return cloud.voxel_down_sample(voxel)


def _estimate_normals(cloud: o3d.geometry.PointCloud, voxel: float) -> None:
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.0 * voxel, max_nn=30))


def _features(points: np.ndarray, voxel: float):
    cloud = _o3d_cloud(points, voxel)
    if len(cloud.points) < MIN_POINTS:
        raise EmptyCloudError(f"cannot register: only {len(cloud.points)} points remain at a {1000 * voxel:.1f} mm "
                              f"voxel (at least {MIN_POINTS} needed); give a smaller voxel")
    _estimate_normals(cloud, voxel)
    feature = _reg.compute_fpfh_feature(cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * voxel, max_nn=100))
    return cloud, feature


def _global_then_icp(src, dst, fine_src, fine_dst, voxel, threshold, with_scale, icp, max_iterations,
                     ransac_iterations, tries, seed) -> _Candidate:
    coarse_src, feature_src = _features(src, voxel)
    coarse_dst, feature_dst = _features(dst, voxel)
    checkers = [_reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                _reg.CorrespondenceCheckerBasedOnDistance(1.5 * voxel)]
    best: _Candidate | None = None
    for attempt in range(tries):
        o3d.utility.random.seed(int(seed) + attempt)
        # Open3D warns when the mutual filter leaves few matches (unrelated clouds); the fitness says it.
        # Its RANSAC draws hypotheses in parallel threads, whose interleaving changes the result
        # from run to run; one thread makes the seeded draw reproducible.
        threads = o3d.utility.get_max_threads()
        o3d.utility.set_max_threads(1)
        try:
            with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
                coarse = _reg.registration_ransac_based_on_feature_matching(
                    coarse_src, coarse_dst, feature_src, feature_dst, True, 1.5 * voxel,
                    _reg.TransformationEstimationPointToPoint(with_scale), 3, checkers,
                    _reg.RANSACConvergenceCriteria(int(ransac_iterations), 0.9999))
        finally:
            o3d.utility.set_max_threads(threads)
        candidate = _refine_candidate(np.asarray(coarse.transformation), fine_src, fine_dst, voxel, threshold,
                                      with_scale, icp, max_iterations)
        candidate.coarse_fitness = float(coarse.fitness)
        if best is None or candidate.score > best.score:
            best = candidate
        if best.fitness >= 0.9:
            break
    assert best is not None
    return best


def overlap_score(moved_source: np.ndarray, target_tree: cKDTree, threshold: float
                  ) -> tuple[float, float, int, float]:
    """How well source points (N, 3), already moved, lie on a target (a ``cKDTree`` of its points).

    Returns ``(fitness, inlier_rmse (m), inliers, score)``. The score is the mean over source
    points of ``max(0, 1 - (d / threshold)^2)``: like the fitness it counts overlap, but a pose
    whose inliers sit at the edge of the threshold ball scores less than one that lays the
    surfaces onto each other. Fitness alone prefers a slightly wrong pose in partial overlaps
    (more points just within reach).
    """
    distance, _ = target_tree.query(moved_source, distance_upper_bound=threshold)
    inlier = np.isfinite(distance)
    count = int(inlier.sum())
    fitness = count / max(len(moved_source), 1)
    rmse = float(np.sqrt(np.mean(distance[inlier] ** 2))) if count else 0.0
    score = float(np.sum(1.0 - (distance[inlier] / threshold) ** 2)) / max(len(moved_source), 1)
    return fitness, rmse, count, score


def _evaluate(transform: np.ndarray, fine_src, target_tree, threshold: float) -> tuple[float, float, int, float]:
    moved = np.asarray(fine_src.points) @ transform[:3, :3].T + transform[:3, 3]
    return overlap_score(moved, target_tree, threshold)


def _refine_candidate(coarse: np.ndarray, fine_src, fine_dst, voxel, threshold, with_scale, icp,
                      max_iterations) -> _Candidate:
    tree = cKDTree(np.asarray(fine_dst.points))
    coarse = np.array(coarse, dtype=np.float64)
    fitness, rmse, count, score = _evaluate(coarse, fine_src, tree, threshold)
    candidate = _Candidate(coarse, fitness, rmse, count, fitness, False, score)
    if not icp:
        return candidate
    transform = coarse
    criteria = _reg.ICPConvergenceCriteria(1e-7, 1e-7, int(max_iterations))
    # Shrinking reach, each with a robust (Tukey) weight at the reach: points of one cloud that
    # the other never saw (partial overlap) pull little once they are far.
    for distance in (2.0 * voxel, 1.0 * voxel, 0.5 * voxel):
        kernel = _reg.TukeyLoss(k=distance)
        if with_scale:
            estimation = _reg.TransformationEstimationPointToPoint(True)
        else:
            estimation = _reg.TransformationEstimationPointToPlane(kernel)
        step = _reg.registration_icp(fine_src, fine_dst, distance, transform, estimation, criteria)
        if len(step.correspondence_set) >= 6:
            transform = np.asarray(step.transformation, dtype=np.float64)
    fitness, rmse, count, score = _evaluate(transform, fine_src, tree, threshold)
    if score >= candidate.score:
        return _Candidate(transform, fitness, rmse, count, candidate.coarse_fitness, True, score)
    return candidate


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True
