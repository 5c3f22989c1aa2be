"""Dense depth maps on a CPU: rectified neighbour pairs, semi-global matching, left-right check.

The sparse model is undistorted (``pycolmap.undistort_images``: pinhole cameras, COLMAP's dense
workspace layout). Each image is paired with its best neighbours (most shared sparse points,
3-40 degrees apart); each pair is rectified (own rotation, intrinsics chosen here rather than by
``cv2.stereoRectify``, whose scaling breaks for converging views), matched with OpenCV's
StereoSGBM both ways, checked left-right, and turned into depths for *both* images. The depths
of an image's pairs are merged, trimmed at depth edges (where SGBM smears the foreground over the
background), given normals from their gradients and written as ``stereo/depth_maps/NAME.geometric.bin``
and ``stereo/normal_maps/NAME.geometric.bin`` for :func:`phenomvs.reconstruct.fusion.fuse`.
With CUDA, COLMAP's own PatchMatch writes those maps instead (:func:`patch_match`).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from phenomvs.errors import PhenoMVSError

#: Disparity margin (px) kept at either end of the SGBM search range.
MARGIN = 4


def undistort(model_dir: Path, image_dir: Path, dense_dir: Path, max_size: int) -> None:
    """Undistorted images, pinhole model and stereo folders in ``dense_dir`` (COLMAP workspace)."""
    import pycolmap

    dense_dir = Path(dense_dir)
    if dense_dir.exists():
        shutil.rmtree(dense_dir)
    options = pycolmap.UndistortCameraOptions()
    options.max_image_size = max_size
    pycolmap.undistort_images(dense_dir, model_dir, image_dir, output_type="COLMAP", undistort_options=options)


@dataclass(frozen=True)
class View:
    """An undistorted image: ``K`` (3, 3), world-to-camera ``R`` (3, 3) and ``t`` (3,), ``centre`` (3,)."""

    image_id: int
    name: str
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    @property
    def centre(self) -> np.ndarray:
        return -self.R.T @ self.t


def views_of(reconstruction) -> dict[int, View]:
    out = {}
    for image_id in reconstruction.reg_image_ids():
        image = reconstruction.image(image_id)
        camera = reconstruction.camera(image.camera_id)
        pose = image.cam_from_world()
        out[image_id] = View(image_id, image.name, np.asarray(camera.calibration_matrix(), dtype=float),
                             np.asarray(pose.rotation.matrix(), dtype=float), np.asarray(pose.translation, dtype=float),
                             int(camera.width), int(camera.height))
    return out


def region_of_interest(reconstruction, floor_z: float | None = None) -> np.ndarray | None:
    """World box ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` of the subject of a ring capture, or None.

    In the gravity frame (z up, the ring round the z axis) the subject stands inside the camera
    ring: the box holds the sparse points within 0.6 x the ring radius (above ``floor_z`` for its
    reach, when the floor is known), with margins. None when the cameras do not surround the z
    axis (a facade, a line of photos): then every pair covers what its shared points cover.
    """
    centres = np.array([reconstruction.image(i).projection_center() for i in reconstruction.reg_image_ids()])
    if len(centres) < 6:
        return None
    azimuth = np.sort(np.arctan2(centres[:, 1], centres[:, 0]))
    gaps = np.diff(np.concatenate([azimuth, azimuth[:1] + 2 * np.pi]))
    if gaps.max() > np.radians(120):
        return None
    ring = float(np.median(np.linalg.norm(centres[:, :2], axis=1)))
    xyz = np.array([p.xyz for p in reconstruction.points3D.values()]).reshape(-1, 3)
    inside = xyz[np.linalg.norm(xyz[:, :2], axis=1) < 0.6 * ring]
    if len(inside) < 20:
        r, z_lo, z_hi = 0.5 * ring, (floor_z if floor_z is not None else -ring), float(centres[:, 2].max())
    else:
        above = inside if floor_z is None else inside[inside[:, 2] > floor_z + 0.02 * ring]
        if len(above) < 10:
            above = inside
        r = min(0.6 * ring, 1.15 * float(np.percentile(np.linalg.norm(above[:, :2], axis=1), 98)) + 0.02 * ring)
        z_lo = (floor_z if floor_z is not None else float(np.percentile(inside[:, 2], 1))) - 0.03 * ring
        # A plant's top leaves carry few sparse points: reach up to the highest camera at least.
        z_hi = max(float(np.percentile(above[:, 2], 99.5)) + 0.2 * ring, float(centres[:, 2].max()))
    return np.array([[-r, -r, z_lo], [r, r, z_hi]])


def box_corners(box: np.ndarray) -> np.ndarray:
    """The 8 corners (8, 3) of an axis-aligned box ``[[min], [max]]``."""
    return np.array([[box[i, 0], box[j, 1], box[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])


def box_cylinder(box: np.ndarray, sides: int = 16) -> np.ndarray:
    """Points (2 * sides, 3) bounding the vertical cylinder inscribed in ``box``: the corners of the
    ``sides``-gons circumscribing its top and bottom circles.

    :func:`region_of_interest` bounds the subject by a radius round the z axis, so the cylinder, not
    the box, is what must be matched: seen from the ring, the box's corners lie up to 0.41 x its
    radius nearer than the cylinder, and the near top corners of a ring looking down reach the
    cameras, which more than doubles the disparity range SGBM has to search (its cost grows with it).
    Under 50 points, so :func:`rectify` treats them as exact bounds.
    """
    centre = 0.5 * (box[0, :2] + box[1, :2])
    radius = 0.5 * float(np.min(box[1, :2] - box[0, :2])) / np.cos(np.pi / sides)
    angle = 2 * np.pi * np.arange(sides) / sides
    ring = centre + radius * np.column_stack([np.cos(angle), np.sin(angle)])
    return np.vstack([np.column_stack([ring, np.full(sides, box[k, 2])]) for k in (0, 1)])


def stereo_pairs(reconstruction, neighbours: int = 2, min_angle: float = 3.0, max_angle: float = 40.0,
                 max_tilt: float = 30.0, box: np.ndarray | None = None,
                 cylinder: bool = False) -> list[tuple[int, int, np.ndarray]]:
    """Unordered pairs ``(id_a, id_b, points)``: each image's ``neighbours`` best partners.

    Partners share sparse points and see them ``min_angle``-``max_angle`` degrees apart (median
    triangulation angle), with optical axes within ``max_tilt`` degrees of the rectified view (a
    baseline far from square to the views stretches the rectified images); the best share the
    most points. ``points``: what the pair must cover, (N, 3) world: the corners of ``box`` when
    given (with ``cylinder``, the vertical cylinder inscribed in it: :func:`box_cylinder`), else the
    shared sparse points.
    """
    tracks: dict[tuple[int, int], list[int]] = {}
    points = reconstruction.points3D
    for point_id, point in points.items():
        ids = sorted({el.image_id for el in point.track.elements})
        for i, a in enumerate(ids):
            for b in ids[i + 1:]:
                tracks.setdefault((a, b), []).append(point_id)
    views = views_of(reconstruction)
    candidates: dict[int, list[tuple[float, tuple[int, int]]]] = {}
    for (a, b), shared in tracks.items():
        if len(shared) < 20 or a not in views or b not in views:
            continue
        xyz = np.array([points[p].xyz for p in shared])
        if box is not None:  # the angle that matters is the one at the subject, not at the far backdrop
            in_box = np.all((xyz >= box[0]) & (xyz <= box[1]), axis=1)
            xyz = xyz[in_box] if in_box.sum() >= 10 else box.mean(axis=0)[None, :]
        ra = xyz - views[a].centre
        rb = xyz - views[b].centre
        cos = np.sum(ra * rb, axis=1) / (np.linalg.norm(ra, axis=1) * np.linalg.norm(rb, axis=1))
        angle = float(np.degrees(np.median(np.arccos(np.clip(cos, -1, 1)))))
        ex = views[b].centre - views[a].centre
        ex /= np.linalg.norm(ex)
        ez = views[a].R[2] + views[b].R[2]
        ez -= ex * (ez @ ex)
        ez /= np.linalg.norm(ez)
        tilt = float(np.degrees(np.arccos(min(views[a].R[2] @ ez, views[b].R[2] @ ez))))
        if min_angle <= angle <= max_angle and tilt <= max_tilt:
            score = len(xyz) * min(1.0, angle / 10.0)  # very narrow baselines give poor depth
            candidates.setdefault(a, []).append((score, (a, b)))
            candidates.setdefault(b, []).append((score, (a, b)))
    chosen = set()
    for image_id, scored in candidates.items():
        for _, pair in sorted(scored, reverse=True)[:neighbours]:
            chosen.add(pair)
    if box is not None:
        bounds = box_cylinder(box) if cylinder else box_corners(box)
        return [(a, b, bounds) for a, b in sorted(chosen)]
    return [(a, b, np.array([points[p].xyz for p in tracks[(a, b)]])) for a, b in sorted(chosen)]


@dataclass(frozen=True)
class Rectification:
    """Rectified pair: ``rotation`` world-to-rectified (3, 3) shared by both, focal ``f`` (px), principal
    points ``cx1``, ``cx2``, ``cy``, ``size`` (W, H), homographies ``H1``, ``H2`` (original px to rectified),
    ``baseline`` (world units), ``d_offset``: true disparity = SGBM disparity + ``d_offset``, and the
    SGBM range ``num_disparities``."""

    rotation: np.ndarray
    f: float
    cx1: float
    cx2: float
    cy: float
    size: tuple[int, int]
    H1: np.ndarray
    H2: np.ndarray
    baseline: float
    d_offset: float
    num_disparities: int


def rectify(left: View, right: View, points: np.ndarray, max_disparities: int = 320) -> Rectification | None:
    """Rectification of a pair from its cameras and shared world ``points`` (N, 3); None if unsuitable.

    The rectified x axis runs from the left centre to the right one, z is the mean optical axis made
    orthogonal to it. The intrinsics put the left image's content ``num_disparities`` px from the
    left border (SGBM cannot match the first columns) and shift the right one so SGBM disparities
    start near 0 for the farthest shared point.
    """
    baseline_vec = right.centre - left.centre
    baseline = float(np.linalg.norm(baseline_vec))
    if baseline <= 0:
        return None
    ex = baseline_vec / baseline
    z_mean = left.R[2] + right.R[2]
    ez = z_mean - ex * (z_mean @ ex)
    if np.linalg.norm(ez) < 1e-6:
        return None
    ez /= np.linalg.norm(ez)
    ey = np.cross(ez, ex)
    Rr = np.stack([ex, ey, ez])
    f = 0.5 * (left.K[0, 0] + right.K[0, 0])
    depth = (points - left.centre) @ ez
    centre_depth = (points.mean(axis=0) - left.centre) @ ez
    if centre_depth <= 0:
        return None
    # Box corners can lie beside or behind a camera that looks down into the box: clamp them.
    depth = np.maximum(depth, 0.25 * centre_depth)
    few = len(depth) < 50  # box corners: exact bounds; sparse points: trim outliers, widen
    z_near = depth.min() if few else np.percentile(depth, 1) / 1.25
    z_far = depth.max() if few else np.percentile(depth, 99) * 1.25
    z_near = max(z_near, 0.05 * z_far)
    d_lo, d_hi = f * baseline / z_far, f * baseline / z_near
    num = int(np.ceil((d_hi - d_lo + 2 * MARGIN) / 16.0) * 16)
    num = min(max(num, 16), max_disparities)
    K0 = np.array([[f, 0, 0], [0, f, 0], [0, 0, 1.0]])

    def bounds(view: View) -> np.ndarray:
        H = K0 @ Rr @ view.R.T @ np.linalg.inv(view.K)
        corners = np.array([[0, 0, 1], [view.width, 0, 1], [0, view.height, 1], [view.width, view.height, 1.0]])
        warped = corners @ H.T
        if np.any(warped[:, 2] <= 0):
            return None
        warped = warped[:, :2] / warped[:, 2:]
        return np.array([warped[:, 0].min(), warped[:, 0].max(), warped[:, 1].min(), warped[:, 1].max()])

    # The rectified window covers the points (their 2-98 percentile footprint, with a margin) and the
    # images' own extent, whichever is smaller: nothing outside both views can match.
    rel = (points - left.centre) @ Rr.T
    rel = rel[rel[:, 2] > 0.25 * centre_depth]
    b1, b2 = bounds(left), bounds(right)
    if b1 is None or b2 is None:
        return None
    if len(rel) == len(points):
        u = f * rel[:, 0] / rel[:, 2]
        v = f * rel[:, 1] / rel[:, 2]
        lo_u, hi_u = np.percentile(u, 2), np.percentile(u, 98)
        lo_v, hi_v = np.percentile(v, 2), np.percentile(v, 98)
        pad_u, pad_v = 0.1 * (hi_u - lo_u) + 8, 0.1 * (hi_v - lo_v) + 8
    else:  # some points beside or behind the camera: their footprint is unbounded, keep the whole view
        lo_u, hi_u, lo_v, hi_v, pad_u, pad_v = -np.inf, np.inf, -np.inf, np.inf, 0.0, 0.0
    u0, u1 = max(lo_u - pad_u, b1[0]), min(hi_u + pad_u, b1[1])
    v0, v1 = max(lo_v - pad_v, min(b1[2], b2[2])), min(hi_v + pad_v, max(b1[3], b2[3]))
    if u1 - u0 < 32 or v1 - v0 < 32:
        return None
    cy = -v0
    height = int(np.ceil(v1 - v0)) + 1
    cx1 = num - u0
    cx2 = cx1 + d_lo - MARGIN  # SGBM disparity = true disparity - d_lo + MARGIN
    width = int(np.ceil(u1 - u0)) + 2 * num + 1
    limit = 3 * max(left.width, left.height)
    if width > limit or height > limit:
        return None

    def homography(view: View, cx: float) -> np.ndarray:
        K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
        return K @ Rr @ view.R.T @ np.linalg.inv(view.K)

    return Rectification(Rr, f, cx1, cx2, cy, (width, height), homography(left, cx1), homography(right, cx2),
                         baseline, d_lo - MARGIN, num)


def sgbm_matcher(num_disparities: int, block: int = 3, min_disparity: int = 0):
    return cv2.StereoSGBM_create(minDisparity=min_disparity, numDisparities=num_disparities, blockSize=block,
                                 P1=8 * 3 * block * block, P2=32 * 3 * block * block, disp12MaxDiff=-1,
                                 uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)


def match_pair(left_img: np.ndarray, right_img: np.ndarray, rect: Rectification,
               lr_tolerance: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Left and right SGBM disparities (rectified frames, float32, NaN invalid) that pass the left-right check."""
    size = rect.size
    L = cv2.warpPerspective(left_img, rect.H1, size, flags=cv2.INTER_LINEAR, borderValue=0)
    R = cv2.warpPerspective(right_img, rect.H2, size, flags=cv2.INTER_LINEAR, borderValue=0)
    matcher = sgbm_matcher(rect.num_disparities)
    dl = matcher.compute(L, R).astype(np.float32) / 16.0
    dr = cv2.flip(matcher.compute(cv2.flip(R, 1), cv2.flip(L, 1)), 1).astype(np.float32) / 16.0
    valid_l = dl >= 0.5
    valid_r = dr >= 0.5
    # Empty borders (outside either warped image) match nothing.
    mask_l = cv2.warpPerspective(np.full(left_img.shape[:2], 255, np.uint8), rect.H1, size, flags=cv2.INTER_NEAREST)
    mask_r = cv2.warpPerspective(np.full(right_img.shape[:2], 255, np.uint8), rect.H2, size, flags=cv2.INTER_NEAREST)
    valid_l &= mask_l > 0
    valid_r &= mask_r > 0
    h, w = dl.shape
    cols = np.arange(w, dtype=np.float32)[None, :]
    x_in_r = np.clip(np.round(cols - dl).astype(np.int64), 0, w - 1)
    back = np.take_along_axis(dr, x_in_r, axis=1)
    ok_l = valid_l & (np.abs(back - dl) <= lr_tolerance) & np.take_along_axis(valid_r, x_in_r, axis=1)
    x_in_l = np.clip(np.round(cols + dr).astype(np.int64), 0, w - 1)
    fwd = np.take_along_axis(dl, x_in_l, axis=1)
    ok_r = valid_r & (np.abs(fwd - dr) <= lr_tolerance) & np.take_along_axis(valid_l, x_in_l, axis=1)
    return np.where(ok_l, dl, np.nan).astype(np.float32), np.where(ok_r, dr, np.nan).astype(np.float32)


def depth_in_view(view: View, disparity: np.ndarray, rect: Rectification, which: int) -> np.ndarray:
    """Depths (H, W) float32 in ``view``'s own pixels from a rectified disparity map (0 = none).

    ``which`` 1: the view is the pair's left image, 2: its right one. Each pixel looks up its
    rectified position (nearest, so depths do not blend across edges).
    """
    H = rect.H1 if which == 1 else rect.H2
    cx = rect.cx1 if which == 1 else rect.cx2
    ys, xs = np.mgrid[0:view.height, 0:view.width].astype(np.float64)
    pix = np.stack([xs + 0.5, ys + 0.5, np.ones_like(xs)], axis=-1) @ H.T  # pixel centres at +0.5
    u, v = pix[..., 0] / pix[..., 2], pix[..., 1] / pix[..., 2]
    d = cv2.remap(disparity, (u - 0.5).astype(np.float32), (v - 0.5).astype(np.float32), cv2.INTER_NEAREST,
                  borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))
    d_true = d + rect.d_offset
    with np.errstate(invalid="ignore", divide="ignore"):
        z_rect = np.where(d_true > 0, rect.f * rect.baseline / d_true, np.nan)
    p_rect = np.stack([(u - cx) / rect.f * z_rect, (v - rect.cy) / rect.f * z_rect, z_rect], axis=-1)
    rotation = view.R @ rect.rotation.T  # rectified frame to this camera's (same centre)
    depth = p_rect @ rotation[2]
    return np.nan_to_num(depth, nan=0.0).astype(np.float32)


def trim_edges(depth: np.ndarray, relative_jump: float = 0.03, radius: int = 1) -> np.ndarray:
    """Drop depths within ``radius`` px of a jump (neighbouring pixels differing by more than
    ``relative_jump`` x depth), where SGBM smears a foreground edge over the background. Holes are
    not edges: SGBM's speckled maps would lose most of their pixels."""
    valid = depth > 0
    d = np.where(valid, depth, 0).astype(np.float32)
    jump = np.zeros(depth.shape, bool)
    dx = np.abs(d[:, 1:] - d[:, :-1]) > relative_jump * np.maximum(d[:, 1:], d[:, :-1])
    dy = np.abs(d[1:] - d[:-1]) > relative_jump * np.maximum(d[1:], d[:-1])
    jump[:, 1:] |= dx
    jump[:, :-1] |= dx
    jump[1:] |= dy
    jump[:-1] |= dy
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    near = cv2.dilate(jump.astype(np.uint8), kernel) > 0
    return np.where(valid & ~near, depth, 0).astype(np.float32)


def merge_depths(depths: list[np.ndarray], agreement: float = 0.01) -> np.ndarray:
    """One depth map from several (0 = none): the mean of the estimates within ``agreement`` of their
    median; pixels with a single estimate keep it (fusion checks it against the other images).

    The median is taken by sorting the few estimates of each pixel rather than with ``np.nanmedian``,
    whose all-NaN warnings would need ``warnings.catch_warnings``, which is not thread-safe (the views
    are written by a thread pool).
    """
    stack = np.stack(depths).astype(np.float32)
    valid = stack > 0
    count = valid.sum(axis=0)
    ordered = np.sort(np.where(valid, stack, np.inf), axis=0)  # estimates first, then the missing (inf)
    last = len(depths) - 1
    lower = np.take_along_axis(ordered, np.clip((count - 1) // 2, 0, last)[None], axis=0)[0]
    upper = np.take_along_axis(ordered, np.clip(count // 2, 0, last)[None], axis=0)[0]
    median = np.where(count > 0, 0.5 * (lower + upper), 0).astype(np.float32)
    close = valid & (np.abs(stack - median) <= agreement * median)
    n = close.sum(axis=0)
    total = np.where(close, stack, 0).sum(axis=0)
    return np.where(n > 0, total / np.maximum(n, 1), 0).astype(np.float32)


def normals_from_depth(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) unit normals in the camera frame, facing the camera; 0 where undefined."""
    h, w = depth.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    x = (xs + 0.5 - K[0, 2]) / K[0, 0] * depth
    y = (ys + 0.5 - K[1, 2]) / K[1, 1] * depth
    P = np.stack([x, y, depth], axis=-1)
    du = np.zeros_like(P)
    dv = np.zeros_like(P)
    du[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dv[1:-1] = P[2:] - P[:-2]
    n = np.cross(dv, du)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    valid = depth > 0
    valid[:, 1:-1] &= (depth[:, 2:] > 0) & (depth[:, :-2] > 0)
    valid[1:-1] &= (depth[2:] > 0) & (depth[:-2] > 0)
    valid[[0, -1], :] = False
    valid[:, [0, -1]] = False
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.where(valid[..., None] & (norm > 0), n / norm, 0)
    flip = np.sum(n * P, axis=-1) > 0
    n[flip] *= -1
    return n.astype(np.float32)


def write_normal_map(path: Path, normals: np.ndarray) -> None:
    """Write an (H, W, 3) map of unit normals (camera frame) where COLMAP's fusion reads it.

    Fusion reads the three channels plane after plane, while ``NormalMap.from_array`` (pycolmap 4.2.1)
    keeps the array's pixel order; written as it is, two pixels in three read as a zero normal (dropped)
    and the rest as wrong ones (failing the normal check between views): on the 30-photo twin fusion kept
    184k points (Chamfer 2.6 mm, recall at 3 mm 0.82), with the channels planar 209k (2.3 mm, 0.89).
    """
    import pycolmap

    h, w, _ = normals.shape
    planar = np.ascontiguousarray(np.asarray(normals, dtype=np.float32).transpose(2, 0, 1)).reshape(h, w, 3)
    pycolmap.NormalMap.from_array(planar).write(str(path))


def sgbm_depth_maps(dense_dir: Path, neighbours: int = 2, box: np.ndarray | None = None,
                    progress: Callable[[float], None] | None = None,
                    should_cancel: Callable[[], bool] | None = None,
                    depth_filter: Callable[[str, np.ndarray], np.ndarray] | None = None,
                    max_angle: float = 40.0, max_tilt: float = 30.0, max_disparities: int = 320,
                    trim: bool = True, workers: int = -1, cylinder: bool = False) -> dict:
    """Depth and normal maps of every undistorted image in ``dense_dir`` by rectified SGBM pairs.

    ``depth_filter(name, depth)`` (optional) returns the merged (H, W) depth map of image ``name``
    with the depths it rejects set to 0 (a known volume the subject lies in, e.g. a visual hull);
    ``max_angle``, ``max_tilt``: the widest pair and the largest tilt (degrees) :func:`stereo_pairs` accepts;
    ``max_disparities``: the widest SGBM search (px, memory grows with it) :func:`rectify` may choose;
    ``trim``: apply :func:`trim_edges` to each pair's depths (off where ``depth_filter`` bounds them);
    ``workers``: pairs matched at once (-1: one a core); ``cylinder``: ``box`` bounds the subject by a
    radius round the z axis (:func:`region_of_interest`'s), so the pairs search the cylinder inside it.
    Returns stats: pairs, images with depth, mean valid fraction of the depth maps.
    """
    import pycolmap

    dense_dir = Path(dense_dir)
    reconstruction = pycolmap.Reconstruction(str(dense_dir / "sparse"))
    views = views_of(reconstruction)
    pairs = stereo_pairs(reconstruction, neighbours, max_angle=max_angle, max_tilt=max_tilt, box=box,
                         cylinder=cylinder)
    if not pairs:
        raise PhenoMVSError("no stereo pairs: neighbouring photos share too few points or are too far apart "
                            "(take photos 5-15 degrees apart)")
    per_view: dict[int, list[np.ndarray]] = {}
    for result in _map_pairs(dense_dir / "images", views, pairs, max_disparities, trim, workers, progress,
                             should_cancel):
        for image_id, depth in result:
            per_view.setdefault(image_id, []).append(depth)
    stereo = dense_dir / "stereo"
    with ThreadPoolExecutor(max_workers=pool_size(workers, len(per_view))) as pool:
        by_view = dict(zip(per_view, pool.map(
            lambda item: write_view_maps(stereo, views[item[0]], item[1], depth_filter), per_view.items())))
    written = [views[i].name for i, fraction in by_view.items() if fraction is not None]
    fractions = [f for f in by_view.values() if f is not None]
    if not written:
        raise PhenoMVSError("dense matching found no depth (textureless or blurred photos?)")
    (dense_dir / "stereo" / "fusion.cfg").write_text("".join(f"{name}\n" for name in sorted(written)))
    return {"method": "sgbm", "pairs": len(pairs), "images_with_depth": len(written),
            "mean_valid_fraction": float(np.mean(fractions))}


def write_view_maps(stereo_dir: Path, view: View, depths: list[np.ndarray],
                    depth_filter: Callable[[str, np.ndarray], np.ndarray] | None = None) -> float | None:
    """Merge one view's depth maps, give them normals and write both as fusion reads them
    (``stereo_dir/{depth,normal}_maps/NAME.geometric.bin``); returns the valid fraction, or None when
    fewer than 100 pixels have a depth (nothing written)."""
    import pycolmap

    depth = merge_depths(depths)
    if depth_filter is not None:
        depth = depth_filter(view.name, depth)
    if (depth > 0).sum() < 100:
        return None
    normals = normals_from_depth(depth, view.K)
    depth[np.all(normals == 0, axis=-1)] = 0
    target = stereo_dir / "depth_maps" / f"{view.name}.geometric.bin"
    target.parent.mkdir(parents=True, exist_ok=True)
    normal_target = stereo_dir / "normal_maps" / f"{view.name}.geometric.bin"
    normal_target.parent.mkdir(parents=True, exist_ok=True)
    d = depth[depth > 0]
    pycolmap.DepthMap.from_array(depth, float(d.min()), float(d.max())).write(str(target))
    write_normal_map(normal_target, normals)
    return float((depth > 0).mean())


def pair_depths(image_dir: Path, va: View, vb: View, points: np.ndarray, max_disparities: int = 320,
                trim: bool = True) -> list[tuple[int, np.ndarray]]:
    """Depth maps (each in its own view's pixels, 0 = none) that one rectified SGBM pair gives its two
    views: ``[(image_id, depth), ...]``, empty when the pair cannot be rectified."""
    # The left image is the one whose partner lies to its right (positive disparities).
    if (va.R @ vb.centre + va.t)[0] < 0:
        va, vb = vb, va
    rect = rectify(va, vb, points, max_disparities)
    if rect is None:
        return []
    flags = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
    left, right = (cv2.imread(str(Path(image_dir) / v.name), flags) for v in (va, vb))
    dl, dr = match_pair(left, right, rect)
    edges = trim_edges if trim else (lambda depth: depth)
    return [(va.image_id, edges(depth_in_view(va, dl, rect, 1))), (vb.image_id, edges(depth_in_view(vb, dr, rect, 2)))]


def pool_size(workers: int, tasks: int) -> int:
    """Threads for ``tasks`` pairs: ``workers`` (-1: the cores this process may use), at most one a task."""
    import os

    if workers < 0:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(workers, tasks))


def _map_pairs(image_dir: Path, views: dict[int, View], pairs: list, max_disparities: int, trim: bool,
               workers: int, progress: Callable[[float], None] | None,
               should_cancel: Callable[[], bool] | None):
    """:func:`pair_depths` of every pair, in pair order, ``pool_size`` pairs at a time.

    Threads rather than processes: OpenCV and NumPy release the GIL in the heavy calls (SGBM, warps,
    remaps, array arithmetic), and a service worker (Celery's daemonic pool) may not start child
    processes. Each thread runs OpenCV single-threaded (restored afterwards), so the threads do not
    oversubscribe the cores; the NumPy steps between OpenCV calls, serial before, now overlap.
    """
    from phenomvs.reconstruct.progress import Cancelled

    n = pool_size(workers, len(pairs))
    previous = cv2.getNumThreads()
    if n > 1:
        cv2.setNumThreads(1)
    try:
        with ThreadPoolExecutor(max_workers=n) as pool:
            futures = [pool.submit(pair_depths, image_dir, views[a], views[b], points, max_disparities, trim)
                       for a, b, points in pairs]
            for k, future in enumerate(futures):
                if should_cancel is not None and should_cancel():
                    for f in futures:
                        f.cancel()
                    raise Cancelled("reconstruction cancelled")
                yield future.result()
                if progress is not None:
                    progress((k + 1) / len(pairs))
    finally:
        cv2.setNumThreads(previous)


def patch_match(dense_dir: Path) -> dict:
    """COLMAP's PatchMatch stereo (needs a CUDA build of pycolmap), geometric depth and normal maps."""
    import pycolmap

    options = pycolmap.PatchMatchOptions()
    options.geom_consistency = True
    pycolmap.patch_match_stereo(dense_dir, workspace_format="COLMAP", options=options)
    return {"method": "patch_match"}
