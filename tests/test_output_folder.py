"""One output folder = one consistent result; interrupted batches keep what they finished."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from dsph_post.batch import summary_columns
from dsph_post.cli import EXIT_BAD_INPUT, EXIT_SIGINT, EXIT_SIGTERM, main
from dsph_post.errors import InputError
from dsph_post.stages import plan

ROOT = Path(__file__).resolve().parents[1]
CASE = "CaseOpenFtMove"


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def digests(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def pvd_files(out: Path) -> list[str]:
    return re.findall(r'file="([^"]*)"', (out / f"{CASE}.pvd").read_text())


def vtp_files(out: Path) -> list[str]:
    return sorted(f"vtp/{p.name}" for p in (out / "vtp").iterdir())


def manifest_done(out: Path) -> list[int]:
    parts = json.loads((out / "manifest.json").read_text())["parts"]
    return [p["part"] for p in parts if p["status"] == "done"]


def saved_so_far(out: Path) -> list[int]:
    """The parts a running batch has saved: the manifest's, and the records since."""
    from dsph_post.batch.records import parts_saved

    return parts_saved(out)


def assert_consistent(out: Path, parts: list[int]) -> None:
    """The .pvd, summary.csv, manifest and vtp/ all describe exactly ``parts``."""
    names = [f"vtp/{CASE}_{k:04d}.vtp" for k in parts]
    assert pvd_files(out) == names
    assert vtp_files(out) == names
    assert manifest_done(out) == parts
    assert list(pd.read_csv(out / "summary.csv")["part"]) == parts


@pytest.fixture()
def run4(run2d: Path, tmp_path: Path) -> Path:
    """The real 2D run's case XML and parts 0-3 (bi4)."""
    dst = tmp_path / f"{CASE}_out"
    (dst / "data").mkdir(parents=True)
    shutil.copy(run2d / f"{CASE}.xml", dst)
    shutil.copy(run2d / "Run.out", dst)
    for k in range(4):
        shutil.copy(run2d / "data" / f"Part_{k:04d}.bi4", dst / "data")
    return dst


@pytest.fixture()
def q05(tmp_path: Path) -> Path:
    path = tmp_path / "q05.toml"
    path.write_text("[discontinuities]\nq = 0.05\n")
    return path


def test_same_settings_and_fewer_parts_keep_every_part(run4: Path, tmp_path: Path):
    out = tmp_path / "out"
    assert invoke("run", run4, "-o", out).exit_code == 0
    res = invoke("run", run4, "-o", out, "--parts", "0-1")
    assert res.exit_code == 0, res.output
    assert "0 part(s) processed, 2 unchanged" in res.output
    assert_consistent(out, [0, 1, 2, 3])
    # a .vtp deleted by hand: its part leaves the series instead of pointing at nothing
    (out / "vtp" / f"{CASE}_0003.vtp").unlink()
    assert invoke("run", run4, "-o", out, "--parts", "0").exit_code == 0
    assert_consistent(out, [0, 1, 2])


def test_other_settings_are_refused_and_change_nothing(run4: Path, tmp_path: Path, q05: Path):
    out = tmp_path / "out"
    assert invoke("run", run4, "-o", out).exit_code == 0
    before = digests(out)
    res = invoke("run", run4, "-o", out, "--settings", q05, "--parts", "0-1")
    assert res.exit_code == EXIT_BAD_INPUT, res.output
    assert "discontinuities.q 0.025 -> 0.05" in res.output
    assert "--force" in res.output and "new -o folder" in res.output
    res = invoke("run", run4, "-o", out, "--stages", "neighbours")
    assert res.exit_code == EXIT_BAD_INPUT, res.output
    every = "+".join(s.name for s in plan(None))
    assert f"stages {every} -> neighbours. Give --force" in res.output
    assert digests(out) == before, "a refused run must not touch the folder"


def test_force_leaves_only_the_new_results(run4: Path, tmp_path: Path, q05: Path):
    out = tmp_path / "out"
    assert invoke("run", run4, "-o", out).exit_code == 0
    res = invoke("run", run4, "-o", out, "--settings", q05, "--parts", "0-1", "--force")
    assert res.exit_code == 0, res.output
    assert_consistent(out, [0, 1])
    assert not list((out / "parts").glob(f"{CASE}_0002*")), "no table of the old settings"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["settings"]["discontinuities"]["q"] == 0.05


def test_a_folder_of_outputs_without_manifest_is_refused(run4: Path, tmp_path: Path):
    out = tmp_path / "out"
    assert invoke("run", run4, "-o", out, "--parts", "0-1").exit_code == 0
    (out / "manifest.json").unlink()
    res = invoke("run", run4, "-o", out, "--parts", "2")
    assert res.exit_code == EXIT_BAD_INPUT and "no manifest.json" in res.output
    assert invoke("run", run4, "-o", out, "--parts", "2", "--force").exit_code == 0
    assert_consistent(out, [2])
    # a folder with unrelated files only is fine, and they are left alone
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert invoke("run", run4, "-o", other, "--parts", "3").exit_code == 0
    assert (other / "notes.txt").read_text() == "mine"


def test_a_part_that_fails_on_a_rerun_leaves_no_old_vtp(run4: Path, tmp_path: Path):
    out = tmp_path / "out"
    assert invoke("run", run4, "-o", out).exit_code == 0
    part = run4 / "data" / "Part_0002.bi4"
    part.write_bytes(part.read_bytes()[:5000])
    res = invoke("run", run4, "-o", out)
    assert res.exit_code == 1, res.output
    assert pvd_files(out) == vtp_files(out) == [f"vtp/{CASE}_{k:04d}.vtp" for k in (0, 1, 3)]
    summary = pd.read_csv(out / "summary.csv")
    assert summary.set_index("part").loc[2, "status"] == "failed"


def test_summary_has_the_same_columns_on_every_run(run4: Path, tmp_path: Path):
    full, few = tmp_path / "full", tmp_path / "few"
    assert invoke("run", run4, "-o", full, "--parts", "0").exit_code == 0
    assert invoke("run", run4, "-o", few, "--parts", "0", "--stages", "neighbours").exit_code == 0
    a, b = pd.read_csv(full / "summary.csv"), pd.read_csv(few / "summary.csv")
    assert list(a.columns) == list(b.columns) == summary_columns()
    assert b["n_disc"].isna().all() and a["n_disc"].notna().all()
    assert "seconds_discontinuities" in a.columns and a["status"].tolist() == ["done"]
    doc = (ROOT / "docs" / "outputs.md").read_text()
    for column in summary_columns():  # every column is documented
        assert f"`{column}`" in doc, column


# --------------------------------------------------------------------------------------
# SIGINT / SIGTERM
# --------------------------------------------------------------------------------------

CLI = "from dsph_post.cli import main; main()"


def start(args: list, env_path: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-c", CLI, *[str(a) for a in args]],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=env_path,
    )


def wait_for_a_done_part(proc: subprocess.Popen, out: Path, timeout: float = 120) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, "the batch ended before it could be interrupted"
        try:
            if saved_so_far(out):
                return
        except (OSError, ValueError, KeyError, InputError):
            pass  # not written yet
        time.sleep(0.05)
    proc.kill()
    pytest.fail("no part finished in time")


@pytest.fixture()
def run12(run2d: Path, tmp_path: Path) -> Path:
    """Parts 0-11 of the real 2D run: a batch of a few seconds, so a signal lands mid-run."""
    dst = tmp_path / f"{CASE}_out"
    (dst / "data").mkdir(parents=True)
    shutil.copy(run2d / f"{CASE}.xml", dst)
    for k in range(N_SLOW):
        shutil.copy(run2d / "data" / f"Part_{k:04d}.bi4", dst / "data")
    return dst


N_SLOW = 12


def slow_settings(monkeypatch) -> list[str]:
    """Slow parts for this test (the extra CLI arguments: none): each takes 0.5 s more.

    The runner's test-only delay (``dsph_post.batch.part.TEST_DELAY_ENV``, an environment
    variable that the batches this test starts inherit, in process or not; not a setting),
    against about 0.03 s a part of the real 2D run for the compiled stages: a batch of these
    parts lasts long enough for a signal or a second batch to land while it runs (with the
    compiled stages alone the whole batch could end first).
    """
    from dsph_post.batch.part import TEST_DELAY_ENV

    monkeypatch.setenv(TEST_DELAY_ENV, "0.5")
    return []


@pytest.mark.parametrize(
    ("signum", "code", "jobs"), [(signal.SIGINT, EXIT_SIGINT, 1), (signal.SIGTERM, EXIT_SIGTERM, 2)]
)
@pytest.mark.slow
def test_an_interrupted_batch_saves_what_it_finished(
    run12: Path, tmp_path: Path, signum, code, jobs, monkeypatch
):
    out = tmp_path / "out"
    args = ["run", run12, "-o", out, "-j", jobs, *slow_settings(monkeypatch)]
    proc = start(args, tmp_path)
    wait_for_a_done_part(proc, out)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    saved = manifest_done(out)
    assert 1 <= len(saved) < N_SLOW, "the signal landed after the last part"
    name = "SIGINT" if signum == signal.SIGINT else "SIGTERM"
    msg = f"interrupted ({name}): {len(saved)} of {N_SLOW} parts saved; the same command resumes"
    assert msg in err
    assert "Traceback" not in err
    assert_consistent(out, saved)
    assert not list(out.rglob("*.tmp"))
    if signum != signal.SIGINT:
        return
    # The same command finishes the batch, with the outputs of an uninterrupted run.
    again = start(args, tmp_path)
    _, err = again.communicate(timeout=300)
    assert again.returncode == 0, err
    assert f"{N_SLOW - len(saved)} part(s) processed, {len(saved)} unchanged" in err + _
    whole = tmp_path / "whole"
    assert invoke("run", run12, "-o", whole, *slow_settings(monkeypatch)).exit_code == 0
    assert_consistent(out, list(range(N_SLOW)))
    assert (out / f"{CASE}.pvd").read_bytes() == (whole / f"{CASE}.pvd").read_bytes()
    for rel in vtp_files(whole):
        assert (out / rel).read_bytes() == (whole / rel).read_bytes(), rel
    a, b = pd.read_csv(out / "summary.csv"), pd.read_csv(whole / "summary.csv")
    same = [c for c in a.columns if not c.startswith("seconds_")]
    pd.testing.assert_frame_equal(a[same], b[same])
