"""Webhooks per project: admins register URLs for ``job.succeeded``, ``job.failed`` and ``capture.created``;
each delivery is signed (``X-PhenoMVS-Signature: sha256=<HMAC-SHA256 of the body>``), retried with backoff,
and logged (``…/webhooks/{webhook_id}/deliveries``). The secret is shown once, when the webhook is made.

The API process runs the dispatcher (:func:`dispatcher_task`) every ``PHENOMVS_WEBHOOK_POLL_S`` seconds
(default 2; 0 turns it off); several API processes may run it, each event is still delivered once.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
from datetime import datetime
from typing import Annotated, Literal

from fastapi import APIRouter, FastAPI, Query, Request
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, Field, field_validator
from sqlalchemy import func, select

from phenomvs.store.access import get_in_project
from phenomvs.store.webhook_models import Webhook, WebhookDelivery
from phenomvs.store.webhooks import BACKOFF_S, MAX_ATTEMPTS, Dispatcher, check_target
from phenomvs_api.deps import DB, Admin, Paging, paginate, settings
from phenomvs_api.errors import responses
from phenomvs_api.schemas import Page

log = logging.getLogger("phenomvs.api.webhooks")
router = APIRouter(prefix="/projects/{project_id}/webhooks", tags=["webhooks"],
                   responses=responses(400, 401, 403, 404, 422))
EventName = Literal["job.succeeded", "job.failed", "capture.created"]


class WebhookCreate(BaseModel):
    url: Annotated[str, Field(min_length=8, max_length=2048, description="http(s) URL that receives the POSTs")]
    events: Annotated[list[EventName], Field(min_length=1)] = ["job.succeeded", "job.failed", "capture.created"]
    secret: Annotated[str | None, Field(min_length=16, max_length=128,
                                        description="HMAC key; made for you when left out")] = None

    @field_validator("url")
    @classmethod
    def _http(cls, url: str) -> str:
        if not url.lower().startswith(("http://", "https://")):
            raise ValueError("the URL must start with http:// or https://")
        return url


class WebhookOut(BaseModel):
    id: int
    project_id: int
    url: str
    events: list[str]
    active: bool
    created_at: datetime
    deliveries: dict[str, int] = Field(default_factory=dict, description="deliveries by state")


class WebhookCreated(WebhookOut):
    secret: str = Field(description="shown only now: verify X-PhenoMVS-Signature with it")


class DeliveryOut(BaseModel):
    id: int
    webhook_id: int
    event: str
    state: str
    attempts: int
    last_status: int | None
    last_error: str | None
    next_attempt_at: datetime | None
    created_at: datetime
    delivered_at: datetime | None
    payload: dict
    log: list[dict]


def _out(db, hook: Webhook, model=WebhookOut, **extra):
    counts = dict(db.execute(select(WebhookDelivery.state, func.count()).where(WebhookDelivery.webhook_id == hook.id)
                             .group_by(WebhookDelivery.state)).all())
    return model(id=hook.id, project_id=hook.project_id, url=hook.url, events=hook.events, active=hook.active,
                 created_at=hook.created_at, deliveries=counts, **extra)


@router.post("", status_code=201, response_model=WebhookCreated, summary="Register a webhook")
def create_webhook(body: WebhookCreate, request: Request, access: Admin, db: DB):
    check_target(body.url, settings(request).webhook_allow_private)
    secret = body.secret or secrets.token_urlsafe(32)
    hook = Webhook(project_id=access.project.id, url=body.url, secret=secret, events=sorted(set(body.events)),
                   active=True, created_by=access.user.id)
    db.add(hook)
    db.commit()
    return _out(db, hook, WebhookCreated, secret=secret)


@router.get("", response_model=Page[WebhookOut], summary="List the project's webhooks")
def list_webhooks(access: Admin, db: DB, page: Paging):
    hooks, cursor = paginate(db, select(Webhook).where(Webhook.project_id == access.project.id), Webhook.id, page)
    return Page(items=[_out(db, h) for h in hooks], next_cursor=cursor)


@router.get("/{webhook_id}", response_model=WebhookOut, summary="Get a webhook")
def get_webhook(webhook_id: int, access: Admin, db: DB):
    return _out(db, get_in_project(db, Webhook, webhook_id, access.project.id, "webhook"))


@router.delete("/{webhook_id}", status_code=204, summary="Remove a webhook and its delivery log")
def delete_webhook(webhook_id: int, access: Admin, db: DB):
    db.delete(get_in_project(db, Webhook, webhook_id, access.project.id, "webhook"))
    db.commit()


@router.get("/{webhook_id}/deliveries", response_model=Page[DeliveryOut], summary="The delivery log, newest first")
def list_deliveries(webhook_id: int, access: Admin, db: DB, page: Paging,
                    state: Annotated[Literal["pending", "delivered", "failed"] | None, Query()] = None):
    hook = get_in_project(db, Webhook, webhook_id, access.project.id, "webhook")
    statement = select(WebhookDelivery).where(WebhookDelivery.webhook_id == hook.id)
    if state is not None:
        statement = statement.where(WebhookDelivery.state == state)
    rows, cursor = paginate(db, statement, WebhookDelivery.id, page, newest_first=True)
    return Page(items=[DeliveryOut(id=d.id, webhook_id=d.webhook_id, event=d.event, state=d.state,
                                   attempts=d.attempts, last_status=d.last_status, last_error=d.last_error,
                                   next_attempt_at=d.next_attempt_at if d.state == "pending" else None,
                                   created_at=d.created_at, delivered_at=d.delivered_at, payload=d.payload,
                                   log=d.log or []) for d in rows], next_cursor=cursor)


# ------------------------------------------------------------------ the dispatcher of the API process

def poll_seconds(app: FastAPI) -> float:
    configured = getattr(app.state, "webhook_poll_s", None)  # tests set it on the app
    return float(configured if configured is not None else app.state.settings.webhook_poll_s)


async def dispatcher_task(app: FastAPI) -> None:
    """Collect and deliver webhook events until cancelled (started by the app's lifespan)."""
    import httpx

    poll = poll_seconds(app)
    backoff = float(getattr(app.state, "webhook_backoff_s", BACKOFF_S))
    with httpx.Client(follow_redirects=False) as http:
        dispatcher = Dispatcher(app.state.sessions, http, backoff_s=backoff,
                                max_attempts=int(getattr(app.state, "webhook_max_attempts", MAX_ATTEMPTS)),
                                allow_private=app.state.settings.webhook_allow_private)
        while True:
            try:
                await run_in_threadpool(dispatcher.run_once)
            except Exception:  # noqa: BLE001 - a database hiccup must not end the loop
                log.exception("webhook dispatch failed; trying again")
            await asyncio.sleep(poll)
