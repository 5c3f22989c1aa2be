"""The reconstruction report: one JSON-able dict with what was used, what came out and what it cost."""

from __future__ import annotations

from phenomvs.reconstruct.options import ReconstructOptions


def build_report(stages: dict[str, dict], options: ReconstructOptions) -> dict:
    """Summary on top (photos, registration, errors, scale, points), then every stage's numbers and cost.

    ``stages``: ``{stage: {"stats": {...}, "cost": {"seconds", "peak_rss_mb", ...}}}`` in run order.
    """
    def stats(stage: str) -> dict:
        return stages.get(stage, {}).get("stats", {})

    intake, mapping, scale, fusion = stats("intake"), stats("mapping"), stats("scale"), stats("fusion")
    sparse = scale.get("sparse", mapping)
    summary = {
        "photos_found": intake.get("photos_found"),
        "photos_used": intake.get("photos_used"),
        "rejected": intake.get("rejected", []),
        "registered": sparse.get("registered"),
        "unregistered": mapping.get("unregistered", []),
        "mean_reprojection_error_px": sparse.get("mean_reprojection_error"),
        "mean_track_length": sparse.get("mean_track_length"),
        "sparse_points": sparse.get("points"),
        "dense_points": fusion.get("points"),
        "matcher": stats("matching").get("matcher"),
        "metric": scale.get("metric", False),
        "scale_source": scale.get("source", "none"),
        "scale_residual": scale.get("residual"),
        "gravity": scale.get("gravity", "none"),
        "ground_at_z0": bool(scale.get("ground", False)),
        "markers_found": len(scale.get("markers", {})),
        "notes": list(scale.get("notes", [])),
        "total_seconds": round(sum(s.get("cost", {}).get("seconds", 0.0) for s in stages.values()), 2),
        "peak_rss_mb": max((s.get("cost", {}).get("peak_rss_mb", 0.0) for s in stages.values()), default=0.0),
    }
    return {"summary": summary, "stages": stages, "options": options.as_dict()}
