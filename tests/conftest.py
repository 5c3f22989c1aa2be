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
