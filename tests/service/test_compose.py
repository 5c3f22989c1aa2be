"""The production stack's structure (no Docker engine runs here, so the files are checked, not run)."""

from __future__ import annotations

from pathlib import Path

import yaml

from phenomvs.store.queue import QUEUES

ROOT = Path(__file__).resolve().parents[2]


def _compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_the_stack_has_the_api_a_worker_per_queue_redis_and_postgres_all_with_health_checks():
    services = _compose()["services"]
    assert {"api", "postgres", "redis"} <= set(services)
    workers = {name: s for name, s in services.items() if "phenomvs_worker.app" in " ".join(s.get("command", []))}
    served = set()
    for service in workers.values():
        command = service["command"]
        served.update(command[command.index("-Q") + 1].split(","))
    assert served == set(QUEUES) and len(workers) == len(QUEUES)
    for name, service in services.items():
        assert "healthcheck" in service, f"{name} has no health check"
        assert service.get("restart") == "unless-stopped", name


def test_api_and_workers_share_database_broker_and_storage_and_wait_for_healthy_dependencies():
    services = _compose()["services"]
    for name in ("api", "worker-reconstruct", "worker-traits"):
        service = services[name]
        environment = service["environment"]
        assert environment["DATABASE_URL"].startswith("postgresql+psycopg://") and "@postgres:" in environment[
            "DATABASE_URL"]
        assert environment["BROKER_URL"].startswith("redis://redis:")
        assert any(volume.endswith(":/data") for volume in service["volumes"])
        assert all(condition["condition"] == "service_healthy" for condition in service["depends_on"].values())
    assert "/readyz" in " ".join(services["api"]["healthcheck"]["test"])
    assert "--appendonly" in services["redis"]["command"]  # queued jobs survive a Redis restart


def test_the_image_copies_what_exists_and_does_not_run_as_root():
    dockerfile = (ROOT / "Dockerfile").read_text().splitlines()
    for line in dockerfile:
        if line.startswith("COPY "):
            *sources, _target = line.split()[1:]
            for source in sources:
                assert (ROOT / source).exists(), f"Dockerfile copies {source}, which is not in the repository"
    assert any(line.startswith("USER ") and "root" not in line for line in dockerfile)
