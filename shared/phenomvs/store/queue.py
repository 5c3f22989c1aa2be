"""The job queue: the Celery configuration shared by the API (which only sends) and the workers.

Two queues share the load across machines: ``reconstruct`` (heavy, may run on GPU machines) and
``traits`` (light). A job is a chain of stages; each stage is one message ``phenomvs.run_stage``
``(job_id, stage)`` sent to the queue of that stage once the stage before it has completed.

The settings are those of work that must not be lost: the message is acknowledged only after the
stage has finished (``acks_late``) and given back if its worker dies (``reject_on_worker_lost``); a
worker takes one message at a time (prefetch 1); Redis's visibility timeout is longer than the longest
job, so a slow stage is never handed to a second worker while the first still runs. A worker killed
outright is detected by its stale heartbeat in the database (see :mod:`phenomvs.store.jobs`).
"""

from __future__ import annotations

from functools import lru_cache

from celery import Celery

from phenomvs.store.settings import ServiceSettings

QUEUES = ("reconstruct", "traits")
RUN_STAGE = "phenomvs.run_stage"
#: Soft time limit (the stage gets an exception it can clean up after) below the hard one.
SOFT_LIMIT_MARGIN_S = 60


def queue_for(stage: str) -> str:
    return "reconstruct" if stage == "reconstruct" else "traits"


def make_celery(settings: ServiceSettings, name: str = "phenomvs") -> Celery:
    app = Celery(name, broker=settings.broker_url)
    app.conf.update(
        task_serializer="json",
        accept_content=["json"],
        result_backend=None,
        task_ignore_result=True,
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_time_limit=settings.job_time_limit_s,
        task_soft_time_limit=max(settings.job_time_limit_s - SOFT_LIMIT_MARGIN_S, 1),
        broker_transport_options=_transport_options(settings),
        broker_connection_retry_on_startup=True,
        task_default_queue="traits",
        task_routes={RUN_STAGE: {"queue": "traits"}},
        worker_hijack_root_logger=False,
        # Our JSON lines go to stderr as they are, not re-logged through Celery's own format.
        worker_redirect_stdouts=False,
        worker_send_task_events=False,
    )
    return app


def _transport_options(settings: ServiceSettings) -> dict:
    # Redis hands an unacknowledged message to another worker after the visibility timeout: keep it
    # above the longest job. (kombu's SQLAlchemy transport passes its options to create_engine,
    # which refuses unknown ones; it has no visibility timeout.)
    if settings.broker_url.startswith(("redis://", "rediss://")):
        return {"visibility_timeout": settings.job_time_limit_s * 2}
    return {}


@lru_cache(maxsize=8)
def _client(settings: ServiceSettings) -> Celery:
    return make_celery(settings, name="phenomvs-client")


def send_stage(settings: ServiceSettings, job_id: int, stage: str) -> None:
    """Queue stage ``stage`` of job ``job_id`` on its queue."""
    _client(settings).send_task(RUN_STAGE, args=[job_id, stage], queue=queue_for(stage))


def enqueue_job(settings: ServiceSettings, job_id: int) -> str:
    """Queue the job's next unfinished stage (the first one below 100 %); returns its name.

    Call it after the job's row is committed (``state = queued``).
    """
    from phenomvs.store.db import session_factory
    from phenomvs.store.jobs import next_stage
    from phenomvs.store.models import Job

    engine = _engine(settings.database_url)
    with session_factory(engine)() as session:
        job = session.get(Job, job_id)
        if job is None:
            raise LookupError(f"no job {job_id}")
        stage = next_stage(job)
    if stage is None:
        raise ValueError(f"job {job_id} has no stage left to run")
    send_stage(settings, job_id, stage)
    return stage


@lru_cache(maxsize=8)
def _engine(url: str):
    from phenomvs.store.db import make_engine

    return make_engine(url)


def broker_ok(settings: ServiceSettings, timeout: float = 2.0) -> bool:
    """Whether the broker answers (for ``/readyz``)."""
    try:
        with _client(settings).connection_for_write() as connection:
            connection.ensure_connection(max_retries=1, timeout=timeout)
            connection.default_channel  # noqa: B018 - opening the channel is the check
        return True
    except Exception:  # any failure to reach the broker means "not ready"
        return False


def queue_depths(settings: ServiceSettings) -> dict[str, int]:
    """Messages waiting on each queue (for ``/metrics``); -1 where the broker cannot tell."""
    depths: dict[str, int] = {}
    try:
        with _client(settings).connection_for_write() as connection:
            channel = connection.default_channel
            for queue in QUEUES:
                try:
                    depths[queue] = int(channel.queue_declare(queue, passive=True).message_count)
                except Exception:  # the queue does not exist yet: nothing was ever sent to it
                    depths[queue] = 0
    except Exception:
        return {queue: -1 for queue in QUEUES}
    return depths
