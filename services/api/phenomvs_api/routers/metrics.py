"""Prometheus ``/metrics``: jobs by state, stage durations, queue depths, request counts.

It needs a valid API key, as every route but the health checks: give the scraper one
(``authorization: {credentials: <key>}`` in Prometheus' scrape config). What it shows is aggregate
numbers only (counts per state, duration histograms per stage, queue lengths), never a project, plant
or user name or id, yet how busy the lab's service is is not for anyone on the network to read. A scraper
that cannot carry a key, on an internal network, gets it without one with ``PHENOMVS_METRICS_PUBLIC=1``.
The job figures are read from the database at each scrape, so every API replica reports the same.
"""

from __future__ import annotations

import logging
from collections import defaultdict

from fastapi import APIRouter, Depends, Request, Response
from fastapi.concurrency import run_in_threadpool
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest
from prometheus_client.core import GaugeMetricFamily, HistogramMetricFamily
from sqlalchemy import func, select

from phenomvs.store.models import Job, JobState
from phenomvs_api.deps import caller, gated_session
from phenomvs_api.errors import responses

router = APIRouter(tags=["health"])
log = logging.getLogger("phenomvs.api")
#: Upper bounds of the stage-duration histogram (seconds): a traits stage takes seconds, a reconstruction hours.
BUCKETS = (1, 5, 15, 30, 60, 120, 300, 600, 1200, 1800, 3600, 7200, 14400, 28800)
#: Durations are read from at most this many of the latest jobs per scrape (bounded cost).
RECENT_JOBS = 10_000


class ServiceCollector:
    """Reads the job table (and the broker) when Prometheus scrapes."""

    def __init__(self, app) -> None:  # noqa: ANN001 - the FastAPI app
        self.app = app

    def collect(self):
        sessions = self.app.state.sessions
        with sessions() as db:
            counts = dict(db.execute(select(Job.state, func.count()).group_by(Job.state)).all())
            recent = db.scalars(select(Job.stage_seconds).where(Job.state == JobState.succeeded)
                                .order_by(Job.id.desc()).limit(RECENT_JOBS)).all()
        jobs = GaugeMetricFamily("phenomvs_jobs", "Jobs by state", labels=["state"])
        for state in JobState:
            jobs.add_metric([state.value], counts.get(state, 0))
        yield jobs
        durations: dict[str, list[float]] = defaultdict(list)
        for seconds in recent:
            for stage, value in (seconds or {}).items():
                if isinstance(value, (int, float)):
                    durations[stage].append(float(value))
        histogram = HistogramMetricFamily("phenomvs_stage_duration_seconds",
                                          f"Run time of each stage, over the latest {RECENT_JOBS} succeeded jobs",
                                          labels=["stage"])
        for stage, values in sorted(durations.items()):
            buckets = [(str(b), sum(v <= b for v in values)) for b in BUCKETS] + [("+Inf", len(values))]
            histogram.add_metric([stage], buckets, sum(values))
        yield histogram
        depth = GaugeMetricFamily("phenomvs_queue_depth", "Messages waiting in each broker queue", labels=["queue"])
        up = GaugeMetricFamily("phenomvs_broker_up", "Whether the broker answered this scrape")
        try:
            from phenomvs.store.queue import queue_depths

            for queue, n in sorted(queue_depths(self.app.state.settings).items()):
                depth.add_metric([queue], n)
            up.add_metric([], 1)
        except Exception as exc:  # noqa: BLE001 - a missing queue module or a broker that is down
            log.info("queue depths unavailable: %s", exc)
            up.add_metric([], 0)
        yield depth
        yield up


async def scraper_access(request: Request) -> None:
    """A valid API key (any user's), unless ``PHENOMVS_METRICS_PUBLIC=1`` opens the page to a keyless scraper."""
    if request.app.state.settings.metrics_public:
        return
    async with gated_session(request) as db:
        await run_in_threadpool(caller, request, db)


@router.get("/metrics", summary="Prometheus metrics (aggregate figures; needs a key unless PHENOMVS_METRICS_PUBLIC=1)",
            response_class=Response, dependencies=[Depends(scraper_access)],
            responses={200: {"content": {CONTENT_TYPE_LATEST: {}}, "description": "Prometheus text format"},
                       **responses(401)})
def metrics(request: Request):
    registry: CollectorRegistry = request.app.state.metrics
    return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)
