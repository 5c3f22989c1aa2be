"""Sampling a twin's mesh into a point cloud with the defects of multi-view stereo.

:func:`sample_cloud` draws points on the mesh surface (area-weighted, then
thinned by a smooth density field and by what the virtual cameras see),
adds noise, shading and outliers, and moves the cloud to a random pose. The
cloud carries the fields ``label`` and ``instance`` (int32) of the face each
point came from; outliers are ``label`` 0 (background), ``instance`` 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phenomvs.cloud.mesh import TriangleMesh
from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.labels import INSTANCE_FIELD, LABEL_FIELD, Organ
from phenomvs.synth import defects as mvs
from phenomvs.synth.defects import MVSDefects
from phenomvs.synth.visibility import camera_rings, estimated_view_counts, raycasting_scene

#: Rounds of drawing more candidates before giving up on reaching ``n_points`` visible points.
MAX_ROUNDS = 6


@dataclass
class SurfaceSample:
    """Points drawn on a mesh: positions (N, 3), unit face normals (N, 3), colours (N, 3), and face indices (N,)."""

    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    faces: np.ndarray

    def select(self, index: np.ndarray) -> "SurfaceSample":
        return SurfaceSample(self.points[index], self.normals[index], self.colors[index], self.faces[index])

    @staticmethod
    def concatenate(samples: list["SurfaceSample"]) -> "SurfaceSample":
        return SurfaceSample(*(np.concatenate([getattr(s, name) for s in samples])
                               for name in ("points", "normals", "colors", "faces")))


class SurfaceSampler:
    """Draws points uniformly by area (times optional face weights) on one mesh.

    The per-face tables (cumulative weights, unit normals) are built once,
    so drawing in several rounds costs only the draws.
    """

    def __init__(self, mesh: TriangleMesh, face_weights: np.ndarray | None = None) -> None:
        self.mesh = mesh
        corners = mesh.vertices[mesh.triangles]
        cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        double_area = np.linalg.norm(cross, axis=1)
        # Zero-area faces get no weight, so their (undefined) normal is never used.
        self.face_normals = cross / np.where(double_area > 0.0, double_area, 1.0)[:, None]
        weights = 0.5 * double_area if face_weights is None else 0.5 * double_area * face_weights
        self._cumulative = np.cumsum(weights)

    def sample(self, count: int, rng: np.random.Generator) -> SurfaceSample:
        """``count`` points; uniform barycentric coordinates by the square-root trick.

        Colours are the barycentric blend of the vertex colours (grey where
        the mesh has none).
        """
        mesh = self.mesh
        total = self._cumulative[-1]
        faces = np.searchsorted(self._cumulative, rng.random(count) * total, side="right")
        root, second = np.sqrt(rng.random(count)), rng.random(count)
        barycentric = np.column_stack([1.0 - root, root * (1.0 - second), root * second])
        corners = mesh.triangles[faces]
        points = np.einsum("nk,nkd->nd", barycentric, mesh.vertices[corners])
        if mesh.vertex_colors is None:
            colors = np.full((count, 3), 0.5)
        else:
            colors = np.einsum("nk,nkd->nd", barycentric, mesh.vertex_colors[corners].astype(np.float64))
        return SurfaceSample(points, self.face_normals[faces], colors, faces)


def sample_cloud(mesh: TriangleMesh, n_points: int, rng: np.random.Generator,
                 defects: MVSDefects = MVSDefects()) -> tuple[PointCloud, np.ndarray]:
    """A point cloud of ``n_points`` points sampled from ``mesh`` as an MVS reconstruction would give it.

    Parameters
    ----------
    mesh : a labelled mesh (face fields ``label``, ``instance`` and,
        optionally, ``two_sided``; faces without it count as two-sided)
    n_points : points in the returned cloud, outliers included
    rng : the only source of randomness: the same generator state gives a
        byte-identical cloud
    defects : what to do to the ideal sample

    Returns
    -------
    cloud : PointCloud with colours and int32 fields ``label`` and ``instance``
    pose : (4, 4) rigid transform from the mesh's (model) frame to the cloud's
    """
    n_outliers = int(round(defects.outlier_fraction * n_points))
    n_clustered = int(round(defects.cluster_fraction * n_points)) if defects.clusters > 0 else 0
    n_surface = n_points - n_outliers - n_clustered
    if n_surface <= 0:
        raise ValueError(f"n_points={n_points} leaves no surface points after the outliers")

    surface = _visible_surface(mesh, n_surface, rng, defects)
    points = surface.points
    if defects.noise_sigma > 0.0:
        points = mvs.add_noise(points, surface.normals, defects.noise_sigma, defects.noise_tangential, rng)
    colors = mvs.shade_colors(surface.colors, surface.normals, defects.shading, defects.color_jitter, rng)
    labels = mesh.face_fields[LABEL_FIELD][surface.faces].astype(np.int32)
    instances = mesh.face_fields[INSTANCE_FIELD][surface.faces].astype(np.int32)

    low, high = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    stray = mvs.scattered_outliers(low, high, n_outliers, defects.outlier_margin, rng)
    if n_clustered:
        clustered = mvs.floating_clusters(surface.points, n_clustered, defects.clusters, defects.cluster_sigma, rng)
        stray = np.vstack([stray, clustered])
    points = np.vstack([points, stray])
    colors = np.vstack([colors, mvs.outlier_colors(len(stray), rng)])
    labels = np.concatenate([labels, np.full(len(stray), Organ.BACKGROUND, dtype=np.int32)])
    instances = np.concatenate([instances, np.zeros(len(stray), dtype=np.int32)])

    # An MVS cloud's point order says nothing about the points; do not let the outliers sit at the end.
    order = rng.permutation(n_points) if len(stray) else np.arange(n_points)
    cloud = PointCloud(points[order], colors=colors[order],
                       fields={LABEL_FIELD: labels[order], INSTANCE_FIELD: instances[order]})
    pose = mvs.random_pose(defects.max_translation, rng) if defects.random_pose else np.eye(4)
    return cloud.transformed(pose), pose


def _visible_surface(mesh: TriangleMesh, count: int, rng: np.random.Generator, defects: MVSDefects) -> SurfaceSample:
    """Exactly ``count`` surface points, denser where the density field and the views say.

    The density field weights the faces directly. Visibility cannot be
    known before sampling, so candidates are drawn in rounds, the hidden
    ones and (by chance) some of those seen by few cameras dropped, until
    enough are left; then ``count`` of them are kept at random.
    """
    face_weights = None
    if defects.density_variation > 0.0:
        centroids = mesh.vertices[mesh.triangles].mean(axis=1)
        field = mvs.smooth_field(centroids, defects.density_length, rng)
        face_weights = np.exp(defects.density_variation * field)
    sampler = SurfaceSampler(mesh, face_weights)
    if not defects.occlusion:
        return sampler.sample(count, rng)

    scene = raycasting_scene(mesh)
    cameras = camera_rings(mesh.vertices.min(axis=0), mesh.vertices.max(axis=0), defects.cameras,
                           defects.camera_elevations, defects.camera_distance, rng)
    two_sided_faces = mesh.face_fields.get("two_sided", np.ones(len(mesh.triangles), dtype=np.uint8)).astype(bool)

    kept: list[SurfaceSample] = []
    have, draw = 0, min(count, 20_000)  # a pilot round measures how many candidates survive
    for _ in range(MAX_ROUNDS):
        candidates = sampler.sample(draw, rng)
        views, enough = estimated_view_counts(scene, candidates.points, candidates.normals,
                                              two_sided_faces[candidates.faces], cameras, rng,
                                              min_views=defects.min_views, max_view_angle=defects.max_view_angle)
        accepted = rng.random(draw) < reconstruction_chance(views, defects, enough)
        kept.append(candidates.select(accepted))
        have += int(accepted.sum())
        if have >= count:
            break
        rate = max(accepted.mean(), 0.02)
        draw = int(1.05 * (count - have) / rate) + 1000
    else:
        raise ValueError(f"only {have} of {count} sampled points are seen by {defects.min_views} cameras")
    pool = SurfaceSample.concatenate(kept)
    return pool.select(np.sort(rng.choice(have, size=count, replace=False)))


def reconstruction_chance(views: np.ndarray, defects: MVSDefects, enough: np.ndarray | None = None) -> np.ndarray:
    """Probability (N,) that MVS reconstructs a point seen by ``views`` cameras.

    Nothing where fewer than ``min_views`` cameras see it (``enough``, by
    default ``views >= min_views``); above, it grows in proportion to the
    views up to ``view_saturation``: the more photos see a patch, the more
    depth maps agree on it.
    """
    enough = views >= defects.min_views if enough is None else enough
    saturation = max(defects.min_views, defects.view_saturation)
    return np.where(enough, np.minimum(views, saturation) / saturation, 0.0)
