"""The size cap of a machine's download cache (``phenomvs.store.cache.prune``), on a plain folder."""

from __future__ import annotations

import os

from phenomvs.store.cache import prune, sidecar

NOW = 1_800_000_000.0


def _file(root, name: str, size: int, used_s_ago: float):
    path = root / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x" * size)
    sidecar(path).write_text('"etag"')
    os.utime(path, (NOW - used_s_ago, NOW - used_s_ago))
    return path


def test_the_least_recently_used_files_go_first_until_the_folder_fits(tmp_path):
    oldest = _file(tmp_path, "p/1/a.jpg", 400, 9000)
    older = _file(tmp_path, "p/1/b.jpg", 400, 8000)
    recent = _file(tmp_path, "p/2/c.jpg", 400, 7000)
    pruned = prune(tmp_path, 500, now=NOW)
    assert (pruned.files, pruned.bytes, pruned.remaining) == (2, 800, 400)
    assert not oldest.exists() and not older.exists() and recent.exists()
    assert not sidecar(oldest).exists() and sidecar(recent).exists()  # the ETag goes with its file
    assert prune(tmp_path, 500, now=NOW).files == 0  # under the cap: nothing more


def test_files_in_use_stay_even_past_the_cap(tmp_path):
    just_fetched = _file(tmp_path, "a.jpg", 1000, 4000)
    being_read = _file(tmp_path, "b.jpg", 1000, 60)  # used a minute ago: a job may be about to open it
    idle = _file(tmp_path, "c.jpg", 1000, 3600)
    pruned = prune(tmp_path, 500, keep=just_fetched, now=NOW)
    assert (pruned.files, pruned.bytes) == (1, 1000)
    assert just_fetched.exists() and being_read.exists() and not idle.exists()


def test_an_empty_or_missing_folder_is_nothing_to_prune(tmp_path):
    assert prune(tmp_path / "none", 0, now=NOW).files == 0
    assert prune(tmp_path, 0, now=NOW).files == 0
