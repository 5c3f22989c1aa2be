"""The FastAPI application: ``create_app(settings)``; every route needs an API key except ``/healthz`` and
``/readyz`` (and ``/metrics`` where ``PHENOMVS_METRICS_PUBLIC=1`` opens it to a keyless scraper).

The OpenAPI description and docs (``/api/v1/openapi.json``, ``/api/v1/docs``) stay public on purpose: they
describe the API, hold no data, and are what a new user reads before they have a key."""

from __future__ import annotations

import asyncio
import gc
import logging
import os
from contextlib import asynccontextmanager, suppress

import psycopg
from fastapi import APIRouter, FastAPI
from prometheus_client import CollectorRegistry

from phenomvs.store import jsonlog
from phenomvs.store.db import API_DB_CONCURRENCY, make_engine, session_factory
from phenomvs.store.fastread import ConnectionPool, prepare_polled_statements, psycopg_conninfo
from phenomvs.store.settings import ServiceSettings
from phenomvs.store.storage import open_storage
from phenomvs_api import errors, retention
from phenomvs_api.access_log import AccessLog
from phenomvs_api.limits import BodyLimit
from phenomvs_api.routers import (
    artifacts,
    brapi,
    captures,
    environment,
    events,
    growth,
    health,
    jobs,
    keys,
    members,
    metrics,
    observations,
    plants,
    projects,
    uploads,
    validation,
    webhooks,
)

API_PREFIX = "/api/v1"
DESCRIPTION = """PhenoMVS as a service: upload photo sets (or point clouds) of plants, run jobs that
reconstruct and measure them, and read trait time series.

* **Auth**: `Authorization: Bearer <API key>` (or `X-API-Key`); `/healthz` and `/readyz` need none, `/metrics` needs
  one unless the service runs with `PHENOMVS_METRICS_PUBLIC=1`.
* **Roles per project**: viewers read, members upload and run jobs, admins manage members. Another
  project's objects answer 404.
* **Errors**: every 4xx/5xx has the body `{"error": {"code", "message", "detail"}}`.
* **Lists**: `limit` and `cursor` (pass `next_cursor` back); **creates** accept `Idempotency-Key`.
* **Units**: SI (metres) as in TRAITS.md; times ISO 8601 UTC.
"""


#: Set to 1 by `phenomvs serve` for its API processes, which serve until they end: their start-up opens the
#: fast reads' connections (:func:`open_polled_connections`) and freezes the start-up objects
#: (:func:`freeze_startup_objects`). An app built inside a test process does neither.
SERVED_ENV = "PHENOMVS_SERVED"
log = logging.getLogger("phenomvs.api")


async def open_polled_connections(pool: ConnectionPool) -> None:
    """Open the fast reads' connections and prepare the polled statements on each before the first request.

    Left to the first requests, a process's first burst of polls opened them, 20-50 ms each under load, and
    the polls behind them queued: the load test's worst second. A database that is down now is no reason
    not to start (``/readyz`` says so); the connections are then opened as they are needed.
    """
    try:
        await pool.fill(prepare_polled_statements)
    except psycopg.OperationalError as exc:
        log.warning("the fast reads' connections are opened on demand: PostgreSQL is not reachable (%s)", exc)


#: Paths that match no route, one under each prefix the routers are included with: asked of the router at
#: start-up, each walks every route below it (a path is compared with the routes in order until one matches).
UNROUTED_PATHS = (f"{API_PREFIX}/\x00", f"{brapi.BRAPI_PREFIX}/\x00", "/\x00")


async def prepare_routes(app: FastAPI) -> None:
    """Have FastAPI prepare every route's request handling now instead of on the first request that passes it.

    FastAPI (0.16x) builds an included route's handling (its parameters' and response's pydantic adapters,
    1-3 ms of CPU a route) the first time a request is compared with it: each process's first status poll
    paid 25-40 ms for the 12 routes before it, its first upload more, 75-190 ms in all under load, while the
    polls that arrived beside them waited (the load test's first second). One request that matches nothing,
    under each prefix, is compared with every route and so prepares all 86; its 404 goes to no one, and no
    middleware sees it (no access-log line, no metric). The middleware stack is built here too, for the same
    reason.
    """

    async def receive() -> dict:
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message: dict) -> None:
        pass

    for path in UNROUTED_PATHS:
        await app.router({"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "GET",
                          "scheme": "http", "path": path, "raw_path": path.encode(), "root_path": "",
                          "query_string": b"", "headers": [], "client": None, "server": None}, receive, send)
    if app.middleware_stack is None:
        app.middleware_stack = app.build_middleware_stack()


def freeze_startup_objects() -> None:
    """Leave everything alive at start-up (the imported libraries, the app) out of later garbage collections.

    A collection of the oldest generation walks every tracked object: 150,000-270,000 in an API process,
    nearly all of them modules, classes and functions that live as long as the process. Under the load test
    such a collection paused a process for 50-225 ms several times in 20 s (measured with ``gc.callbacks``),
    every request in flight waiting: that was the status polls' p99. Frozen, they are never walked again.
    Only for a process that serves until it ends: a frozen cycle is never freed, so a test process that
    builds an app per test would keep every one.
    """
    gc.collect()
    gc.freeze()


def create_app(settings: ServiceSettings | None = None) -> FastAPI:
    settings = settings or ServiceSettings.from_env()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        engine = make_engine(settings.database_url)
        app.state.engine = engine
        app.state.sessions = session_factory(engine)
        # The polled reads' own connections on PostgreSQL (store.fastread: prepared SQL); None: the ORM path.
        conninfo = psycopg_conninfo(settings.database_url)
        app.state.fast_reads = None if conninfo is None else ConnectionPool(conninfo, API_DB_CONCURRENCY)
        # Background work of the API process: webhook deliveries, the sweep of stale chunked uploads, and
        # the retention policies of the projects.
        background = [asyncio.create_task(uploads.sweeper_task(app)), asyncio.create_task(retention.retention_task(app))]
        if webhooks.poll_seconds(app) > 0:
            background.append(asyncio.create_task(webhooks.dispatcher_task(app)))
        if os.environ.get(SERVED_ENV) == "1":  # set by `phenomvs serve`; a test's in-process app stays lazy
            if app.state.fast_reads is not None:
                await open_polled_connections(app.state.fast_reads)
            await prepare_routes(app)
            freeze_startup_objects()  # last: what the start-up made is frozen with the rest
        try:
            yield
        finally:
            for task in background:
                task.cancel()
                with suppress(asyncio.CancelledError):
                    await task
            if app.state.fast_reads is not None:
                await app.state.fast_reads.close()
            engine.dispose()

    app = FastAPI(title="PhenoMVS", version="1", description=DESCRIPTION, lifespan=lifespan,
                  openapi_url=f"{API_PREFIX}/openapi.json", docs_url=f"{API_PREFIX}/docs", redoc_url=None)
    app.state.settings = settings
    app.state.storage = open_storage(settings)  # a local folder, or S3 when STORAGE_URL says s3://
    registry = CollectorRegistry()
    registry.register(metrics.ServiceCollector(app))
    app.state.metrics = registry
    errors.install(app)

    app.include_router(health.router)
    app.include_router(metrics.router)
    api = APIRouter(prefix=API_PREFIX)
    api.include_router(health.router)
    # Jobs and results first: a request is matched against the routes in this order (FastAPI walks them one by
    # one), and the job-status poll and the plant series are what dashboards ask for most; no two routes of
    # these modules answer the same path (test_api_core.py: each route is reached by its own path).
    for module in (jobs, observations, keys, projects, members, plants, captures, artifacts, environment, growth,
                   validation, uploads, events, webhooks):
        api.include_router(module.router)
    app.include_router(api)
    app.include_router(brapi.router)
    app.add_middleware(BodyLimit)
    app.add_middleware(AccessLog)
    if os.environ.get("PHENOMVS_JSON_LOGS") == "1":  # set by `phenomvs serve`; tests keep Python's logging
        jsonlog.configure(write_in_thread=True)
    return app
