"""Skeletonisation methods by name: ``skeletonize(points, method=...)``."""

from __future__ import annotations

from typing import Callable

import numpy as np

from phenomvs.skeleton.skeleton import Skeleton

#: name -> function (points (N, 3), **options) -> Skeleton
METHODS: dict[str, Callable[..., Skeleton]] = {}


def register_method(name: str) -> Callable[[Callable[..., Skeleton]], Callable[..., Skeleton]]:
    """Decorator that makes a skeletonisation function available under ``name``."""

    def add(function: Callable[..., Skeleton]) -> Callable[..., Skeleton]:
        METHODS[name] = function
        return function

    return add


def available_methods() -> list[str]:
    """Names accepted by :func:`skeletonize`, sorted."""
    return sorted(METHODS)


def skeletonize(points: np.ndarray, method: str = "levelset", **options) -> Skeleton:
    """The curve skeleton of an organ's points.

    Parameters
    ----------
    points : (N, 3) float, metres (non-finite rows are dropped)
    method : "levelset" (geodesic level sets, fast) or "l1medial" (L1-medial
        skeleton, the slower baseline); see :func:`available_methods`
    **options : passed to the method (see its docstring)

    Returns
    -------
    Skeleton, its ``root`` the node at the base.
    """
    if method not in METHODS:
        raise ValueError(f"unknown skeleton method {method!r}; choose one of {available_methods()}")
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    if len(points) < 2:
        return Skeleton(nodes=points.copy(), edges=np.zeros((0, 2), dtype=np.int64), root=0 if len(points) else None,
                        method=method)
    skeleton = METHODS[method](points, **options)
    skeleton.method = method
    return skeleton
