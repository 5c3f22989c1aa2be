import sys
from pathlib import Path

# Test helpers (tests/scenes.py) import as top-level modules.
sys.path.insert(0, str(Path(__file__).parent))

import pytest  # noqa: E402 - after the path set-up above


@pytest.fixture(scope="session")
def rig_twin(tmp_path_factory):
    """The digital twin photographed by the 15-camera cabinet rig at test size (240 x 320 px, lens distortion):
    ``(twin, capture)``, rendered once a session for the rig tests of the core and of the service."""
    from phenomvs.synth import make_twin
    from phenomvs.synth.rig_capture import cabinet_rig, render_rig_capture

    twin = make_twin(4, seed=3, n_points=5_000)
    rig = cabinet_rig(float(twin.mesh.vertices[:, 2].max()), width=240, height=320, kappa=-0.02,
                      fov_vertical_deg=56.0)
    return twin, render_rig_capture(twin, tmp_path_factory.mktemp("rig_twin"), rig)


@pytest.fixture(scope="session")
def ring_twin(tmp_path_factory):
    """The stage-4 twin photographed in two rings (30 photos at 640 px): ``(twin, capture)``, rendered once
    a session for the reconstruction tests of the core and of the service (the capture folder is read only:
    each test writes its outputs elsewhere). Its markers are 80 mm (``cameras.json``'s spec says so): at
    640 px the sheet's 40 mm ones are ~15 px wide, too small to find reliably."""
    pytest.importorskip("phenomvs.synth.photos")
    from phenomvs.synth import make_twin
    from phenomvs.synth.photos import CaptureSpec, render_capture

    twin = make_twin(4, 1, n_points=20_000)
    capture = tmp_path_factory.mktemp("ring_twin") / "capture"
    render_capture(twin, capture, CaptureSpec(n_photos=30, width=640, ring_count=2, marker_size=0.08))
    return twin, capture


# Under pytest-xdist (``-n 2 --dist loadfile``, see pyproject.toml) each worker takes a whole test module at a
# time, the next one in collection order, so the modules that cost a minute or more go first: left to the end,
# one of them keeps one worker busy while the other has nothing left to do. Longest first, from --durations of a
# whole run (their fixtures and tests together, on the 2-core machine).
RUN_FIRST = (
    "tests/service/test_e2e_http.py",
    "tests/test_reconstruct_twin.py",
    "tests/test_fruit_photos.py",
    "tests/test_organs.py",
    "tests/test_fruit.py",
    "tests/reliability/test_faults.py",
    "tests/test_accuracy.py",
    "tests/test_cli.py",
    "tests/reliability/test_fuzz.py",
    "tests/service/test_worker.py",
    "tests/test_reconstruct_realdata.py",
    "tests/reliability/test_load.py",
)


def pytest_collection_modifyitems(config, items):
    if not hasattr(config, "workerinput"):  # not an xdist worker: collection order as it is
        return
    rank = {module: index for index, module in enumerate(RUN_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::")[0], len(RUN_FIRST)))  # stable: the rest as collected
