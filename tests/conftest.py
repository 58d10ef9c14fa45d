"""Shared fixtures: the real DualSPHysics data directory.

The directory is ``$DSPH_DATA`` or ``../shared/dualsphysics`` beside the project. A test that
needs it skips when it is missing on a developer's machine, and FAILS in CI (``CI=true``),
so a missing data set never passes silently.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "dualsphysics"


def data_dir() -> Path:
    return Path(os.environ.get("DSPH_DATA", DEFAULT_DATA))


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


@pytest.fixture(scope="session")
def dsph_data() -> Path:
    """The real-data directory; fails in CI, skips elsewhere, when it is missing."""
    path = data_dir()
    if not (path / "README.md").is_file():
        msg = f"real DualSPHysics data not found at {path} (set DSPH_DATA)"
        if _in_ci():
            pytest.fail(msg)
        pytest.skip(msg)
    return path


@pytest.fixture(scope="session")
def run2d(dsph_data: Path) -> Path:
    """The 2D run directory with bi4 and PartVTK parts."""
    return dsph_data / "v5.0-CaseOpenFtMove_out"


@pytest.fixture(scope="session")
def allvars(dsph_data: Path) -> Path:
    """Part 50 as bi4 and PartVTK output with every variable."""
    return dsph_data / "v5.0-partvtk-allvars"


@pytest.fixture(scope="session")
def run3d(dsph_data: Path) -> Path:
    """The 3D case (floating bodies, no fluid)."""
    return dsph_data / "v5.0-CasePendulum_out-3d"


@pytest.fixture(scope="session", autouse=True)
def warm_kernels(tmp_path_factory) -> None:
    """Load the compiled kernels once, before the first test (a session's set-up).

    numba compiles a kernel on its first call (minutes in a fresh checkout), then loads it
    from its cache (seconds): run here, over every stage of a small synthetic part, that
    cost is this fixture's, not the first test's that happens to call the kernel (so
    ``--durations`` and the ``slow`` marks measure the tests themselves).
    """
    from dsph_post.batch import process_part
    from dsph_post.io.discover import discover
    from dsph_post.settings import Settings
    from dsph_post.stages import plan
    from dsph_post.synth.rundir import write_run
    from dsph_post.synth.scenes import SCENES

    scene = SCENES["sloshing"](dp=0.02, parts=2)
    run = discover(write_run(scene, tmp_path_factory.mktemp("warm") / "run", formats=("bi4",)))
    process_part(run, run.parts[0], Settings(), plan(None))
