"""``import dsph_post`` and ``dsph-post --help`` load no heavy module (issue 11 item 2).

Each check is a fresh interpreter (modules a test run has imported would hide a regression).
Times are not asserted (a shared machine's load moves them); benchmarks/bench_import.py
measures them.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("numpy", "scipy", "pandas", "vtkmodules", "vtk", "matplotlib", "pywt", "tqdm")


def _imported_after(code: str) -> set[str]:
    probe = f"{code}\nimport sys\nprint(' '.join(sorted({{m.split('.')[0] for m in sys.modules}})))"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-c", probe], env=env, cwd=ROOT, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    return set(out.stdout.split()) & set(HEAVY)


@pytest.mark.parametrize(
    "code",
    [
        "import dsph_post",
        "import dsph_post as dp\ndp.__version__, dp.InputError, dp.SettingsError",
        "from dsph_post.cli import main\nmain(['--help'], standalone_mode=False)",
        "from dsph_post.cli import main\nmain(['plot', '--help'], standalone_mode=False)",
    ],
)
def test_no_heavy_module_is_imported(code: str):
    assert _imported_after(code) == set()


def test_a_public_name_loads_its_module_on_first_use():
    # the lazy names resolve (a typo in the table would only show here)
    import dsph_post as dp

    for name in dp.__all__:
        assert getattr(dp, name) is not None, name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        dp.nope  # noqa: B018
    # numpy arrives with the API, not before
    assert "numpy" in _imported_after("import dsph_post as dp\ndp.open_run")
