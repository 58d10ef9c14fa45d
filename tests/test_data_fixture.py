"""The real-data fixture fails in CI and skips elsewhere when the data directory is missing."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

CONFTEST = Path(__file__).with_name("conftest.py").read_text()
USES_DATA = "def test_needs_data(dsph_data):\n    assert dsph_data.is_dir()\n"


def _run(pytester, monkeypatch, ci: str | None):
    pytester.makeconftest(CONFTEST)
    pytester.makepyfile(test_uses=USES_DATA)
    monkeypatch.setenv("DSPH_DATA", str(pytester.path / "no-such-dir"))
    if ci is None:
        monkeypatch.delenv("CI", raising=False)
    else:
        monkeypatch.setenv("CI", ci)
    return pytester.runpytest_subprocess("-q")


@pytest.mark.slow
def test_missing_data_fails_in_ci(pytester, monkeypatch):
    result = _run(pytester, monkeypatch, "true")
    result.assert_outcomes(failed=0, errors=1)  # a fixture failure is reported as an error
    result.stdout.fnmatch_lines(["*real DualSPHysics data not found*"])


@pytest.mark.slow
def test_missing_data_skips_on_a_developer_machine(pytester, monkeypatch):
    result = _run(pytester, monkeypatch, None)
    result.assert_outcomes(skipped=1)
