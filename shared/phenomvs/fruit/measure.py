"""The traits of one picked fruit from one or two captures on a table (the 3DPhenoMVS protocol).

``measure_fruit(A, B)``: in each capture the table plane is found and removed and the fruit
isolated; B (pedicle to the front) is registered onto A (pedicle up); the fruit frame has ``z``
along A's table normal with the table at ``z = 0`` and the fruit's axis through the origin.
The vertical diameter is the fruit's top above A's table (a resting fruit touches the table with
its lowest point, so the table gives the bottom exactly); the transverse diameter is the largest
width of the outline seen from above; the volume is the convex hull and the area that of a closed
radial mesh, both of the fruit completed underneath from its symmetry where no capture saw it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from phenomvs.cloud.filters import median_spacing, statistical_outlier_mask
from phenomvs.cloud.mesh import TriangleMesh
from phenomvs.cloud.pointcloud import PointCloud
from phenomvs.cloud.register import MIN_FITNESS, Registration, as_pairs
from phenomvs.errors import EmptyCloudError, PhenoMVSError
from phenomvs.fruit.captures import register_captures
from phenomvs.fruit.isolate import isolate_fruit
from phenomvs.fruit.result import build_fruit_result
from phenomvs.fruit.shape import (
    Pedicle,
    complete_underside,
    denoise_surface,
    feret_diameters,
    find_pedicle,
    fit_sphere,
    fit_vertical_ellipsoid,
    hull_volume,
    mesh_volume,
    radial_mesh,
    robust_top,
)
from phenomvs.fruit.table import TablePlane, find_table

#: ``origin`` codes of the points of a :class:`FruitMeasurement` (A: the pedicle-up capture, B: the
#: pedicle-front one, as measured: after captures given in the wrong order are swapped).
FROM_A, FROM_B, FROM_COMPLETION = 0, 1, 2
#: Elongation (largest over smallest width of the outline seen from above) that a pedicle-up fruit
#: stays under: its cross-section is round (ovality, lobes and a tilt of a few degrees give at
#: most 1.10 on twin fruits); lying on its side, a fruit shows its length and width.
MAX_UPRIGHT_ELONGATION = 1.12
#: Without a pedicle to tell, the captures are swapped only when the first is this much more
#: elongated than the second.
ELONGATION_MARGIN = 0.08
#: When the order cannot be told, a warning says so if the two captures' heights differ by more
#: than this share (the vertical diameter's bar is 3 %).
ORDER_MATTERS = 0.03


@dataclass(frozen=True)
class FruitOptions:
    """``complete``: fill the underside no capture saw from the fruit's symmetry (for the volume
    and area); ``min_fitness``: the registration of B onto A below it fails; ``seed``: RANSAC seeds."""

    complete: bool = True
    min_fitness: float = MIN_FITNESS
    seed: int = 0


@dataclass
class PreparedCapture:
    """One capture reduced to its fruit: points (M, 3) in the capture's table frame (``z`` up, table
    at 0), their colours, the table, and ``to_table`` (4, 4) from the capture's frame."""

    name: str
    points: np.ndarray
    colors: np.ndarray | None
    table: TablePlane
    to_table: np.ndarray
    capture_points: int
    dropped_outliers: int


@dataclass(frozen=True)
class Posture:
    """How a capture's fruit lies (points in its table frame): ``pedicle_on_top`` when a thin
    column stands on top of it, ``elongation`` the largest over the smallest width (>= 1) of its
    outline seen from above."""

    pedicle_on_top: bool
    elongation: float


def fruit_posture(points: np.ndarray) -> Posture:
    """The :class:`Posture` of a fruit's points (M, 3), m, in its capture's table frame (``z`` up)."""
    widest, narrowest, _ = feret_diameters(points[:, :2])
    return Posture(pedicle_on_top=find_pedicle(points, widest) is not None,
                   elongation=float(widest / max(narrowest, 1e-9)))


def capture_order(first: Posture, second: Posture) -> str:
    """Which of two captures is the pedicle-up one: "as given" (the first), "swapped" (the
    second), or "unknown".

    A pedicle on top is the protocol's own mark of capture A: when only one capture has it, that
    one is A. Without pedicles, a fruit lying on its side shows an elongated outline where the
    pedicle-up capture shows a round one; a round fruit (shape index near 1) cannot be told apart
    this way, and its two poses then give nearly the same diameters.
    """
    if first.pedicle_on_top != second.pedicle_on_top:
        return "as given" if first.pedicle_on_top else "swapped"
    if first.pedicle_on_top:  # both: a column on top of each; nothing to tell them apart
        return "unknown"
    if first.elongation >= MAX_UPRIGHT_ELONGATION and first.elongation >= second.elongation + ELONGATION_MARGIN:
        return "swapped"
    if second.elongation >= MAX_UPRIGHT_ELONGATION and second.elongation >= first.elongation + ELONGATION_MARGIN:
        return "as given"
    return "unknown"


@dataclass
class FruitMeasurement:
    """The result object and what it was measured on, in the fruit frame.

    ``points`` (M, 3): the fruit (denoised) with the completion; ``origin`` (M,): 0 capture A,
    1 capture B, 2 completion; ``colors`` (M, 3) or None; ``mesh``: the closed mesh; ``to_fruit``:
    (4, 4) from the frame of the first cloud given (``to_fruit_b``: of the second) into the fruit
    frame, whichever of them was measured as the pedicle-up capture.
    """

    result: dict
    points: np.ndarray
    origin: np.ndarray
    colors: np.ndarray | None
    mesh: TriangleMesh | None
    pedicle: Pedicle | None
    registration: Registration | None
    to_fruit: np.ndarray
    to_fruit_b: np.ndarray | None


def prepare_capture(cloud: PointCloud | np.ndarray, name: str = "cloud", seed: int = 0) -> PreparedCapture:
    """Table found, fruit isolated, fruit moved into the capture's table frame."""
    if isinstance(cloud, PointCloud):
        finite = cloud.finite_mask()
        points, colors = cloud.points[finite], None if cloud.colors is None else cloud.colors[finite]
    else:
        points = np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
        points, colors = points[np.isfinite(points).all(axis=1)], None
    if len(points) == 0:
        raise EmptyCloudError(f"{name} holds no finite points")
    table = find_table(points, seed=seed, name=name)
    isolated = isolate_fruit(points, table, colors, name=name)
    index = isolated.indices
    fruit = points[index]
    keep = statistical_outlier_mask(fruit, k=16, std_ratio=2.5)
    smooth, on_surface = denoise_surface(fruit[keep])
    index = index[keep][on_surface]
    to_table = table.frame(fruit)
    moved = smooth[on_surface] @ to_table[:3, :3].T + to_table[:3, 3]
    return PreparedCapture(name=name, points=moved, colors=None if colors is None else colors[index],
                           table=table, to_table=to_table, capture_points=len(points),
                           dropped_outliers=isolated.dropped_outliers + int(len(fruit) - len(index)))


def measure_fruit(cloud_a: PointCloud | np.ndarray, cloud_b: PointCloud | np.ndarray | None = None, *,
                  pairs: np.ndarray | None = None, options: FruitOptions = FruitOptions(),
                  names: tuple[str, str] = ("capture A", "capture B")) -> FruitMeasurement:
    """Measure one fruit from capture A (pedicle up) and, optionally, capture B (pedicle to the front).

    ``pairs``: three or more manual correspondences B -> A in the captures' own frames ((K, 2, 3)
    or (K, 6), metres), replacing the automatic registration. Bad input (empty, not metric, no
    table, two fruits, captures that do not register) raises :class:`PhenoMVSError`. Captures
    given in the wrong order (B first) are swapped, with a warning and ``capture_order``
    "swapped" in the result; a single capture that looks pedicle-front gets a warning.
    """
    a = prepare_capture(cloud_a, names[0], options.seed)
    warnings: list[str] = []
    registration = None
    to_table_b = None
    swapped = False
    posture_a = fruit_posture(a.points)
    if cloud_b is not None:
        b = prepare_capture(cloud_b, names[1], options.seed)
        posture_b = fruit_posture(b.points)
        order = capture_order(posture_a, posture_b)
        if order == "swapped":
            # The vertical is the pedicle-up capture's table normal: measured on the pedicle-front
            # capture, the vertical diameter would be the fruit's width.
            warnings.append(f"captures: {names[0]} looks pedicle-front and {names[1]} pedicle-up "
                            f"({_posture_words(posture_a)}; {_posture_words(posture_b)}): they were swapped, "
                            f"{names[1]} gives the vertical")
            a, b, swapped = b, a, True
            posture_a = posture_b
        elif order == "unknown":
            # Neither a pedicle nor a long outline tells the order; say so where it matters.
            top_a, top_b = robust_top(a.points[:, 2]), robust_top(b.points[:, 2])
            if abs(top_b - top_a) > ORDER_MATTERS * top_a:
                warnings.append(f"captures: the order could not be checked ({_posture_words(posture_a)}; "
                                f"{_posture_words(posture_b)}): the vertical diameter is {1000 * top_a:.1f} mm "
                                f"from {names[0]}, it would be {1000 * top_b:.1f} mm from {names[1]}; give the "
                                f"pedicle-up capture first")
    elif not posture_a.pedicle_on_top and posture_a.elongation >= MAX_UPRIGHT_ELONGATION:
        warnings.append(f"capture: {names[0]} may show the fruit lying on its side ({_posture_words(posture_a)}): "
                        f"the vertical diameter is then its width; capture it pedicle up")
    parts = [a.points]
    origin = [np.full(len(a.points), FROM_A)]
    colors = [a.colors]
    if cloud_b is not None:
        table_pairs = None
        if pairs is not None:
            raw = as_pairs(pairs)
            if swapped:  # the pairs go from the second cloud given to the first: now from A to B
                raw = raw[:, ::-1]
            table_pairs = np.stack([raw[:, 0] @ b.to_table[:3, :3].T + b.to_table[:3, 3],
                                    raw[:, 1] @ a.to_table[:3, :3].T + a.to_table[:3, 3]], axis=1)
        registration = register_captures(b.points, a.points, pairs=table_pairs, seed=options.seed,
                                         min_fitness=options.min_fitness)
        moved = registration.apply(b.points)
        # B fills what A did not see (the underside); where A saw the fruit, A's points stand alone,
        # so that a residual misregistration cannot thicken the skin the hull and mesh are made of.
        gap = 2.5 * median_spacing(a.points)
        unseen = ~np.isfinite(cKDTree(a.points).query(moved, distance_upper_bound=gap)[0])
        # Not B's own contact band either: there B's table noise clings to the fruit, and A sees
        # that side of the fruit well.
        unseen &= b.points[:, 2] > max(0.05 * float(np.ptp(b.points[:, 2])), 5.0 * b.table.threshold)
        # B is there for the underside: its points in A's lower half, inside the outline A sees
        # from above. A pedicle that a round fruit's registration turned aside stays out.
        outline = 0.5 * feret_diameters(a.points[:, :2])[0]
        centre_xy = np.median(a.points[:, :2], axis=0)
        unseen &= moved[:, 2] < 0.5 * robust_top(a.points[:, 2])
        unseen &= np.linalg.norm(moved[:, :2] - centre_xy, axis=1) < 1.05 * outline
        below = float(np.percentile(moved[:, 2], 1))
        if below < -0.002:
            warnings.append(f"registration: 1 % of capture B's fruit lies {1000 * -below:.1f} mm or more below "
                            f"capture A's table; the captures may be misregistered")
        parts.append(moved[unseen])
        origin.append(np.full(int(unseen.sum()), FROM_B))
        colors.append(None if b.colors is None else b.colors[unseen])
        to_table_b = registration.transform @ b.to_table
    elif pairs is not None:
        raise PhenoMVSError("--pairs registers capture B onto capture A: give both clouds")

    points = np.vstack(parts)
    origin = np.concatenate(origin)
    color = None if any(c is None for c in colors) else np.vstack(colors)
    smooth = points

    width0 = feret_diameters(smooth[:, :2])[0]
    pedicle = find_pedicle(smooth, width0)
    body = np.ones(len(smooth), dtype=bool) if pedicle is None else ~pedicle.mask
    if pedicle is None:
        warnings.append("pedicle: not found (no thin column stands on top of the fruit)")
    body_points = smooth[body]
    if len(body_points) < 50:
        raise PhenoMVSError("the fruit has too few points once its pedicle is removed")

    ellipsoid0 = fit_vertical_ellipsoid(body_points)
    axis_xy = (np.array(ellipsoid0["center"][:2]) if ellipsoid0 is not None
               else fit_sphere(body_points)[0][:2])
    # The diameters come from capture A alone: its table defines the vertical and gives the
    # bottom, and from above it sees the whole outline; B, registered, adds the underside that
    # the volume and area need, and would only add its registration error to the diameters.
    seen_from_above = body_points[origin[body] == FROM_A]
    vertical = robust_top(seen_from_above[:, 2])
    transverse = feret_diameters(seen_from_above[:, :2])[0]

    completion = np.zeros((0, 3))
    if options.complete:
        # With B the underside is seen; only a large unseen band (B's view cut short) is completed.
        completion = complete_underside(body_points, axis_xy, 0.0, min_gap=0.02 if cloud_b is None else 0.12)
    full = np.vstack([body_points, completion])
    volume = hull_volume(full)
    mesh = None
    area = None
    try:
        mesh = radial_mesh(full, np.array([axis_xy[0], axis_xy[1], 0.5 * vertical]))
        area = float(mesh.triangle_areas().sum())
    except (ValueError, IndexError):
        warnings.append("fruit_area: the radial mesh failed")
    ellipsoid = fit_vertical_ellipsoid(full)

    shift = np.eye(4)
    shift[:2, 3] = -axis_xy
    to_fruit = shift @ a.to_table
    to_fruit_b = None if to_table_b is None else shift @ to_table_b
    if swapped:  # the frames are those of the clouds as given
        to_fruit, to_fruit_b = to_fruit_b, to_fruit
    offset = np.array([axis_xy[0], axis_xy[1], 0.0])
    all_points = np.vstack([smooth, completion]) - offset
    all_origin = np.concatenate([origin, np.full(len(completion), FROM_COMPLETION)])
    all_colors = None if color is None else np.vstack([color, np.tile([0.6, 0.6, 0.6], (len(completion), 1))])
    if mesh is not None:
        mesh = TriangleMesh(vertices=mesh.vertices - offset, triangles=mesh.triangles)
    if pedicle is not None:
        pedicle = Pedicle(base=pedicle.base - offset, tip=pedicle.tip - offset, length=pedicle.length,
                          mask=np.concatenate([pedicle.mask, np.zeros(len(completion), dtype=bool)]))
    if ellipsoid is not None:
        ellipsoid["center"] = [float(v) for v in np.array(ellipsoid["center"]) - offset]

    traits = {
        "fruit_volume": volume,
        "fruit_area": area,
        "vertical_diameter": float(vertical),
        "transverse_diameter": float(transverse),
        "fruit_shape_index": float(vertical / transverse) if transverse > 0 else None,
    }
    extra = {
        "captures": 1 if cloud_b is None else 2,
        "capture_order": None if cloud_b is None else ("swapped" if swapped else "as given"),
        "completion": {"method": "symmetry" if len(completion) else "none", "points": int(len(completion))},
        "mesh_volume": None if mesh is None else mesh_volume(mesh),
        "ellipsoid": None if ellipsoid is None else {"axes": ellipsoid["axes"], "volume": ellipsoid["volume"],
                                                     "center": ellipsoid["center"],
                                                     "azimuth": ellipsoid["azimuth"]},
        "pedicle": None if pedicle is None else pedicle.as_dict(),
        "registration": None if registration is None else registration.as_dict(),
        "table": {"normal": [float(v) for v in a.table.normal], "offset": a.table.offset,
                  "sigma": a.table.sigma},
        "frame": {"from_capture_a": to_fruit.tolist(),
                  "from_capture_b": None if to_fruit_b is None else to_fruit_b.tolist()},
    }
    result = build_fruit_result(traits, points=int(len(points)), warnings=warnings, extra=extra)
    return FruitMeasurement(result=result, points=all_points, origin=all_origin, colors=all_colors, mesh=mesh,
                            pedicle=pedicle, registration=registration, to_fruit=to_fruit, to_fruit_b=to_fruit_b)


def _posture_words(posture: Posture) -> str:
    """A posture in words, for a warning."""
    return (f"{'a' if posture.pedicle_on_top else 'no'} pedicle on top, outline seen from above "
            f"{posture.elongation:.2f} times longer than wide")
