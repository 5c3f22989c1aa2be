"""PRIVATE backing services for the fault tests, started and stopped by the tests themselves: a Redis on a free
port (never the machine's shared one on 6379), a PostgreSQL cluster in a temporary folder on a free port
(run as the ``postgres`` user when we are root, since initdb refuses root), a small tmpfs to fill up, and
Celery workers. Each helper skips the test with the reason when its program or permission is missing."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout: float, up: bool = True) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                if up:
                    return
        except OSError:
            if not up:
                return
        time.sleep(0.1)
    raise AssertionError(f"port {port} did not come {'up' if up else 'down'} in {timeout} s")


class PrivateRedis:
    """``redis-server`` on a free port with no persistence: a restart loses every queued message (the harsh case)."""

    def __init__(self, folder: Path) -> None:
        self.binary = shutil.which("redis-server")
        if self.binary is None:
            pytest.skip("redis-server is not installed")
        self.port, self.folder, self.process = free_port(), folder, None
        folder.mkdir(parents=True, exist_ok=True)

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> None:
        self.process = subprocess.Popen([self.binary, "--port", str(self.port), "--bind", "127.0.0.1", "--save", "",
                                         "--appendonly", "no", "--dir", str(self.folder)],
                                        stdout=open(self.folder / "redis.log", "ab"), stderr=subprocess.STDOUT)
        _wait_port(self.port, 20)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGKILL)  # as a crash: nothing flushed
            self.process.wait(timeout=20)
        self.process = None
        _wait_port(self.port, 10, up=False)


def _pg_bin(name: str) -> str:
    found = sorted(Path("/usr/lib/postgresql").glob(f"*/bin/{name}"))
    path = str(found[-1]) if found else shutil.which(name)
    if path is None:
        pytest.skip(f"PostgreSQL's {name} is not installed")
    return path


class PrivatePostgres:
    """A throw-away PostgreSQL cluster (initdb + pg_ctl) in ``folder`` on a free port, trust auth on loopback."""

    def __init__(self) -> None:
        import tempfile

        self.port = free_port()
        # Under /tmp itself, not pytest's tmp_path: those folders are 0700 root, so ``postgres`` cannot enter them.
        self.folder = folder = Path(tempfile.mkdtemp(prefix="phenomvs-pg-"))
        self.data = folder / "data"
        self.as_user: list[str] = []
        if os.geteuid() == 0:
            if shutil.which("runuser") is None:
                pytest.skip("running as root without runuser: initdb refuses root")
            self.as_user = ["runuser", "-u", "postgres", "--"]
        folder.mkdir(parents=True, exist_ok=True)
        if self.as_user:
            shutil.chown(folder, "postgres")
            os.chmod(folder, 0o700)
        self.user = "postgres" if self.as_user else os.environ.get("USER", "postgres")
        self._run(_pg_bin("initdb"), "-D", str(self.data), "-A", "trust", "-U", self.user, "--no-sync")

    def _run(self, *command: str) -> None:
        done = subprocess.run([*self.as_user, *command], capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            raise AssertionError(f"{command[0]} failed: {done.stdout[-800:]} {done.stderr[-800:]}")

    @property
    def url(self) -> str:
        return f"postgresql+psycopg://{self.user}@127.0.0.1:{self.port}/postgres"

    def start(self) -> None:
        self._run(_pg_bin("pg_ctl"), "-D", str(self.data), "-l", str(self.folder / "postgres.log"), "-w", "-t", "60",
                  "-o", f"-p {self.port} -k {self.folder} -c listen_addresses=127.0.0.1 -c fsync=off", "start")

    def stop(self, mode: str = "immediate") -> None:
        self._run(_pg_bin("pg_ctl"), "-D", str(self.data), "-m", mode, "-w", "stop")

    def remove(self) -> None:
        """Stop the cluster if it runs and delete its folder."""
        subprocess.run([*self.as_user, _pg_bin("pg_ctl"), "-D", str(self.data), "-m", "immediate", "-w", "stop"],
                       capture_output=True, timeout=60)
        shutil.rmtree(self.folder, ignore_errors=True)


class Tmpfs:
    """A tmpfs of ``size_kib`` mounted on ``folder`` (root only): a disk that really fills up (ENOSPC)."""

    def __init__(self, folder: Path, size_kib: int) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs", str(folder)],
                              capture_output=True, text=True)
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip()[:120]}); the disk-full test needs root")

    def unmount(self) -> None:
        subprocess.run(["umount", "-l", str(self.folder)], capture_output=True)


def start_worker(environment: dict[str, str], log: Path, queues: str = "reconstruct,traits") -> subprocess.Popen:
    """A real Celery worker process (``phenomvs serve``'s own command), in its own process group."""
    from phenomvs.cli.serve import worker_command

    return subprocess.Popen(worker_command(queues), env={**os.environ, **environment}, stdout=open(log, "ab"),
                            stderr=subprocess.STDOUT, start_new_session=True)


def kill(process: subprocess.Popen, sig: int = signal.SIGKILL) -> None:
    try:
        os.killpg(process.pid, sig)
    except ProcessLookupError:
        pass
    try:
        process.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=10)
