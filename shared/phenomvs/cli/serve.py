"""``phenomvs serve``: the whole service on one machine (``make run``).

With no settings it runs on embedded defaults under ``./var``: SQLite, a local storage folder and
a broker on SQLite (kombu's SQLAlchemy transport), so nothing else needs to be installed. With
``DATABASE_URL`` and ``BROKER_URL`` set, the same command runs against Postgres and Redis. It
migrates the database, creates an admin key on first start (printed once), then runs the API under
uvicorn and one worker on both queues until Ctrl-C.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

from phenomvs.errors import PhenoMVSError

#: Seconds an idle HTTP/1.1 connection is kept open (uvicorn's default is 5). Longer than the idle expiry of
#: common clients' pools (httpx and requests: 5 s) on purpose: with equal timeouts a client can send a request
#: on a connection in the very moment the server closes it, and gets "server disconnected" (seen under load).
KEEP_ALIVE_S = 75


def register(commands) -> None:
    serve = commands.add_parser("serve", help="run the HTTP API and a worker on this machine",
                                description="Run the PhenoMVS service: database migrations, the HTTP API "
                                            "(uvicorn) and one worker (Celery) on both queues.")
    serve.add_argument("--host", default="127.0.0.1", help="address the API listens on (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=8000, help="port of the API (default 8000)")
    serve.add_argument("--no-worker", action="store_true", help="run the API only (workers run elsewhere)")
    serve.add_argument("--api-processes", type=int, default=1, metavar="N",
                       help="uvicorn worker processes serving the API (default 1; about one per core)")
    serve.set_defaults(run=run_serve)


def run_serve(args: argparse.Namespace) -> int:
    from phenomvs.store.auth import ensure_admin
    from phenomvs.store.db import make_engine, session_factory, transaction
    from phenomvs.store.migrate import upgrade
    from phenomvs.store.settings import ServiceSettings

    if args.api_processes < 1:
        raise PhenoMVSError(f"--api-processes must be at least 1, got {args.api_processes}")
    settings = ServiceSettings.from_env()
    settings.state_dir.mkdir(parents=True, exist_ok=True)
    upgrade(settings.database_url)
    with transaction(session_factory(make_engine(settings.database_url))) as session:
        admin_key = ensure_admin(session)

    url = f"http://{args.host}:{args.port}"
    environment = {**os.environ, "PHENOMVS_STATE_DIR": str(settings.state_dir), "PHENOMVS_API_URL": url,
                   "PHENOMVS_JSON_LOGS": "1", "PHENOMVS_SERVED": "1"}
    processes = [subprocess.Popen([sys.executable, "-m", "uvicorn", "phenomvs_api.app:create_app", "--factory",
                                   "--host", args.host, "--port", str(args.port), "--log-level", "warning",
                                   "--timeout-keep-alive", str(KEEP_ALIVE_S), "--workers", str(args.api_processes)],
                                  env=environment)]
    if not args.no_worker:
        processes.append(subprocess.Popen(worker_command(queues="reconstruct,traits"), env=environment))

    print(f"PhenoMVS API     {url}/api/v1")
    print(f"OpenAPI docs     {url}/api/v1/docs")
    print(f"state            {settings.state_dir} ({_redact(settings.database_url)})")
    if admin_key:
        print(f"admin API key    {admin_key}    (shown once: keep it)")
        print(f'try              curl -H "Authorization: Bearer {admin_key}" {url}/api/v1/projects')
    print("Ctrl-C stops the service.", flush=True)
    return _supervise(processes)


def worker_command(queues: str, concurrency: int = 1) -> list[str]:
    """The command line of one Celery worker on ``queues`` (comma-separated)."""
    return [sys.executable, "-m", "celery", "-A", "phenomvs_worker.app", "worker", "-Q", queues,
            "--concurrency", str(concurrency), "--loglevel", "WARNING", "--without-gossip", "--without-mingle"]


def _supervise(processes: list[subprocess.Popen]) -> int:
    """Wait until Ctrl-C or until one process ends; then stop the others."""
    stopping = False

    def stop(_signum, _frame) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGTERM, stop)
    try:
        while not stopping and all(p.poll() is None for p in processes):
            time.sleep(0.5)
    except KeyboardInterrupt:  # Ctrl-C: a normal way to stop
        stopping = True
    for process in processes:
        if process.poll() is None:
            process.terminate()
    for process in processes:
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
    failed = [p for p in processes if p.returncode not in (0, -signal.SIGTERM, None)]
    return 1 if failed and not stopping else 0


def _redact(url: str) -> str:
    """A database URL without its password."""
    if "@" not in url or "://" not in url:
        return url
    scheme, rest = url.split("://", 1)
    credentials, host = rest.rsplit("@", 1)
    return f"{scheme}://{credentials.split(':', 1)[0]}:***@{host}"
