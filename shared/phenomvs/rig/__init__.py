"""Reconstruction from calibrated cameras: fixed rigs (phenotyping cabinets) and turntables.

- :mod:`~phenomvs.rig.model`: cameras (intrinsics, lens model, world-to-camera pose), rigs, turntables.
- :mod:`~phenomvs.rig.io`: PhenoMVS rig files (YAML/JSON), HALCON and COLMAP readers.
- :mod:`~phenomvs.rig.validate`: checks and photo-to-camera pairing with clear errors.
- :mod:`~phenomvs.rig.undistort`: photos and masks into pinhole images (division model exact).
- :mod:`~phenomvs.rig.silhouette`, :mod:`~phenomvs.rig.carve`: shape from silhouette.
- :mod:`~phenomvs.rig.triangulate`: features matched and triangulated with the given poses.
- :mod:`~phenomvs.rig.pole`: the support pole found and removed.
- :mod:`~phenomvs.rig.evaluate`: a cloud projected into the views against 2D masks.
- :mod:`~phenomvs.rig.pipeline`: :func:`reconstruct_rig`, all of it in order.
"""

from phenomvs.rig.io import read_rig, write_rig
from phenomvs.rig.model import Camera, Rig, Turntable
from phenomvs.rig.pipeline import RigOptions, RigResult, reconstruct_rig

__all__ = ["Camera", "Rig", "Turntable", "RigOptions", "RigResult", "read_rig", "write_rig", "reconstruct_rig"]
