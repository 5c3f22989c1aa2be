"""API keys: generation, hashing, look-up, revocation, and the first admin.

A key reads ``pmv_<prefix>_<secret>``: ``prefix`` (12 hex characters, 48 bits) is stored in clear and
finds the row; ``secret`` (32 bytes from :mod:`secrets`, URL-safe base64) is never stored, only
``sha256(secret)`` in hex. A plain SHA-256 is enough here, unlike for passwords: a password has little
entropy, so a stolen hash table could be searched by guessing, and a slow salted hash (scrypt, argon2)
is what makes that costly; a 256-bit random secret cannot be guessed at any speed, so a fast hash
loses nothing and keeps every request's check to a microsecond. The comparison uses
:func:`hmac.compare_digest` so its time does not tell how much of a guess was right.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone

from sqlalchemy import Select, select
from sqlalchemy.orm import Session, joinedload

from phenomvs.errors import PhenoMVSError
from phenomvs.store.models import ApiKey, User

KEY_PATTERN = re.compile(r"^pmv_([0-9a-f]{12})_([A-Za-z0-9_-]{43})$")
ADMIN_NAME = "admin"
#: ``last_used_at`` is written at most this often per key (a write per request would serialise SQLite).
LAST_USED_RESOLUTION = timedelta(minutes=1)


@dataclass(frozen=True)
class NewKey:
    """A key just made: ``secret`` is the whole key string, shown to its owner once and never stored."""

    row: ApiKey
    secret: str


def hash_secret(secret: str) -> str:
    """SHA-256 (hex) of a key's secret part."""
    return hashlib.sha256(secret.encode("ascii")).hexdigest()


def parse_key(key: str) -> tuple[str, str] | None:
    """``(prefix, secret)`` of a key string, None when it is not shaped like a key."""
    match = KEY_PATTERN.match(key.strip()) if key else None
    return (match.group(1), match.group(2)) if match else None


def create_key(session: Session, user: User, name: str = "default") -> NewKey:
    """A new key for ``user`` (flushed, not committed)."""
    for _ in range(5):  # a 48-bit prefix collides about never; retry rather than fail if it does
        prefix = secrets.token_hex(6)
        if session.scalar(select(ApiKey.id).where(ApiKey.prefix == prefix)) is None:
            break
    else:  # pragma: no cover - 5 collisions of a 48-bit random value
        raise PhenoMVSError("could not draw a unique key prefix; try again")
    secret = secrets.token_urlsafe(32)
    row = ApiKey(user=user, name=name, prefix=prefix, key_hash=hash_secret(secret))
    session.add(row)
    session.flush()
    return NewKey(row, f"pmv_{prefix}_{secret}")


def key_query(prefix: str) -> Select:
    """The key row of ``prefix`` with its user in the same query (every request needs the user, and a lazy
    load would be a second round trip); extend it with more entities to fetch them in that trip too."""
    return select(ApiKey).options(joinedload(ApiKey.user)).where(ApiKey.prefix == prefix)


def check_key(row: ApiKey | None, secret: str) -> ApiKey | None:
    """``row`` if ``secret`` is its secret and it is not revoked, else None; moves ``last_used_at`` on."""
    if row is None or not hmac.compare_digest(row.key_hash, hash_secret(secret)):
        return None
    if row.revoked_at is not None:
        return None
    now = datetime.now(timezone.utc)
    last = row.last_used_at
    if last is not None and last.tzinfo is None:  # SQLite hands datetimes back naive (they are UTC)
        last = last.replace(tzinfo=timezone.utc)
    if last is None or now - last > LAST_USED_RESOLUTION:
        row.last_used_at = now
    return row


def authenticate(session: Session, key: str) -> ApiKey | None:
    """The live key row for the key string ``key``, else None (malformed, unknown, wrong secret, revoked)."""
    parts = parse_key(key)
    if parts is None:
        return None
    prefix, secret = parts
    return check_key(session.scalar(key_query(prefix)), secret)


def revoke(session: Session, key: ApiKey) -> None:
    """Revoke ``key`` (idempotent: revoking twice keeps the first time)."""
    if key.revoked_at is None:
        key.revoked_at = datetime.now(timezone.utc)


def create_user(session: Session, name: str, *, email: str | None = None, superuser: bool = False) -> User:
    """A new user (flushed); a taken name raises PhenoMVSError."""
    if session.scalar(select(User.id).where(User.name == name)) is not None:
        raise PhenoMVSError(f"a user named {name!r} already exists")
    user = User(name=name, email=email, is_superuser=superuser)
    session.add(user)
    session.flush()
    return user


def ensure_admin(session: Session) -> str | None:
    """On first start (no superuser yet), create user ``admin`` with one key and return the key, else None.

    The caller commits and shows the key once (``phenomvs serve`` prints it); it cannot be read back.
    """
    if session.scalar(select(User.id).where(User.is_superuser.is_(True)).limit(1)) is not None:
        return None
    user = session.scalar(select(User).where(User.name == ADMIN_NAME))
    if user is None:
        user = create_user(session, ADMIN_NAME, superuser=True)
    else:
        user.is_superuser = True
    return create_key(session, user, name="first start").secret
