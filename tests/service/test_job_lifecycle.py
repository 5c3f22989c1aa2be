"""The edges of a job's life that a worker's death or stall brings: a cancel nobody is left to read, a
stalled worker whose stage another has taken over, a stage that kills every worker it lands on, the
per-stage percent across a takeover, the soft time limit, and the partial folders a killed run leaves.
The store's functions run on SQLite and on Postgres; the runner's in process."""

from __future__ import annotations

import threading
from dataclasses import replace
from datetime import datetime, timedelta, timezone

import pytest
from celery.exceptions import SoftTimeLimitExceeded

from conftest import cloud_job
from phenomvs.errors import PhenoMVSError
from phenomvs.store import jobs
from phenomvs.store.db import transaction
from phenomvs.store.models import CaptureKind, Job, JobState
from phenomvs.store.runner import Runner
from phenomvs.store.settings import ServiceSettings
from phenomvs.synth import make_twin

STALE = timedelta(seconds=jobs.STALE_AFTER_S + 1)


@pytest.fixture(scope="module")
def cloud():
    return make_twin(stage=2, seed=4, n_points=20_000).cloud


def _get(sessions, job_id: int) -> Job:
    with sessions() as session:
        return session.get(Job, job_id)


def _claim(sessions, job_id: int, worker: str, now: datetime, stage: str = "traits", **kwargs) -> jobs.Claim:
    with transaction(sessions) as session:
        return jobs.claim_stage(session, job_id, stage, worker, now, **kwargs)


# ------------------------------------------------------------------ A: a cancel whose worker is gone


def test_a_cancel_that_no_worker_will_read_ends_the_job(settings, sessions, cloud):
    dead, alive, between = (cloud_job(settings, cloud) for _ in range(3))
    now = datetime.now(timezone.utc)
    _claim(sessions, dead, "killed", now - 2 * STALE)
    _claim(sessions, alive, "busy", now)
    with transaction(sessions) as session:
        for job_id in (dead, alive, between):
            session.get(Job, job_id).cancel_requested = True  # asked for while the worker was still there
        # ``between``: the cancel came while a stage completed, the next stage's message is lost.
    with sessions() as session:
        assert jobs.orphaned_jobs(session, {"traits"}, now + timedelta(days=1)) == []  # nothing to re-send...
    with transaction(sessions) as session:
        assert jobs.end_abandoned_cancels(session, now) == [dead, between]  # ...so the sweep ends them
    for job_id in (dead, between):
        job = _get(sessions, job_id)
        assert (job.state, job.worker, job.heartbeat_at) == (JobState.canceled, None, None)
        assert job.finished_at is not None and job.log[-1]["message"].startswith("canceled")
    job = _get(sessions, alive)
    assert job.state == JobState.running and job.worker == "busy"  # its worker reads the flag itself
    with transaction(sessions) as session:
        assert jobs.end_abandoned_cancels(session, now) == []  # once only


def test_cancel_ends_at_once_a_running_job_whose_heartbeat_is_stale(settings, sessions, cloud):
    stale, live = cloud_job(settings, cloud), cloud_job(settings, cloud)
    now = datetime.now(timezone.utc)
    _claim(sessions, stale, "killed", now - 2 * STALE)
    _claim(sessions, live, "busy", now)
    with transaction(sessions) as session:
        jobs.request_cancel(session, session.get(Job, stale), by=None, now=now)
        jobs.request_cancel(session, session.get(Job, live), by=None, now=now)
    job = _get(sessions, stale)
    assert job.state == JobState.canceled and job.cancel_requested and job.log[-1]["previous"] == "killed"
    job = _get(sessions, live)
    assert job.state == JobState.running and job.cancel_requested and job.log[-1]["message"] == "cancel requested"


def test_the_worker_sweep_ends_abandoned_cancels(settings, sessions, cloud):
    job_id = cloud_job(settings, cloud)
    _claim(sessions, job_id, "killed", datetime.now(timezone.utc) - 2 * STALE)
    with transaction(sessions) as session:
        session.get(Job, job_id).cancel_requested = True
    assert Runner(settings, worker="sweeper").end_abandoned_cancels() == [job_id]
    assert _get(sessions, job_id).state == JobState.canceled


# ------------------------------------------------------------------ B: a stalled worker that lost its stage


def test_a_worker_that_lost_its_stage_cancels_fails_and_releases_nothing(settings, sessions, cloud):
    job_id = cloud_job(settings, cloud)
    now = datetime.now(timezone.utc)
    assert _claim(sessions, job_id, "A", now) is jobs.Claim.run
    assert _claim(sessions, job_id, "B", now + STALE) is jobs.Claim.run  # A went silent
    with transaction(sessions) as session:
        assert jobs.beat(session, job_id, "A", "traits", 0.5) is True  # A is told to stop...
        assert jobs.cancel_running(session, job_id, worker="A") is False  # ...which is not a cancel
        assert jobs.fail_job(session, job_id, "internal", "A's stage crashed", worker="A") is False
        assert jobs.release_for_retry(session, job_id, "traits", "A's database went away", worker="A") is False
    job = _get(sessions, job_id)
    assert (job.state, job.worker, job.error, job.cancel_requested) == (JobState.running, "B", None, False)
    with transaction(sessions) as session:
        assert jobs.beat(session, job_id, "B", "traits", 0.5) is False  # B goes on
        assert jobs.fail_job(session, job_id, "bad_input", "B's stage failed", worker="B") is True
    assert _get(sessions, job_id).state == JobState.failed


@pytest.mark.parametrize("migrated_url", ["sqlite"], indirect=True)  # the runner's side; the store is above
def test_a_runner_whose_stage_was_taken_over_leaves_the_job_to_the_new_worker(settings, sessions, monkeypatch):
    import phenomvs.store.runner as runner_module

    monkeypatch.setattr(jobs, "HEARTBEAT_S", 0.1)
    started, taken_over = threading.Event(), threading.Event()

    def slow_stage(stage, context):
        started.set()
        assert taken_over.wait(30)
        for _ in range(100):  # as a real stage: checks the flag while it works
            context.check_canceled()
            threading.Event().wait(0.05)
        raise AssertionError("the monitor never said stop")

    monkeypatch.setattr(runner_module, "run_stage", slow_stage)
    job_id = cloud_job(settings, make_twin(stage=1, seed=1, n_points=2000).cloud)
    outcome = {}
    thread = threading.Thread(target=lambda: outcome.update(run=Runner(settings, worker="A").run(job_id, "traits")))
    thread.start()
    assert started.wait(30)
    assert _claim(sessions, job_id, "B", datetime.now(timezone.utc) + STALE) is jobs.Claim.run
    taken_over.set()
    thread.join(30)
    assert outcome["run"].claim is jobs.Claim.busy
    job = _get(sessions, job_id)
    assert (job.state, job.worker, job.cancel_requested) == (JobState.running, "B", False)
    assert not any(entry["message"] == "canceled" for entry in job.log)


# ------------------------------------------------------------------ C: a stage that kills its workers


def test_a_stage_that_stops_its_worker_max_times_fails_the_job_with_a_hint(settings, sessions, cloud):
    job_id = cloud_job(settings, cloud)
    now = datetime.now(timezone.utc)
    assert _claim(sessions, job_id, "w1", now, max_stage_kills=3) is jobs.Claim.run
    assert _claim(sessions, job_id, "w2", now + STALE, max_stage_kills=3) is jobs.Claim.run  # 1st kill
    assert _claim(sessions, job_id, "w3", now + 2 * STALE, max_stage_kills=3) is jobs.Claim.run  # 2nd
    assert _get(sessions, job_id).state == JobState.running
    assert _claim(sessions, job_id, "w4", now + 3 * STALE, max_stage_kills=3) is jobs.Claim.finished  # 3rd
    job = _get(sessions, job_id)
    assert job.state == JobState.failed and job.attempts == 3 and job.worker is None
    assert job.error["code"] == "stage_killed_worker" and job.error["stage"] == "traits"
    assert "stopped its worker 3 times: time limit or memory" in job.error["message"]
    assert "PHENOMVS_JOB_TIME_LIMIT_S" in job.error["hint"] and "rerun" in job.error["hint"]
    # A restart gives the stage its full number of tries again.
    with transaction(sessions) as session:
        jobs.requeue(session.get(Job, job_id), 0, "restarted", by=None)
    assert _claim(sessions, job_id, "w5", now + 4 * STALE, max_stage_kills=3) is jobs.Claim.run
    assert _claim(sessions, job_id, "w6", now + 5 * STALE, max_stage_kills=3) is jobs.Claim.run
    assert _get(sessions, job_id).log[-2]["stopped_workers"] == 1


def test_transient_retries_are_no_kills(settings, sessions, cloud):
    job_id = cloud_job(settings, cloud)
    now = datetime.now(timezone.utc)
    for attempt in range(4):
        assert _claim(sessions, job_id, f"w{attempt}", now + attempt * STALE, max_stage_kills=2) is jobs.Claim.run
        with transaction(sessions) as session:
            assert jobs.release_for_retry(session, job_id, "traits", "database away", worker=f"w{attempt}")
    assert _get(sessions, job_id).state == JobState.queued


def test_the_kill_cap_comes_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("PHENOMVS_STATE_DIR", str(tmp_path))
    assert ServiceSettings.from_env().max_stage_kills == jobs.MAX_STAGE_KILLS == 3
    monkeypatch.setenv("PHENOMVS_MAX_STAGE_KILLS", "5")
    assert ServiceSettings.from_env().max_stage_kills == 5
    monkeypatch.setenv("PHENOMVS_MAX_STAGE_KILLS", "0")
    with pytest.raises(ValueError, match="PHENOMVS_MAX_STAGE_KILLS must be 1 or more"):
        ServiceSettings.from_env()


@pytest.mark.parametrize("migrated_url", ["sqlite"], indirect=True)
def test_the_runner_applies_the_kill_cap_of_its_settings(settings, sessions, cloud):
    job_id = cloud_job(settings, cloud)
    _claim(sessions, job_id, "killed", datetime.now(timezone.utc) - 2 * STALE)
    outcome = Runner(replace(settings, max_stage_kills=1), worker="next").run(job_id, "traits")
    assert outcome.claim is jobs.Claim.finished
    assert _get(sessions, job_id).error["code"] == "stage_killed_worker"


# ------------------------------------------------------------------ E: percent across a takeover


def test_the_stage_percent_does_not_go_back_when_a_new_worker_takes_over(settings, sessions, cloud):
    job_id = cloud_job(settings, cloud)
    now = datetime.now(timezone.utc)
    _claim(sessions, job_id, "w1", now)
    with transaction(sessions) as session:
        jobs.beat(session, job_id, "w1", "traits", 0.6)
    assert _claim(sessions, job_id, "w2", now + STALE) is jobs.Claim.run
    assert _get(sessions, job_id).stage_progress["traits"] == 60.0
    with transaction(sessions) as session:
        jobs.beat(session, job_id, "w2", "traits", 0.1)  # the new worker starts from the beginning
    job = _get(sessions, job_id)
    assert job.stage_progress["traits"] == 60.0 and job.progress == 60.0


# ------------------------------------------------------------------ F, G: time limit and partial folders


@pytest.mark.parametrize("migrated_url", ["sqlite"], indirect=True)
def test_the_soft_time_limit_fails_the_job_with_its_own_error(settings, sessions, cloud, monkeypatch):
    import phenomvs.store.runner as runner_module

    def too_long(stage, context):
        context.output.mkdir(parents=True)
        (context.output / "half.ply").write_bytes(b"x")
        raise SoftTimeLimitExceeded()

    monkeypatch.setattr(runner_module, "run_stage", too_long)
    job_id = cloud_job(settings, cloud)
    runner = Runner(replace(settings, job_time_limit_s=600), worker="w")
    assert runner.run(job_id, "traits").claim is jobs.Claim.finished
    job = _get(sessions, job_id)
    assert job.state == JobState.failed and job.error["code"] == "time_limit"
    assert job.error["message"] == "the traits stage ran past its time limit (540 s)"
    assert "PHENOMVS_JOB_TIME_LIMIT_S" in job.error["hint"] and "600 s" in job.error["hint"]
    assert "report it" not in job.error["hint"]
    assert not list(runner.storage.root.rglob(".traits.partial-*"))


@pytest.mark.parametrize("migrated_url", ["sqlite"], indirect=True)
def test_a_new_run_of_a_stage_removes_the_partial_folders_of_killed_runs(settings, sessions, cloud, monkeypatch):
    import phenomvs.store.runner as runner_module

    seen = {}

    def look(stage, context):
        seen["partials"] = sorted(p.name for p in context.workdir.glob(".*.partial-*"))
        raise PhenoMVSError("no plant in this cloud")

    monkeypatch.setattr(runner_module, "run_stage", look)
    job_id = cloud_job(settings, cloud)
    job = _get(sessions, job_id)
    workdir = settings.storage_dir / f"projects/{job.project_id}/jobs/{job_id}"
    for name in (".traits.partial-dead0001", ".traits.partial-dead0002", ".fruit.partial-other"):
        (workdir / name / "depth").mkdir(parents=True)
        (workdir / name / "depth" / "0001.npy").write_bytes(b"\0" * 1024)
    Runner(settings, worker="w").run(job_id, "traits")
    assert seen["partials"] == [".fruit.partial-other"]  # gone before the stage ran; other stages' kept
    assert sorted(p.name for p in workdir.glob(".*.partial-*")) == [".fruit.partial-other"]
    assert _get(sessions, job_id).error["code"] == "bad_input"


# ------------------------------------------------------------------ the capture's kind reaches the stage


@pytest.mark.parametrize("migrated_url", ["sqlite"], indirect=True)
def test_a_stage_is_told_the_kind_of_its_capture(settings, sessions, cloud, monkeypatch):
    """A fruit's photo groups are its poses, reconstructed apart: the stage must know the capture is a fruit."""
    import phenomvs.store.runner as runner_module
    from phenomvs.pipeline.jobs import StageOutput

    seen = {}

    def run_stage(name, context):
        seen[name] = context.kind
        return StageOutput()

    monkeypatch.setattr(runner_module, "run_stage", run_stage)
    plant = cloud_job(settings, cloud)
    fruit = cloud_job(settings, cloud, stages=("fruit",), kind=CaptureKind.fruit)
    Runner(settings, worker="w").run(plant, "traits")
    Runner(settings, worker="w").run(fruit, "fruit")
    assert seen == {"traits": "plant", "fruit": "fruit"}
