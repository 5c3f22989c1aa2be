"""Webhook events: found in the database, signed, delivered with retries and logged.

The events are read from the tables that record them (a job that ended, a capture that was made),
not pushed by the code that changes them, so a worker on another machine needs no hook of its own;
:func:`collect` turns what changed into :class:`WebhookDelivery` rows (once per webhook and event, by
the unique ``event_key``), :func:`deliver_due` posts the due ones.

A delivery is ``POST <url>`` with a JSON body ``{"id", "event", "project_id", "created_at", "data"}`` and headers
``X-PhenoMVS-Event``, ``X-PhenoMVS-Delivery`` (the delivery id: receivers drop repeats by it) and
``X-PhenoMVS-Signature: sha256=<hex HMAC-SHA256 of the raw body with the webhook's secret>``. A 2xx answer
delivers it; anything else (or no answer within ``TIMEOUT_S``) is retried after ``backoff_s * 2**(tries-1)``
seconds (capped at ``MAX_BACKOFF_S``), and the delivery fails after ``MAX_ATTEMPTS`` tries.

A webhook URL is a request the server makes on a user's behalf, so it may not point where the user could
not go (server-side request forgery): a host that resolves to this machine, a private network, a
link-local address (cloud metadata endpoints live at 169.254.169.254) or any other non-public address is
refused, when the webhook is registered and again before every delivery (DNS may change in between).
``allow_private`` (``PHENOMVS_WEBHOOK_ALLOW_PRIVATE=1``) admits loopback and private networks, for a lab
whose receivers are on its own network; link-local, multicast and unspecified addresses stay refused.
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import json
import socket
import time
from datetime import datetime, timedelta, timezone
from urllib.parse import urlsplit

from sqlalchemy import select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from phenomvs.errors import PhenoMVSError
from phenomvs.store.models import Capture, Job, JobState
from phenomvs.store.times import as_utc, iso_utc
from phenomvs.store.webhook_models import Webhook, WebhookDelivery

MAX_ATTEMPTS = 8
BACKOFF_S = 5.0
MAX_BACKOFF_S = 3600.0
TIMEOUT_S = 10.0
#: A dispatcher that claimed a delivery and died leaves it to another after this long.
LEASE_S = 60.0
LOG_TRIES = 20


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


def _iso(moment: datetime | None) -> str | None:
    return None if moment is None else iso_utc(moment)


class TargetRefused(PhenoMVSError):
    """A webhook URL whose host is not a public address (see the module's notes on request forgery)."""

    code = "webhook_target_refused"


def refused_address(address: str, allow_private: bool = False) -> str | None:
    """Why the IP ``address`` may not receive webhooks, or None when it may."""
    ip = ipaddress.ip_address(address)
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    if ip.is_link_local:
        return "a link-local address"
    if ip.is_multicast or ip.is_unspecified:
        return "not a unicast address"
    if allow_private and (ip.is_loopback or ip.is_private):
        return None
    if ip.is_loopback:
        return "this machine"
    if ip.is_private or ip.is_reserved or not ip.is_global:
        return "a private or reserved address"
    return None


def check_target(url: str, allow_private: bool = False) -> None:
    """Raise :class:`TargetRefused` unless every address the URL's host resolves to may receive webhooks."""
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise TargetRefused(f"{url!r} is not an http(s) URL with a host")
    try:
        infos = socket.getaddrinfo(parts.hostname, parts.port or (443 if parts.scheme == "https" else 80),
                                   type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise TargetRefused(f"the webhook host {parts.hostname!r} does not resolve ({exc})") from None
    for info in infos:
        address = info[4][0]
        if (why := refused_address(address, allow_private)) is not None:
            raise TargetRefused(f"the webhook host {parts.hostname!r} resolves to {address}, {why}: webhooks go "
                                "to public addresses only (PHENOMVS_WEBHOOK_ALLOW_PRIVATE=1 admits the lab's own "
                                "network)")


def sign(secret: str, body: bytes) -> str:
    """The ``X-PhenoMVS-Signature`` header value of ``body``: ``sha256=`` and the hex HMAC-SHA256."""
    return "sha256=" + hmac.new(secret.encode(), body, hashlib.sha256).hexdigest()


def verify(secret: str, body: bytes, signature: str) -> bool:
    """Whether ``signature`` is that of ``body`` (constant-time; for receivers and tests)."""
    return hmac.compare_digest(sign(secret, body), signature or "")


def _job_data(job: Job) -> dict:
    return {"job_id": job.id, "capture_id": job.capture_id, "state": job.state.value, "stages": job.stages,
            "progress": job.progress, "error": job.error, "finished_at": _iso(job.finished_at)}


def _capture_data(capture: Capture) -> dict:
    return {"capture_id": capture.id, "plant_id": capture.plant_id, "captured_at": _iso(capture.captured_at),
            "kind": capture.kind.value, "source": capture.source.value, "created_at": _iso(capture.created_at)}


def collect(session: Session, since: datetime | None = None) -> int:
    """Add a pending delivery for each event of an active webhook since ``since`` (and since the webhook was
    made); events already recorded are skipped. Commits; returns how many deliveries were added."""
    hooks = list(session.scalars(select(Webhook).where(Webhook.active.is_(True))))
    added = 0
    for hook in hooks:
        start = max(as_utc(hook.created_at), as_utc(since)) if since is not None else as_utc(hook.created_at)
        events: list[tuple[str, str, dict]] = []
        if {"job.succeeded", "job.failed"} & set(hook.events):
            ended = session.scalars(select(Job).where(
                Job.project_id == hook.project_id, Job.state.in_((JobState.succeeded, JobState.failed)),
                Job.finished_at >= start))
            for job in ended:
                event = f"job.{job.state.value}"
                if event in hook.events:  # a rerun ends again later: a new event
                    events.append((event, f"{event}:{job.id}:{_iso(job.finished_at)}", _job_data(job)))
        if "capture.created" in hook.events:
            for capture in session.scalars(select(Capture).where(Capture.project_id == hook.project_id,
                                                                  Capture.created_at >= start)):
                events.append(("capture.created", f"capture.created:{capture.id}", _capture_data(capture)))
        if not events:
            continue
        known = set(session.scalars(select(WebhookDelivery.event_key).where(
            WebhookDelivery.webhook_id == hook.id, WebhookDelivery.event_key.in_([e[1] for e in events]))))
        for event, key, data in events:
            if key in known:
                continue
            try:
                with session.begin_nested():
                    session.add(WebhookDelivery(webhook_id=hook.id, project_id=hook.project_id, event=event,
                                                event_key=key, payload=data, state="pending", attempts=0,
                                                next_attempt_at=utcnow(), log=[]))
                added += 1
            except IntegrityError:  # another dispatcher recorded it meanwhile
                pass
    session.commit()
    return added


def body_of(delivery: WebhookDelivery) -> bytes:
    return json.dumps({"id": delivery.id, "event": delivery.event, "project_id": delivery.project_id,
                       "created_at": _iso(delivery.created_at), "data": delivery.payload},
                      separators=(",", ":"), sort_keys=True).encode()


def _claim(session: Session, delivery_id: int, attempts: int, now: datetime) -> bool:
    """Take a due delivery for one try (a lease, so two dispatchers never send it at the same moment)."""
    claimed = session.execute(update(WebhookDelivery).where(
        WebhookDelivery.id == delivery_id, WebhookDelivery.state == "pending",
        WebhookDelivery.attempts == attempts, WebhookDelivery.next_attempt_at <= now)
        .values(next_attempt_at=now + timedelta(seconds=LEASE_S))).rowcount == 1
    session.commit()
    return claimed


def deliver_due(sessions: sessionmaker[Session], http, *, backoff_s: float = BACKOFF_S,
                max_attempts: int = MAX_ATTEMPTS, limit: int = 50, allow_private: bool = False) -> int:
    """Try every due delivery once through ``http`` (an ``httpx.Client``); returns how many were tried.

    A delivery whose host now resolves to a refused address fails at once, without retries."""
    now = utcnow()
    with sessions() as session:
        due = list(session.execute(select(WebhookDelivery.id, WebhookDelivery.attempts).where(
            WebhookDelivery.state == "pending", WebhookDelivery.next_attempt_at <= now)
            .order_by(WebhookDelivery.next_attempt_at).limit(limit)))
    tried = 0
    for delivery_id, attempts in due:
        with sessions() as session:
            if not _claim(session, delivery_id, attempts, now):
                continue
            delivery = session.get(WebhookDelivery, delivery_id)
            hook = session.get(Webhook, delivery.webhook_id)
            body = body_of(delivery)
            headers = {"Content-Type": "application/json", "User-Agent": "PhenoMVS-Webhooks/1",
                       "X-PhenoMVS-Event": delivery.event, "X-PhenoMVS-Delivery": str(delivery.id),
                       "X-PhenoMVS-Signature": sign(hook.secret, body)}
            started = time.monotonic()
            status, error, refused = None, None, False
            try:
                check_target(hook.url, allow_private)
                response = http.post(hook.url, content=body, headers=headers, timeout=TIMEOUT_S)
                status = response.status_code
                if not 200 <= status < 300:
                    error = f"HTTP {status}: {response.text[:200]}"
            except TargetRefused as exc:
                error, refused = f"refused: {exc}"[:300], True
            except Exception as exc:  # noqa: BLE001 - any failure to reach the receiver is a failed try
                error = f"{exc.__class__.__name__}: {exc}"[:300]
            tried += 1
            delivery.attempts += 1
            delivery.last_status, delivery.last_error = status, error
            delivery.log = [*(delivery.log or [])[-(LOG_TRIES - 1):], {
                "time": _iso(utcnow()), "status": status, "error": error,
                "seconds": round(time.monotonic() - started, 3)}]
            if error is None:
                delivery.state, delivery.delivered_at = "delivered", utcnow()
            elif refused or delivery.attempts >= max_attempts:
                delivery.state = "failed"
            else:
                wait = min(backoff_s * 2 ** (delivery.attempts - 1), MAX_BACKOFF_S)
                delivery.next_attempt_at = utcnow() + timedelta(seconds=wait)
            session.commit()
    return tried


class Dispatcher:
    """One pass of collecting and delivering, with its own watermark; run it every few seconds."""

    def __init__(self, sessions: sessionmaker[Session], http, *, backoff_s: float = BACKOFF_S,
                 max_attempts: int = MAX_ATTEMPTS, lookback_s: float = 24 * 3600, allow_private: bool = False) -> None:
        self.sessions, self.http = sessions, http
        self.backoff_s, self.max_attempts, self.allow_private = backoff_s, max_attempts, allow_private
        self.since = utcnow() - timedelta(seconds=lookback_s)

    def run_once(self) -> int:
        scanned_at = utcnow()
        with self.sessions() as session:
            collect(session, self.since)
        # A margin for rows written just before the scan whose transaction committed after it.
        self.since = scanned_at - timedelta(seconds=60)
        return deliver_due(self.sessions, self.http, backoff_s=self.backoff_s, max_attempts=self.max_attempts,
                           allow_private=self.allow_private)
