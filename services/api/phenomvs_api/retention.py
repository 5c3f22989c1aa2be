"""The API process's retention sweep, once an hour (``phenomvs.store.retention``): every project's policy, and
the ``Idempotency-Key`` answers past their keeping time."""

from __future__ import annotations

import asyncio
import logging
from dataclasses import asdict

from fastapi.concurrency import run_in_threadpool

from phenomvs.store.retention import expire_idempotency_records, sweep

#: Seconds between two sweeps; policies are in days, so an hour is prompt enough.
SWEEP_EVERY_S = 3600.0
log = logging.getLogger("phenomvs.api.retention")


async def retention_task(app) -> None:  # noqa: ANN001 - the FastAPI app
    """Sweep until cancelled (started by the app's lifespan); a failed sweep is logged and tried again."""
    while True:
        try:
            report = await run_in_threadpool(sweep, app.state.sessions, app.state.storage)
            if report.photos or report.intermediate_files:
                log.info("retention freed %d photos and %d intermediate files", report.photos,
                         report.intermediate_files, extra={"retention": asdict(report)})
            expired = await run_in_threadpool(expire_idempotency_records, app.state.sessions,
                                              app.state.settings.idempotency_keep_s)
            if expired:
                log.info("deleted %d expired idempotency records", expired)
        except Exception:  # noqa: BLE001 - a database hiccup must not end the loop
            log.exception("retention sweep failed; trying again")
        await asyncio.sleep(getattr(app.state, "retention_sweep_s", SWEEP_EVERY_S))
