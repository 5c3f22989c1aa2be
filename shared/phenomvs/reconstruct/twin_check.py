"""Accuracy of a reconstruction against a rendered twin capture (true cameras and mesh).

Camera centres are aligned to the true ones by a similarity (Umeyama); its scale is the scale
error of a metric reconstruction (1.0 is exact) and the residual distances of the centres, over
the ring radius, the pose error. The dense cloud, moved by that similarity, is compared with the
mesh surface the true cameras see (rays cast from every photo), so surfaces no photo shows (the
pot's inside, the undersides of low leaves) do not count as misses.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from phenomvs.evaluate import CloudDistances


def umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity ``dst ~ s R src + t`` (least squares) between matched (N, 3) point sets: (s, R, t)."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / (a**2).sum(axis=1).mean())
    return s, R, mu_d - s * R @ mu_s


def camera_accuracy(cameras_path: Path, truth_path: Path) -> dict:
    """Centres of a reconstruction's ``cameras.json`` against a capture's, after a similarity alignment.

    Returns ``scale`` (truth per reconstruction unit), ``matched``, ``ring_radius`` (m, median
    horizontal distance of the true centres from the z axis), ``mean_error``/``max_error`` (m),
    ``max_error_over_radius`` and the 4 x 4 ``transform`` (reconstruction to truth).
    """
    predicted = {c["name"]: np.asarray(c["centre"], dtype=float) for c in json.loads(Path(cameras_path).read_text())["images"]}
    true = {c["name"]: np.asarray(c["centre"], dtype=float) for c in json.loads(Path(truth_path).read_text())["images"]}
    names = sorted(set(predicted) & set(true))
    src = np.array([predicted[n] for n in names])
    dst = np.array([true[n] for n in names])
    s, R, t = umeyama(src, dst)
    errors = np.linalg.norm((s * src @ R.T + t) - dst, axis=1)
    radius = float(np.median(np.linalg.norm(dst[:, :2], axis=1)))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = s * R, t
    return {"scale": s, "matched": len(names), "true_cameras": len(true), "ring_radius": radius,
            "mean_error": float(errors.mean()), "max_error": float(errors.max()),
            "max_error_over_radius": float(errors.max() / radius), "transform": T.tolist()}


def visible_surface(mesh_path: Path, truth_path: Path, step: int = 4) -> np.ndarray:
    """Points (N, 3) of the true mesh hit by rays through every ``step``-th pixel of every true camera."""
    import open3d as o3d

    from phenomvs.cloud.io import read_mesh

    scene = _raycasting_scene(read_mesh(mesh_path))
    hits = []
    for cam in json.loads(Path(truth_path).read_text())["images"]:
        R, t = np.asarray(cam["R"]), np.asarray(cam["t"])
        centre = -R.T @ t
        ys, xs = np.mgrid[0:cam["height"]:step, 0:cam["width"]:step].astype(np.float64)
        rays = np.stack([(xs + 0.5 - cam["cx"]) / cam["fx"], (ys + 0.5 - cam["cy"]) / cam["fy"],
                         np.ones_like(xs)], axis=-1).reshape(-1, 3) @ R  # R^T per ray: camera to world
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        query = np.hstack([np.broadcast_to(centre, rays.shape), rays]).astype(np.float32)
        t_hit = scene.cast_rays(o3d.core.Tensor(query))["t_hit"].numpy()
        ok = np.isfinite(t_hit)
        hits.append(centre + rays[ok] * t_hit[ok, None])
    return np.concatenate(hits)


def cloud_accuracy(cloud_points: np.ndarray, transform: np.ndarray, mesh_path: Path, truth_path: Path,
                   thresholds=(0.003, 0.005), floor_margin: float = 0.005, step: int = 2) -> dict:
    """Cloud (N, 3), moved by ``transform`` (4 x 4), against the visible true surface.

    Only cloud points inside the mesh's bounding box (2 cm margin) and above the floor the pot
    stands on (its lowest point + ``floor_margin``) are compared: the floor, markers and backdrop are
    not in the mesh. Accuracy (the cloud's side: precision, ``median_error``, ``p90_error``) is each
    point's distance to the mesh's surface, exact; completeness (recall) is each point of the visible
    surface (:func:`visible_surface` at ``step``) to its nearest cloud point. The cloud's points are
    not measured to the nearest of those samples: they lie 7 mm apart in each 640 px photo at step 4,
    and a cloud exactly on the surface measured a Chamfer distance of 1.0 mm and a median error of 1.3.
    Returns ``chamfer``, ``hausdorff``, precision, recall and F-score at each threshold (m), the median
    and 90th percentile of the cloud-to-mesh distance, and the points used.
    """
    import open3d as o3d
    from scipy.spatial import cKDTree

    from phenomvs.cloud.io import read_mesh

    T = np.asarray(transform, dtype=float)
    points = np.asarray(cloud_points, dtype=float) @ T[:3, :3].T + T[:3, 3]
    mesh = read_mesh(mesh_path)
    lo, hi = mesh.vertices.min(axis=0) - 0.02, mesh.vertices.max(axis=0) + 0.02
    lo[2] = mesh.vertices[:, 2].min() + floor_margin
    inside = np.all((points >= lo) & (points <= hi), axis=1)
    points = points[inside]
    reference = visible_surface(mesh_path, truth_path, step)
    reference = reference[reference[:, 2] >= lo[2]]
    out = {"points_compared": int(len(points)), "reference_points": int(len(reference))}
    if len(points) == 0:
        return out | {"chamfer": float("inf"), "f_score_5mm": 0.0}
    to_mesh = _raycasting_scene(mesh).compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy().astype(float)
    to_cloud, _ = cKDTree(points).query(reference)
    out["median_error"] = float(np.median(to_mesh))
    out["p90_error"] = float(np.percentile(to_mesh, 90))
    for threshold in thresholds:
        d = CloudDistances.from_distances(to_mesh, to_cloud, threshold)
        key = f"{threshold * 1000:g}mm"
        out["chamfer"], out["hausdorff"] = d.chamfer, d.hausdorff
        out[f"precision_{key}"], out[f"recall_{key}"], out[f"f_score_{key}"] = d.precision, d.recall, d.f_score
    return out


def _raycasting_scene(mesh):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
    return scene
