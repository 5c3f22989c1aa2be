"""The Celery app of the PhenoMVS workers: ``celery -A phenomvs_worker.app worker -Q traits`` (or ``reconstruct``)."""

from __future__ import annotations

import threading

from celery.signals import worker_process_init, worker_ready, worker_shutdown

from phenomvs.store import jsonlog
from phenomvs.store.queue import make_celery
from phenomvs.store.settings import ServiceSettings

settings = ServiceSettings.from_env()
app = make_celery(settings, name="phenomvs-worker")
app.conf.include = ["phenomvs_worker.tasks"]

#: How often a worker looks for jobs whose message was lost (a killed worker, a restarted broker).
SWEEP_INTERVAL_S = settings.sweep_interval_s
_sweeping = threading.Event()


@worker_process_init.connect
def _logging(**_kwargs) -> None:
    jsonlog.configure()


@worker_ready.connect
def _start_sweeping(sender=None, **_kwargs) -> None:
    jsonlog.configure()
    from phenomvs_worker.tasks import sweep_orphans

    def loop() -> None:
        sweep_orphans()
        while not _sweeping.wait(SWEEP_INTERVAL_S):
            sweep_orphans()

    threading.Thread(target=loop, name="orphan-sweep", daemon=True).start()


@worker_shutdown.connect
def _stop_sweeping(**_kwargs) -> None:
    _sweeping.set()
