"""Curve skeletons of organ point clouds (stems, petioles): geodesic level sets and the L1-medial skeleton.

    from phenomvs.skeleton import skeletonize
    sk = skeletonize(stem_points, method="levelset")
    stem_length = sk.path_length(sk.longest_path(sk.root))
"""

from phenomvs.skeleton import l1medial, levelset  # noqa: F401  (they register their methods)
from phenomvs.skeleton.registry import METHODS, available_methods, register_method, skeletonize
from phenomvs.skeleton.skeleton import Skeleton

__all__ = ["METHODS", "Skeleton", "available_methods", "register_method", "skeletonize"]
