"""In-process API timings (FastAPI TestClient, one client): job status polls and a project's time series.

Usage: .venv/bin/python bench/bench_api.py [DATABASE_URL] [--plants N]   (default: a temporary SQLite file,
1,000 plants). The database is migrated and filled with PLANTS × 17 traits × 20 dates observations first
(340,000 at 1,000 plants: the project size of issue 8's target). This measures the route's own cost (no
network, no concurrency); the loaded, over-HTTP figures come from tests/reliability/test_load.py.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

from fastapi.testclient import TestClient
from sqlalchemy import text

from phenomvs.store import auth, migrate
from phenomvs.store.db import make_engine, session_factory, transaction
from phenomvs.store.models import Capture, CaptureSource, Job, JobState, Membership, Observation, Plant, Project, Role
from phenomvs.store.settings import ServiceSettings
from phenomvs_api.app import create_app

TRAITS, DATES = 17, 20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("database_url", nargs="?", help="default: a temporary SQLite file")
    parser.add_argument("--plants", type=int, default=1000)
    args = parser.parse_args()
    plants = args.plants
    tmp = Path(tempfile.mkdtemp())
    url = args.database_url or f"sqlite:///{tmp / 'bench.db'}"
    seeding = time.perf_counter()
    migrate.upgrade(url)
    sessions = session_factory(make_engine(url))
    start = datetime(2026, 3, 1, 9, tzinfo=timezone.utc)
    with transaction(sessions) as db:
        user = auth.create_user(db, f"bench-{time.time_ns()}")
        key = auth.create_key(db, user).secret
        project = Project(name=f"bench-{time.time_ns()}")
        db.add(project)
        db.flush()
        db.add(Membership(user_id=user.id, project_id=project.id, role=Role.viewer))
        rows, job_id, first_plant = [], None, None
        for p in range(plants):
            plant = Plant(project_id=project.id, code=f"{p // 10}-{p % 10}")
            db.add(plant)
            db.flush()
            first_plant = first_plant or plant.id
            captures = [Capture(project_id=project.id, plant_id=plant.id, source=CaptureSource.cloud,
                                captured_at=start + timedelta(days=7 * d)) for d in range(DATES)]
            db.add_all(captures)
            db.flush()
            for d, capture in enumerate(captures):
                rows += [dict(project_id=project.id, plant_id=plant.id, capture_id=capture.id,
                              captured_at=capture.captured_at, trait=f"trait_{t:02d}", element=0,
                              value=0.01 * t + 0.001 * d, unit="m") for t in range(TRAITS)]
            if job_id is None:
                job = Job(project_id=project.id, capture_id=capture.id, stages=["traits"], state=JobState.queued,
                          queue="traits")
                db.add(job)
                db.flush()
                job_id = job.id
        db.execute(Observation.__table__.insert(), rows)
        project_id = project.id
    if url.startswith("postgresql"):  # as autovacuum would soon after a bulk load: plans from real statistics
        with transaction(sessions) as db:
            db.execute(text("ANALYZE"))
    print(f"seeded {plants} plants × {TRAITS} traits × {DATES} dates = {len(rows)} observations "
          f"in {time.perf_counter() - seeding:.0f} s")
    settings = ServiceSettings(state_dir=tmp, database_url=url, broker_url=f"sqla+sqlite:///{tmp}/b.db",
                               storage_dir=tmp / "storage")
    headers = {"Authorization": f"Bearer {key}"}
    with TestClient(create_app(settings)) as client:
        for name, path, n in (("job status", f"/api/v1/projects/{project_id}/jobs/{job_id}", 300),
                              ("plant series (1 trait)", f"/api/v1/projects/{project_id}/plants/{first_plant}/series"
                                                         f"?trait=trait_03", 100),
                              (f"project series, 1 trait ({plants * DATES} values, JSON)",
                               f"/api/v1/projects/{project_id}/series?trait=trait_03", 20),
                              (f"project series, all ({plants * TRAITS * DATES} values, JSON)",
                               f"/api/v1/projects/{project_id}/series", 3),
                              ("project series, all (CSV)", f"/api/v1/projects/{project_id}/series?format=csv", 3)):
            client.get(path, headers=headers)
            times = []
            for _ in range(n):
                t0 = time.perf_counter()
                response = client.get(path, headers=headers)
                times.append(1000 * (time.perf_counter() - t0))
                assert response.status_code == 200, response.text
            times.sort()
            p99 = times[min(len(times) - 1, int(0.99 * len(times)))]
            print(f"{name:45s} n={n:4d} p50 {statistics.median(times):8.1f} ms  p99 {p99:8.1f} ms")
    print(f"database: {url.split('://')[0]}")


if __name__ == "__main__":
    main()
