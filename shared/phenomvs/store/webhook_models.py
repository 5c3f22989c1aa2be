"""Tables of per-project webhooks, on the same ``Base`` as :mod:`phenomvs.store.models`.

- :class:`Webhook`: a URL that receives the project's events (``job.succeeded``, ``job.failed``,
  ``capture.created``), signed with its own secret (HMAC-SHA256 over the body);
- :class:`WebhookDelivery`: one event for one webhook and every try to deliver it (the delivery log):
  ``pending`` until a 2xx answer makes it ``delivered``, retried with exponential backoff, ``failed``
  after the last try. ``event_key`` (e.g. ``job.succeeded:12:2026-05-01T09:00:00Z``) is unique per webhook,
  so an event seen twice (two API processes, a rescan) is delivered once.

Created by the migration ``0004_webhooks``.
"""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import Boolean, ForeignKey, Index, Integer, String, Text, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from phenomvs.store.models import Base, utcnow

WEBHOOK_EVENTS = ("job.succeeded", "job.failed", "capture.created")
DELIVERY_STATES = ("pending", "delivered", "failed")


class Webhook(Base):
    __tablename__ = "webhooks"

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    url: Mapped[str] = mapped_column(String(2048))
    secret: Mapped[str] = mapped_column(String(128))
    events: Mapped[list]
    active: Mapped[bool] = mapped_column(Boolean, default=True)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class WebhookDelivery(Base):
    __tablename__ = "webhook_deliveries"
    __table_args__ = (UniqueConstraint("webhook_id", "event_key"),
                      Index("ix_webhook_deliveries_state_next", "state", "next_attempt_at"))

    id: Mapped[int] = mapped_column(primary_key=True)
    webhook_id: Mapped[int] = mapped_column(ForeignKey("webhooks.id", ondelete="CASCADE"), index=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"))
    event: Mapped[str] = mapped_column(String(32))
    event_key: Mapped[str] = mapped_column(String(160))
    payload: Mapped[dict]
    state: Mapped[str] = mapped_column(String(16), default="pending")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    next_attempt_at: Mapped[datetime] = mapped_column(default=utcnow)
    #: Each try: ``{"time", "status" (HTTP status or null), "error", "seconds"}``, the last 20.
    log: Mapped[list] = mapped_column(default=list)
    last_status: Mapped[int | None]
    last_error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    delivered_at: Mapped[datetime | None]
