"""Settings read from the environment, with embedded defaults."""

from __future__ import annotations

import os
from pathlib import Path

#: Repository root (``shared/phenomvs/settings.py`` -> three levels up).
REPO_ROOT = Path(__file__).resolve().parents[2]


def data_dir() -> Path:
    """Folder of the reference data sets (each with its ``SOURCE.md``).

    ``PHENOMVS_DATA_DIR`` overrides the default, ``../shared/data`` beside the
    checkout. The folder may be absent (a user's clone has none).
    """
    env = os.environ.get("PHENOMVS_DATA_DIR")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "data"
