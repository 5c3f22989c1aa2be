"""Progress, cancellation and the cost of each stage (wall time, peak resident memory)."""

from __future__ import annotations

import resource
import sys
import threading
import time
from collections.abc import Callable

from phenomvs.errors import PhenoMVSError

#: Share of the whole run each stage takes (measured on twin captures), for one 0..1 progress value.
STAGE_WEIGHTS = {"intake": 0.03, "features": 0.2, "matching": 0.22, "mapping": 0.15, "scale": 0.02,
                 "undistort": 0.03, "dense": 0.25, "fusion": 0.1}


class Cancelled(PhenoMVSError):
    """The caller asked the reconstruction to stop."""


def _rss_bytes() -> int:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize()
    except OSError:
        return 0


def _cpu_seconds() -> float:
    """User + system CPU time of this process, all threads (the cost on a shared machine)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


class StageMeter:
    """Times a stage and samples the process's resident memory every 0.1 s, for its peak during the stage.

    ``ru_maxrss`` alone is the peak of the whole process so far, so a small stage after a big one
    would look big; the sampler sees each stage's own peak (C++ allocations included).
    """

    def __init__(self) -> None:
        self.seconds = 0.0
        self.cpu_seconds = 0.0
        self.peak_rss = 0
        self._stop = threading.Event()

    def __enter__(self) -> StageMeter:
        self._start = time.perf_counter()
        self._cpu = _cpu_seconds()
        self.peak_rss = _rss_bytes()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self) -> None:
        while not self._stop.wait(0.1):
            self.peak_rss = max(self.peak_rss, _rss_bytes())

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.peak_rss = max(self.peak_rss, _rss_bytes())
        self.seconds = time.perf_counter() - self._start
        self.cpu_seconds = _cpu_seconds() - self._cpu

    def as_dict(self) -> dict:
        return {"seconds": round(self.seconds, 3), "cpu_seconds": round(self.cpu_seconds, 3), "peak_rss_mb": round(self.peak_rss / 2**20, 1),
                "process_peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}


class Progress:
    """Turns (stage, fraction of the stage) into the caller's ``(stage, 0..1 of the whole run)``."""

    def __init__(self, callback: Callable[[str, float], None] | None, stages: list[str]) -> None:
        self.callback = callback
        total = sum(STAGE_WEIGHTS.get(s, 0.05) for s in stages)
        self.start: dict[str, float] = {}
        self.weight: dict[str, float] = {}
        acc = 0.0
        for stage in stages:
            w = STAGE_WEIGHTS.get(stage, 0.05) / total
            self.start[stage], self.weight[stage] = acc, w
            acc += w

    def __call__(self, stage: str, fraction: float) -> None:
        if self.callback is not None:
            value = self.start.get(stage, 0.0) + self.weight.get(stage, 0.0) * min(max(fraction, 0.0), 1.0)
            self.callback(stage, min(value, 1.0))


class CancelWatch:
    """Polls ``should_cancel`` in a thread and cancels a pycolmap CancellationToken, so long C++ calls stop."""

    def __init__(self, should_cancel: Callable[[], bool] | None) -> None:
        import pycolmap

        self.should_cancel = should_cancel
        self.token = pycolmap.CancellationToken() if should_cancel is not None else None
        self._stop = threading.Event()

    def __enter__(self) -> CancelWatch:
        if self.token is not None:
            self._thread = threading.Thread(target=self._poll, daemon=True)
            self._thread.start()
        return self

    def _poll(self) -> None:
        while not self._stop.wait(0.5):
            try:
                if self.should_cancel():
                    self.token.cancel()
                    return
            except Exception:  # noqa: BLE001 - a failing callback must not kill the run
                return

    def __exit__(self, *exc) -> None:
        self._stop.set()

    def check(self) -> None:
        """Raise :class:`Cancelled` when the caller asked to stop."""
        if self.should_cancel is not None and (self.should_cancel() or self.token.is_cancelled):
            raise Cancelled("reconstruction cancelled")


def terminal_bar(stream=sys.stderr, width: int = 30) -> Callable[[str, float], None]:
    """A progress callback that redraws ``[#####     ]  45% dense`` on a terminal (one line)."""
    state = {"last": ""}

    def show(stage: str, fraction: float) -> None:
        filled = int(round(fraction * width))
        line = f"\r[{'#' * filled}{' ' * (width - filled)}] {fraction * 100:3.0f}% {stage:<10}"
        if line != state["last"]:
            stream.write(line)
            if fraction >= 1.0:
                stream.write("\n")
            stream.flush()
            state["last"] = line

    return show
