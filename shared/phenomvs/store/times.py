"""Timezone-aware UTC times: what the database stores and the API speaks."""

from __future__ import annotations

from datetime import datetime, timezone


def as_utc(value: datetime | None) -> datetime | None:
    """``value`` in UTC; a naive time is taken as UTC already (SQLite returns stored times naive)."""
    if value is None:
        return None
    if value.tzinfo is None:
        return value.replace(tzinfo=timezone.utc)
    return value.astimezone(timezone.utc)


def iso_utc(moment: datetime) -> str:
    """``moment`` in ISO 8601 UTC with a ``Z``, as the API writes times: ``2026-03-01T09:00:00Z``, with a
    fraction of a second only when there is one, its trailing zeros dropped (``09:00:00.25Z``), as
    PostgreSQL's JSON writes times (the time series are built by the database there)."""
    text = as_utc(moment).replace(tzinfo=None).isoformat()
    if "." in text:
        text = text.rstrip("0")
    return text + "Z"
