"""Photos of a plant to a metric, gravity-aligned dense point cloud, with pycolmap on a CPU.

``reconstruct(photo_dir, out_dir, options, progress, should_cancel)`` runs the stages of
:mod:`phenomvs.reconstruct.pipeline` in order: intake, features, matching, mapping, scale,
undistort, dense, fusion. Each stage is also a plain function there, so a run can resume.
"""

from phenomvs.reconstruct.options import ReconstructOptions
from phenomvs.reconstruct.pipeline import STAGES, ReconstructionResult, reconstruct
from phenomvs.reconstruct.progress import Cancelled

__all__ = ["STAGES", "Cancelled", "ReconstructOptions", "ReconstructionResult", "reconstruct"]
