"""What keeps parallel test workers (pytest-xdist, ``-n 2``) apart on the machine's shared PostgreSQL and Redis.

Each worker makes its own Postgres databases, their names carrying the worker id (``gw0``, ``gw1``; ``main``
without xdist) beside a random part, and queues on Redis databases of its own, one a purpose: two workers never
see each other's rows, queues or tasks, and flushing a Redis database empties only the worker's own.
"""

from __future__ import annotations

import os
import re
import uuid

#: The purposes that queue on the machine's Redis (127.0.0.1:6379), each on a database of its own a worker.
REDIS_PURPOSES = ("e2e", "worker")
#: Databases 0 and 1 are left to people's own use of the machine's Redis.
_LOWEST_REDIS_DB = 2
_REDIS_DATABASES = 16  # redis-server's default number of databases


def worker_id() -> str:
    """The xdist worker running this process (``gw0``, ``gw1`` ...), or ``main`` without xdist."""
    return os.environ.get("PYTEST_XDIST_WORKER", "main")


def worker_index() -> int:
    found = re.fullmatch(r"gw(\d+)", worker_id())
    return int(found.group(1)) if found else 0


def database_name(prefix: str) -> str:
    """A fresh Postgres database name of this worker: ``<prefix>_<worker>_<random>``."""
    return f"{prefix}_{worker_id()}_{uuid.uuid4().hex[:8]}"


def redis_url(purpose: str) -> str:
    """The Redis database (on 127.0.0.1:6379) of ``purpose`` for this worker: 15 and 14 without xdist or on
    gw0, 13 and 12 on gw1, and so on down to 2."""
    db = _REDIS_DATABASES - 1 - len(REDIS_PURPOSES) * worker_index() - REDIS_PURPOSES.index(purpose)
    if db < _LOWEST_REDIS_DB:
        raise RuntimeError(f"xdist worker {worker_id()} has no Redis database of its own for {purpose!r}: "
                           f"run with fewer workers")
    return f"redis://127.0.0.1:6379/{db}"
