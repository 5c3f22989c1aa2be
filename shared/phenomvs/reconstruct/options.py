"""Options of a reconstruction job: one frozen dataclass, JSON-friendly (the service stores it with the job)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

from phenomvs.errors import PhenoMVSError

MATCHERS = ("auto", "exhaustive", "ring", "sequential")
MAPPERS = ("auto", "incremental", "global")
DENSE_METHODS = ("auto", "sgbm", "patch_match", "none")


@dataclass(frozen=True)
class ReconstructOptions:
    """How photos become a cloud. Lengths in metres, sizes in pixels (the longer image side).

    Intake: ``working_size`` downscales every photo (longer side, px; 0 keeps the size);
    ``blur_ratio`` rejects a photo whose sharpness (variance of the Laplacian) is below this
    fraction of the set's median; ``min_photos`` is the least a reconstruction accepts.
    Features: ``max_features`` SIFT features an image (0: :func:`phenomvs.reconstruct.features.feature_count`
    chooses by the number of photos: 4096, and 2048 from ``DENSE_RING_PHOTOS``, where neighbours are close);
    ``feature_size`` longer side SIFT runs at (px; 0: the working size; keypoints come back in
    working pixels).
    Matching: ``matcher`` ``auto`` (exhaustive up to ``exhaustive_max`` photos, else ``ring``),
    ``exhaustive``, ``ring`` (each photo with its ``overlap`` successors in its group, cyclic, so
    the ring closes, and with the nearest photos of the other groups) or ``sequential``
    (COLMAP's, by name).
    Mapping: ``mapper`` ``incremental``, ``global`` or ``auto`` (see
    :func:`phenomvs.reconstruct.mapping.choose_mapper`).
    Scale and gravity: ``marker_side`` printed marker side (m; the sheet's default is 40 mm),
    ``marker_dictionary`` (OpenCV name), ``marker_height`` height of the markers' plane above the
    ground (m); fallbacks ``marker_distance`` ``(id_a, id_b, metres)`` between two marker centres,
    then ``scale_factor`` (metres per model unit).
    Dense: ``dense`` ``auto`` (COLMAP's PatchMatch with CUDA, else SGBM), ``sgbm``,
    ``patch_match`` or ``none``; ``dense_size`` longer side of the depth maps (px; SGBM's cost grows
    with about its cube: 800 instead of 1000 took 40 % off the dense stage of the 100-photo twin, for
    a Chamfer distance of 1.4 instead of 1.2 mm and an F-score at 5 mm of 0.982 instead of 0.989);
    ``dense_neighbours`` stereo partners an image (0: 4 up to 40 photos, 2 beyond, where every
    surface point is seen by more photos anyway); ``fusion_normal_error`` (degrees; loose, as
    normals from depth gradients are noisy), ``fusion_reprojection_error`` (px) and
    ``fusion_min_pixels`` for ``pycolmap.stereo_fusion``, which checks each pixel in the
    ``fusion_check_images`` images sharing the most sparse points with its own (20, not COLMAP's 50:
    a ring photo's depth maps overlap those of its nearest neighbours either side, and each check
    costs fusion time).
    ``start_stage``: resume from this stage; earlier stages' outputs must be in ``out_dir``.
    ``num_threads``: -1 all cores.
    """

    working_size: int = 1600
    blur_ratio: float = 0.15
    min_photos: int = 3
    max_features: int = 0
    feature_size: int = 0
    matcher: str = "auto"
    exhaustive_max: int = 25
    overlap: int = 6
    mapper: str = "incremental"
    marker_side: float | None = 0.040
    marker_dictionary: str = "DICT_4X4_50"
    marker_height: float = 0.0
    marker_distance: tuple[int, int, float] | None = None
    scale_factor: float | None = None
    dense: str = "auto"
    dense_size: int = 800
    dense_neighbours: int = 0
    fusion_normal_error: float = 80.0
    fusion_reprojection_error: float = 1.0
    fusion_min_pixels: int = 2
    fusion_check_images: int = 20
    start_stage: str | None = None
    num_threads: int = -1
    seed: int = 0
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.matcher not in MATCHERS:
            raise PhenoMVSError(f"matcher must be one of {', '.join(MATCHERS)}, got {self.matcher!r}")
        if self.mapper not in MAPPERS:
            raise PhenoMVSError(f"mapper must be one of {', '.join(MAPPERS)}, got {self.mapper!r}")
        if self.dense not in DENSE_METHODS:
            raise PhenoMVSError(f"dense must be one of {', '.join(DENSE_METHODS)}, got {self.dense!r}")
        if self.working_size < 0 or 0 < self.working_size < 200:
            raise PhenoMVSError(f"working_size must be 0 (full size) or at least 200 px, got {self.working_size}")
        if self.max_features < 0:
            raise PhenoMVSError(f"max_features must be 0 (chosen by the photo count) or positive, got {self.max_features}")
        if self.feature_size < 0 or 0 < self.feature_size < 200:
            raise PhenoMVSError(f"feature_size must be 0 (the working size) or at least 200 px, got {self.feature_size}")
        if self.dense_size < 200:
            raise PhenoMVSError(f"dense_size must be at least 200 px, got {self.dense_size}")
        if self.fusion_check_images < 1:
            raise PhenoMVSError(f"fusion_check_images must be at least 1, got {self.fusion_check_images}")
        if self.min_photos < 3:
            raise PhenoMVSError(f"min_photos must be at least 3, got {self.min_photos}")
        if self.marker_side is not None and not 0 < self.marker_side < 2:
            raise PhenoMVSError(f"marker_side must be a length in metres (0 to 2), got {self.marker_side}")
        if self.scale_factor is not None and not self.scale_factor > 0:
            raise PhenoMVSError(f"scale_factor must be positive, got {self.scale_factor}")
        if self.marker_distance is not None:
            try:
                a, b, d = self.marker_distance
                ok = int(a) != int(b) and float(d) > 0
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise PhenoMVSError("marker_distance must be (id_a, id_b, metres) with two different ids "
                                    f"and a positive distance, got {self.marker_distance!r}")

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict | None) -> ReconstructOptions:
        """Options from a JSON object; unknown keys are an error (a typo would otherwise be ignored)."""
        values = dict(values or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise PhenoMVSError(f"unknown reconstruction option(s): {', '.join(unknown)}")
        if values.get("marker_distance") is not None:
            values["marker_distance"] = tuple(values["marker_distance"])
        return cls(**values)
