"""The batch: discovery, stage planning, outputs, manifest skip/resume, failures."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dsph_post.batch import run_pipeline
from dsph_post.errors import InputError, SettingsError
from dsph_post.io.discover import discover
from dsph_post.io.vtp import read_vtp
from dsph_post.settings import Settings, load_settings
from dsph_post.stages import plan

DISC_ARRAYS = [
    "seq_len",
    "disc_count",
    "disc_first",
    "disc_sigma",
    "disc_threshold",
    "disc_status",
    "disc_pvalue",
    "disc_step",
    "disc_spikes",
]


@pytest.fixture()
def small_run(run2d: Path, tmp_path: Path) -> Path:
    """A copy of the real 2D run with parts 0-3 only (bi4 and PartVTK)."""
    dst = tmp_path / "CaseOpenFtMove_out"
    (dst / "data").mkdir(parents=True)
    (dst / "particles").mkdir()
    for name in ("CaseOpenFtMove.xml", "Run.out", "Run.csv"):
        shutil.copy(run2d / name, dst / name)
    shutil.copy(run2d / "data" / "Part_Head.ibi4", dst / "data")
    for k in range(4):
        shutil.copy(run2d / "data" / f"Part_{k:04d}.bi4", dst / "data")
        shutil.copy(run2d / "particles" / f"PartFluid_{k:04d}.vtk", dst / "particles")
    return dst


def _digests(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_plan_runs_only_what_is_needed():
    assert [s.name for s in plan(["neighbours"])] == ["neighbours"]
    assert [s.name for s in plan(["disc_count"])] == ["neighbours", "sequences", "discontinuities"]
    assert [s.name for s in plan(["sequences", "neighbours"])] == ["neighbours", "sequences"]
    with pytest.raises(SettingsError, match="unknown stage or array 'vorticty'"):
        plan(["vorticty"])


def test_discovery_of_the_real_run(run2d: Path):
    run = discover(run2d)
    assert run.fmt == "bi4"
    assert [p.number for p in run.parts] == list(range(21))
    assert run.parts[0].time == 0.0
    # bi4 times agree with Run.out's part table to its 6 printed decimals
    assert run.parts[3].time == pytest.approx(0.030065, abs=1e-6)
    assert all(p.secondary for p in run.parts), "PartVTK files are secondary to bi4"
    assert run.constants.periodic, "the case is periodic in x"
    vtk_only = discover(run2d / "particles")
    assert vtk_only.fmt == "partvtk"
    assert vtk_only.parts[3].time == pytest.approx(0.030065, abs=1e-9)  # from Run.out
    assert vtk_only.constants is not None  # case XML found in the parent


def test_part_selection(run2d: Path):
    run = discover(run2d)
    assert [p.number for p in run.select("3")] == [3]
    assert [p.number for p in run.select("2-4,9")] == [2, 3, 4, 9]
    assert [p.number for p in run.select("19-")] == [19, 20]
    with pytest.raises(InputError, match="no part matches"):
        run.select("50-60")
    with pytest.raises(InputError, match="cannot read"):
        run.select("a-b")


def test_outputs_match_the_contract(small_run: Path, tmp_path: Path):
    before = _digests(small_run)
    out = tmp_path / "out"
    result = run_pipeline(small_run, out)
    assert result.counts() == {"done": 4, "skipped": 0, "failed": 0}
    assert _digests(small_run) == before, "inputs must never be modified"

    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["arrays"]["discontinuities"] == DISC_ARRAYS
    assert manifest["dim"] == 2
    run = discover(small_run)
    pvd = ET.parse(out / "CaseOpenFtMove.pvd").getroot()
    sets = pvd.findall("./Collection/DataSet")
    assert [float(s.get("timestep")) for s in sets] == [p.time for p in run.parts]

    summary = pd.read_csv(out / "summary.csv")
    assert list(summary["part"]) == [0, 1, 2, 3]
    for ds, (_, row) in zip(sets, summary.iterrows(), strict=True):
        points, arrays, fields = read_vtp(out / ds.get("file"))
        n = points.shape[0]
        assert n == row["n_particles"] == 7701
        for name in DISC_ARRAYS + ["Idp", "Vel", "Rhop", "Press", "Mass", "Type"]:
            assert arrays[name].shape[0] == n, name
        assert fields["TimeValue"][0] == pytest.approx(float(ds.get("timestep")))
        fluid = arrays["Type"] == 3
        assert np.all(arrays["disc_status"][~fluid] == -1)
        assert np.all(arrays["seq_len"][fluid] >= 0)
        flagged = np.count_nonzero(arrays["disc_count"] >= 1)
        assert row["n_disc"] == flagged
        assert row["pct_disc"] == pytest.approx(100.0 * flagged / fluid.sum())
        part = int(row["part"])
        table = pd.read_csv(out / "parts" / f"CaseOpenFtMove_{part:04d}_flagged.csv")
        assert len(table) == flagged
        by_idp = dict(zip(arrays["Idp"], arrays["disc_first"], strict=True))
        assert all(by_idp[i] == f for i, f in zip(table["Idp"], table["disc_first"], strict=True))
        # disc_first is the first break
        assert np.array_equal(table["disc_first"].to_numpy(), table["break_1"].to_numpy())


def test_rerun_skips_unchanged_and_recomputes_what_changed(small_run: Path, tmp_path: Path):
    out = tmp_path / "out"
    run_pipeline(small_run, out)
    vtp = out / "vtp" / "CaseOpenFtMove_0002.vtp"
    stamp = vtp.stat().st_mtime_ns
    again = run_pipeline(small_run, out)
    assert again.counts() == {"done": 0, "skipped": 4, "failed": 0}
    assert vtp.stat().st_mtime_ns == stamp
    assert len(pd.read_csv(out / "summary.csv")) == 4

    # A changed input recomputes that part and the parts whose movement reads it: the one
    # before (its next part) and the run's last part (the previous interval's time).
    part = small_run / "data" / "Part_0002.bi4"
    data = bytearray(part.read_bytes())
    data[-1] ^= 0x01  # last byte: a Rhop value's low mantissa bit
    part.write_bytes(bytes(data))
    third = run_pipeline(small_run, out)
    assert {o.part: o.status for o in third.outcomes} == {
        0: "skipped",
        1: "done",
        2: "done",
        3: "done",
    }
    # Without movement, a changed part recomputes only itself.
    data[-1] ^= 0x01
    part.write_bytes(bytes(data))
    detector = tmp_path / "detector"
    run_pipeline(small_run, detector, requests=["discontinuities"])
    data[-1] ^= 0x01
    part.write_bytes(bytes(data))
    fifth = run_pipeline(small_run, detector, requests=["discontinuities"])
    assert {o.part: o.status for o in fifth.outcomes} == {
        0: "skipped",
        1: "skipped",
        2: "done",
        3: "skipped",
    }
    # Changed settings are refused (one folder, one result); --force recomputes everything.
    settings = Settings()
    settings.discontinuities.q = 0.05
    with pytest.raises(SettingsError, match=r"discontinuities.q 0.025 -> 0.05.*--force"):
        run_pipeline(small_run, out, settings)
    fourth = run_pipeline(small_run, out, settings, force=True)
    assert fourth.counts()["done"] == 4


def test_interrupted_batch_resumes(small_run: Path, tmp_path: Path):
    out = tmp_path / "out"

    class Stop(Exception):
        pass

    def stop_after_two(outcome):
        if outcome.part == 1:
            raise Stop

    with pytest.raises(Stop):
        run_pipeline(small_run, out, on_part=stop_after_two)
    manifest = json.loads((out / "manifest.json").read_text())
    assert [p["part"] for p in manifest["parts"]] == [0, 1]
    assert not list(out.rglob("*.tmp")), "no half-written file is left"
    resumed = run_pipeline(small_run, out)
    assert {o.part: o.status for o in resumed.outcomes} == {
        0: "skipped",
        1: "skipped",
        2: "done",
        3: "done",
    }


@pytest.mark.parametrize("where", ["before the record", "between record and outcome"])
def test_an_interrupt_while_a_part_is_collected_keeps_it_once(
    small_run: Path, tmp_path: Path, monkeypatch, where: str
):
    """--jobs: a signal as a finished part's record comes back (issue 13).

    "before the record": the part was finished and written by its worker but not yet in
    the manifest (it was dropped, then its files swept); "between record and outcome":
    recorded, not yet reported (it must be counted once). Either way the part is saved
    and the message, the manifest, the summary and the series agree.
    """
    from dsph_post.batch import BatchInterrupted, executors, records

    seen: list[int] = []
    real_collect, real_write = executors.collect, records.write_text_atomic

    def collect(future, done_with):
        if not seen:
            seen.append(future.result().part)
            raise KeyboardInterrupt
        real_collect(future, done_with)

    def write(path, text):  # a part's record file, as it is written
        if not seen and Path(path).parent.name == records.RECORDS and '"status": "done"' in text:
            seen.append(json.loads(text)["part"])
            raise KeyboardInterrupt
        real_write(path, text)

    if where == "before the record":
        monkeypatch.setattr(executors, "collect", collect)
    else:
        monkeypatch.setattr(records, "write_text_atomic", write)
    settings = Settings()
    settings.run.jobs = 2
    out = tmp_path / "out"
    with pytest.raises(BatchInterrupted) as stop:
        run_pipeline(small_run, out, settings)
    saved = sorted(o.part for o in stop.value.result.outcomes)
    assert seen and seen[0] in saved
    assert len(saved) == len(set(saved)) == stop.value.saved
    manifest = json.loads((out / "manifest.json").read_text())
    assert [p["part"] for p in manifest["parts"]] == saved
    assert pd.read_csv(out / "summary.csv")["part"].tolist() == saved
    assert sorted(p.name for p in (out / "vtp").iterdir()) == [
        f"CaseOpenFtMove_{k:04d}.vtp" for k in saved
    ]


def test_a_serial_batch_writes_a_part_beside_the_next_and_keeps_it_on_an_interrupt(
    small_run: Path, tmp_path: Path, monkeypatch
):
    """One job: part k's files are written on a second thread while part k+1 computes
    (executors.run_serial). An interrupt in part 2's stages, while part 1 is still being
    written, keeps part 1 whole: in the manifest, the summary, the series and vtp/."""
    import threading
    import time

    from dsph_post.batch import BatchInterrupted
    from dsph_post.batch import part as batch_part

    threads: dict[int, str] = {}
    real_write, real_process = batch_part.write_part, batch_part.process_part
    started = threading.Event()

    def slow_write(run, entry, *args):
        threads[entry.number] = threading.current_thread().name
        if entry.number == 1:
            started.set()
            time.sleep(0.5)  # still writing when part 2's stages are interrupted
        return real_write(run, entry, *args)

    def process(run, entry, *args, **kwargs):
        if entry.number == 2:
            assert started.wait(10)
            raise KeyboardInterrupt
        return real_process(run, entry, *args, **kwargs)

    monkeypatch.setattr(batch_part, "write_part", slow_write)
    monkeypatch.setattr(batch_part, "process_part", process)
    out = tmp_path / "out"
    with pytest.raises(BatchInterrupted) as stop:
        run_pipeline(small_run, out)
    assert threads.keys() == {0, 1}
    assert all(name.startswith("dsph-post-write") for name in threads.values())
    assert sorted(o.part for o in stop.value.result.outcomes) == [0, 1] and stop.value.saved == 2
    manifest = json.loads((out / "manifest.json").read_text())
    assert [p["part"] for p in manifest["parts"]] == [0, 1]
    assert pd.read_csv(out / "summary.csv")["part"].tolist() == [0, 1]
    assert sorted(p.name for p in (out / "vtp").iterdir()) == [
        f"CaseOpenFtMove_{k:04d}.vtp" for k in (0, 1)
    ]
    assert not list(out.rglob("*.tmp")), "no half-written file is left"
    monkeypatch.undo()
    resumed = run_pipeline(small_run, out)
    assert [o.status for o in resumed.outcomes] == ["skipped", "skipped", "done", "done"]


@pytest.mark.parametrize("mode", ["bi4", "touched", "merged"])
def test_a_serial_batch_reads_each_part_once(
    small_run: Path, tmp_path: Path, monkeypatch, mode: str
):
    """The next part's positions, read for a part's movement, are that part's frame when
    its turn comes (RunTimeline.loaded): each bi4 file is read once, with the outputs of
    a batch that reads every part anew (two jobs). A file changed in between is read
    again; a run whose parts merge another series' extras gets them merged into the
    frame already read (each secondary file read once too)."""
    import os
    from collections import Counter

    from dsph_post.batch import part as batch_part
    from dsph_post.io import discover as discovering

    touched = mode == "touched"
    if mode != "merged":
        shutil.rmtree(small_run / "particles")  # bi4 only: nothing to merge into a frame
    reads: Counter[str] = Counter()
    real_read, real_process = discovering.read_raw, batch_part.process_part

    def counted(path, *args, **kwargs):
        reads[Path(path).name] += 1
        return real_read(path, *args, **kwargs)

    def process(run, entry, *args, **kwargs):
        ctx = real_process(run, entry, *args, **kwargs)
        if touched and entry.number == 0:  # part 1 rewritten after part 0 read it
            path = small_run / "data" / "Part_0001.bi4"
            os.utime(path, ns=(path.stat().st_atime_ns, path.stat().st_mtime_ns + 10**9))
        return ctx

    monkeypatch.setattr(discovering, "read_raw", counted)
    monkeypatch.setattr(batch_part, "process_part", process)
    serial = run_pipeline(small_run, tmp_path / "one")
    assert serial.counts()["done"] == 4
    parts = {f"Part_{k:04d}.bi4": 1 for k in range(4)}
    if touched:
        parts["Part_0001.bi4"] = 2
    assert {k: v for k, v in reads.items() if k in parts} == parts
    if mode == "merged":
        extras = {k: v for k, v in reads.items() if k not in parts}
        assert len(extras) == 4 and set(extras.values()) == {1}, extras
    monkeypatch.undo()
    settings = Settings()
    settings.run.jobs = 2
    run_pipeline(small_run, tmp_path / "two", settings)
    assert_same_outputs(tmp_path / "one", tmp_path / "two")


def test_each_part_record_is_written_once_and_the_manifest_at_start_and_end(
    small_run: Path, tmp_path: Path, monkeypatch
):
    """A part's record goes to a file of its own once, when the part is done; the manifest
    is saved when the batch starts (no part yet) and at its end (every part), whatever
    the clock says (no pacing); the record files are gone once the manifest has them."""
    from dsph_post.batch import records

    saves: list[int] = []
    written: list[int] = []
    real = records.write_text_atomic

    def write(path, text):
        if Path(path).name == "manifest.json":
            saves.append(len(json.loads(text)["parts"]))
        elif Path(path).parent.name == records.RECORDS:
            written.append(json.loads(text)["part"])
        real(path, text)

    monkeypatch.setattr(records, "write_text_atomic", write)
    out = tmp_path / "out"
    run_pipeline(small_run, out)
    assert written == [0, 1, 2, 3]
    assert saves == [0, 4, 4]  # the start, then the end's two saves
    assert not (out / records.RECORDS).exists()
    manifest = json.loads((out / "manifest.json").read_text())
    assert [p["part"] for p in manifest["parts"]] == [0, 1, 2, 3]
    written.clear()
    saves.clear()
    run_pipeline(small_run, out, parts="1-2", force=True)
    assert written == [1, 2] and saves == [2, 4, 4]  # parts 0 and 3 kept from the start


def test_a_broken_part_fails_alone(small_run: Path, tmp_path: Path):
    part = small_run / "data" / "Part_0001.bi4"
    part.write_bytes(part.read_bytes()[:5000])
    result = run_pipeline(small_run, tmp_path / "out")
    status = {o.part: o.status for o in result.outcomes}
    assert status == {0: "done", 1: "failed", 2: "done", 3: "done"}
    assert "Part_0001.bi4" in result.failed[0].message
    summary = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert summary.loc[summary["part"] == 1, "error"].str.contains("Part_0001.bi4").all()
    pvd = (tmp_path / "out" / "CaseOpenFtMove.pvd").read_text()
    assert "_0001.vtp" not in pvd


def test_a_broken_secondary_file_fails_its_part_alone(small_run: Path, tmp_path: Path):
    """A part whose extras cannot be merged (a truncated PartVTK file beside its bi4) fails
    with the file named, also when its frame was read before for the part before's
    movement (the serial batch's reuse), and the batch goes on."""
    vtk = small_run / "particles" / "PartFluid_0001.vtk"
    vtk.write_bytes(vtk.read_bytes()[:3000])
    for jobs in (1, 2):
        settings = Settings()
        settings.run.jobs = jobs
        result = run_pipeline(small_run, tmp_path / f"out{jobs}", settings)
        status = {o.part: o.status for o in result.outcomes}
        assert status == {0: "done", 1: "failed", 2: "done", 3: "done"}, jobs
        assert "PartFluid_0001.vtk" in result.failed[0].message


def test_output_folder_must_not_hold_inputs(small_run: Path):
    with pytest.raises(SettingsError, match="holds input files"):
        run_pipeline(small_run / "data", small_run / "data")


def test_only_requested_stages_run(small_run: Path, tmp_path: Path):
    result = run_pipeline(small_run, tmp_path / "out", parts="0", requests=["neighbours"])
    assert [s.name for s in result.stages] == ["neighbours"]
    row = result.outcomes[0].row
    assert "seconds_neighbours" in row and "seconds_discontinuities" not in row
    _, arrays, _ = read_vtp(tmp_path / "out" / "vtp" / "CaseOpenFtMove_0000.vtp")
    assert "disc_count" not in arrays


def test_reference_backend_gives_identical_outputs(small_run: Path, tmp_path: Path, monkeypatch):
    from dsph_post.stages import discontinuities
    from dsph_post.wavelets.fdr import detect_reference

    settings = Settings().update({"discontinuities": {"method": "paper"}})
    fast = run_pipeline(small_run, tmp_path / "fast", parts="3", settings=settings)
    # the per-particle reference, by the test-only hook (not a setting)
    monkeypatch.setattr(discontinuities, "PAPER_DETECTOR", detect_reference)
    ref = run_pipeline(small_run, tmp_path / "ref", parts="3", settings=settings)
    _, a, _ = read_vtp(tmp_path / "fast" / "vtp" / "CaseOpenFtMove_0003.vtp")
    _, b, _ = read_vtp(tmp_path / "ref" / "vtp" / "CaseOpenFtMove_0003.vtp")
    for name in DISC_ARRAYS:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert fast.outcomes[0].row["n_disc"] == ref.outcomes[0].row["n_disc"]


def test_the_removed_detector_backend_is_refused_with_its_reason(tmp_path: Path):
    old = tmp_path / "old.toml"
    old.write_text('[discontinuities]\nmethod = "paper"\nbackend = "reference"\n')
    with pytest.raises(SettingsError, match=r"old.toml: discontinuities.backend was removed: "):
        load_settings(old)
    assert not hasattr(Settings().discontinuities, "backend")


def test_settings_file(tmp_path: Path):
    good = tmp_path / "good.toml"
    good.write_text('[discontinuities]\nq = 0.05\nsigma = "pooled"\n')
    s = load_settings(good)
    assert s.discontinuities.q == 0.05 and s.discontinuities.sigma == "pooled"
    for text, match in [
        ("[discontinuities]\nqq = 1\n", "unknown key discontinuities.qq"),
        ("[discontinuity]\nq = 1\n", r"unknown section \[discontinuity\]"),
        ('[discontinuities]\nq = "x"\n', "must be a number"),
        ("[discontinuities]\nq = 2\n", r"discontinuities.q must be in \[1e-12, 1\)"),
        ('[discontinuities]\nsigma = "global"\n', "must be one of particle, pooled"),
        ("[discontinuities\n", "not valid TOML"),
    ]:
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(SettingsError, match=match):
            load_settings(bad)


def _scene_ctx(name: str, settings: Settings | None = None, **params):
    from dsph_post.stages import PartContext, run_stages
    from dsph_post.synth.scenes import SCENES

    scene = SCENES[name](**params)
    ctx = PartContext(scene.frames[0], scene.constants, settings or Settings())
    return scene, run_stages(ctx, plan(["discontinuities"]))


def test_fast_equals_reference_on_the_sloshing_scene(monkeypatch):
    paper = {"discontinuities": {"method": "paper"}}  # the reference is the paper method's
    _, ctx = _scene_ctx("sloshing", Settings().update(paper), dp=0.004, parts=1, seed=3)
    settings = Settings().update(paper)
    from dsph_post.stages import discontinuities, run_stages
    from dsph_post.wavelets.fdr import detect_reference

    monkeypatch.setattr(discontinuities, "PAPER_DETECTOR", detect_reference)

    ref = run_stages(
        type(ctx)(ctx.frame, ctx.constants, settings), plan(["discontinuities"])
    ).results["discontinuities"]
    fast = ctx.results["discontinuities"]
    assert fast.flagged.any(), "the scene's pressure noise gives flags to compare"
    for name in ("disc_count", "disc_first", "disc_status", "break_offsets", "breaks"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=name)
    np.testing.assert_array_equal(fast.disc_threshold, ref.disc_threshold)


def test_pressure_step_scene_sequences_and_the_noise_free_rule():
    """The scene's exact break indices match the eqn-3 sequences the pipeline builds.

    The pressure is noise-free, so a sequence with at most one jump is piecewise constant:
    the median detail is 0, sigma = 0 and METHOD.md's rule (sigma <= 1e-12 x scale) makes
    it degenerate, never flagged. Only sequences whose neighbours interleave the two sides
    (several jumps) have a nonzero sigma."""
    scene, ctx = _scene_ctx("pressure-step", dp=0.01, parts=1, seed=0)
    truth = scene.truth[0]
    neigh, res = ctx.results["neighbours"], ctx.results["discontinuities"]
    values = ctx.results["sequences"]
    c = neigh.centres
    np.testing.assert_array_equal(res.seq_len, truth["seq_len"][c])
    # the first jump of each sequence is where the truth says it is
    rows = np.flatnonzero(truth["break_count"][c] > 0)
    assert rows.size > 50
    first = truth["break_first"][c][rows]
    start = neigh.offsets[rows]
    before, after = values[start + first - 1], values[start + first]
    assert np.all(before != after)
    # segment 1 is constant (a Python loop over a few dozen test rows, not over particles)
    seg_const = [np.all(values[s : s + f] == values[s]) for s, f in zip(start, first, strict=True)]
    assert all(seg_const)
    count = truth["break_count"][c]
    assert np.all(res.disc_status[count <= 1] == 2)
    assert not res.flagged[count <= 1].any()
    assert np.any(res.disc_status[count >= 4] == 0)


def test_fluid_only_extras_merge_into_the_bi4_frame(allvars: Path, run2d: Path, tmp_path: Path):
    """PartVTK fluid-only Vor/Press merged by Idp: NaN on walls, the file's values on fluid."""
    from dsph_post.io import read_frame
    from dsph_post.io.partvtk import write_partvtk

    run = tmp_path / "Case_out"
    (run / "data").mkdir(parents=True)
    (run / "particles").mkdir()
    shutil.copy(run2d / "CaseOpenFtMove.xml", run)
    shutil.copy(allvars / "Part_0050.bi4", run / "data")
    full = read_frame(allvars / "vtkAll_0050.vtk")
    fluid = np.flatnonzero(full.fluid)
    write_partvtk(
        run / "particles" / "PartFluid_0050.vtk",
        full,
        arrays=["Idp", "Vel", "Rhop", "Press", "Vor", "Type"],
        order=fluid,
    )
    found = discover(run)
    assert found.fmt == "bi4" and found.parts[0].secondary
    frame = found.load(found.parts[0])
    assert frame.n == full.n
    vor = frame.extra["Vor"]
    np.testing.assert_array_equal(vor[fluid], full.extra["Vor"][fluid])
    assert np.isnan(vor[~full.fluid]).all()
    np.testing.assert_array_equal(frame.press[fluid], full.press[fluid])
    assert frame.press_source == "file (where present), eos"


def test_another_run_into_the_same_output_needs_force(small_run: Path, tmp_path: Path):
    other = tmp_path / "other"
    shutil.copytree(small_run, other)
    out = tmp_path / "out"
    run_pipeline(small_run, out, parts="0-3")
    with pytest.raises(SettingsError, match="input .* -> .*other"):
        run_pipeline(other, out, parts="1")
    second = run_pipeline(other, out, parts="1", force=True)
    assert second.counts() == {"done": 1, "skipped": 0, "failed": 0}
    manifest = json.loads((out / "manifest.json").read_text())
    assert [p["part"] for p in manifest["parts"]] == [1], "no part of the first run is kept"
    assert manifest["input"] == str(other.resolve())


def assert_same_outputs(one: Path, two: Path, parts: int = 4, case: str = "CaseOpenFtMove"):
    """Two output folders of the same batch hold the same results (timings aside)."""
    a = pd.read_csv(one / "summary.csv")
    b = pd.read_csv(two / "summary.csv")
    same = [c for c in a.columns if not c.startswith("seconds_")]
    pd.testing.assert_frame_equal(a[same], b[same])
    for k in range(parts):
        _, x, _ = read_vtp(one / "vtp" / f"{case}_{k:04d}.vtp")
        _, y, _ = read_vtp(two / "vtp" / f"{case}_{k:04d}.vtp")
        assert sorted(x) == sorted(y)
        for name in x:
            np.testing.assert_array_equal(x[name], y[name], err_msg=f"part {k} {name}")
    assert _digests(one / "parts") == _digests(two / "parts")


def test_two_jobs_give_the_same_outputs_as_one(small_run: Path, tmp_path: Path):
    one = run_pipeline(small_run, tmp_path / "one")
    settings = Settings()
    settings.run.jobs = 2
    two = run_pipeline(small_run, tmp_path / "two", settings)
    assert two.counts() == one.counts() == {"done": 4, "skipped": 0, "failed": 0}
    assert_same_outputs(tmp_path / "one", tmp_path / "two")
    # each worker's peak memory is in the manifest, and none is the main process's
    manifest = json.loads((tmp_path / "two" / "manifest.json").read_text())
    workers = {p["worker"]["pid"] for p in manifest["parts"]}
    assert 1 <= len(workers) <= 2 and os.getpid() not in workers
    assert all(p["worker"]["peak_rss_mib"] > 50 for p in manifest["parts"])
    assert len(two.peak_rss_mib) == len(workers)
    # the job count is not part of the skip key
    again = run_pipeline(small_run, tmp_path / "one", settings)
    assert again.counts()["skipped"] == 4
    (tmp_path / "bad.toml").write_text("[run]\njobs = 0\n")
    with pytest.raises(SettingsError, match="run.jobs"):
        load_settings(tmp_path / "bad.toml")


def test_workers_run_numba_on_one_thread():
    """--jobs N: each worker's kernels on one thread (the parts are the parallelism).

    The main process, which computes the parts of a serial batch, keeps numba's default.
    """
    import numba

    from dsph_post.batch.executors import part_executor

    with part_executor("", 2) as (executor, task, _):
        threads = [executor.submit(task, numba.get_num_threads) for _ in range(4)]
        assert [f.result() for f in threads] == [1, 1, 1, 1]
    assert numba.get_num_threads() == numba.config.NUMBA_NUM_THREADS


def test_a_3d_run_end_to_end(tmp_path: Path):
    """A small 3D box of fluid on a wall layer: bi4 + head + case XML, then the batch."""
    from dataclasses import replace

    from dsph_post.frame import FIXED, FLUID, Frame
    from dsph_post.io.bi4 import write_head_bi4, write_part_bi4
    from dsph_post.io.casexml import write_case_xml
    from dsph_post.synth.scenes import gencase_constants

    dp = 0.01
    g = np.arange(8) * dp
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    fluid = np.column_stack([x.ravel(), y.ravel(), z.ravel() + dp])
    gx, gy = np.meshgrid(g, g, indexing="ij")
    wall = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    pos = np.vstack([wall, fluid])
    n, nb = pos.shape[0], wall.shape[0]
    const = gencase_constants(
        "Box3D", dp, hswl=0.08, casenfixed=nb, casenfluid=n - nb, time_out=0.01
    )
    const = replace(const, data2d=False, h=1.3 * dp)  # 3D: the test sets h/dp = 1.3 itself
    rng = np.random.default_rng(0)
    ptype = np.r_[np.full(nb, FIXED), np.full(n - nb, FLUID)].astype(np.uint8)
    rho = 1000.0 + rng.normal(0, 0.05, n)
    frame = Frame(
        idp=np.arange(n, dtype=np.uint32), pos=pos, vel=np.zeros((n, 3)), rho=rho,
        press=const.eos_pressure(rho), mass=np.full(n, 1000 * dp**3), ptype=ptype, mk=None,
        time=0.0, part=0, source=Path("mem"),
    )  # fmt: skip
    run = tmp_path / "Box3D_out"
    (run / "data").mkdir(parents=True)
    write_case_xml(run / "Box3D.xml", const)
    write_head_bi4(run / "data" / "Part_Head.ibi4", const)
    for k in range(2):
        write_part_bi4(run / "data" / f"Part_{k:04d}.bi4", frame, const, part=k, time=0.01 * k)
    result = run_pipeline(run, tmp_path / "out")
    assert result.counts()["done"] == 2
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["dim"] == 3
    _, arrays, _ = read_vtp(tmp_path / "out" / "vtp" / "Box3D_0000.vtp")
    seq = arrays["seq_len"][arrays["Type"] == FLUID]
    # an interior particle of the cubic lattice has every lattice point within 2h = 2.6 dp
    # as a neighbour (80 of them, counted here independently)
    offsets = np.arange(-3, 4)
    ii, jj, kk = np.meshgrid(offsets, offsets, offsets, indexing="ij")
    r = np.sqrt(ii**2 + jj**2 + kk**2)
    interior = int(np.count_nonzero((r > 0) & (r <= 2.6 + 1e-9)))
    assert seq.max() == interior
    assert np.all(arrays["disc_status"][arrays["Type"] == FLUID] != 1)  # never too_short


def test_the_manifest_text_is_the_manifest_with_a_line_per_part():
    """manifest_text gives json.loads the data json.dumps(json_safe(...)) would, NaN as
    null and numpy scalars as numbers, with one line per part record (a PartRecord or
    its dict)."""
    import dataclasses
    import json

    from dsph_post.batch.records import PartRecord, json_safe, manifest_text

    record = {
        "part": np.int64(3),
        "time": np.float32(0.25),
        "stats": {"a": float("nan"), "b": [1, np.float64(2.5), {"c": float("inf")}]},
        "outputs": {"vtp": "vtp/x.vtp"},
        "status": "done",
    }
    manifest = {
        "version": "1",
        "settings": {"discontinuities": {"q": 0.025}, "empty": {}},
        "warnings": ["a", 'quote " here'],
        "parts": [record, dict(record, part=4)],
        "after": [],
    }
    text = manifest_text(manifest)
    assert json.loads(text) == json.loads(json.dumps(json_safe(manifest), indent=1))
    lines = text.splitlines()
    assert sum(line.lstrip().startswith('{"part":') for line in lines) == 2
    assert json.loads(manifest_text({"parts": [], "x": 1})) == {"parts": [], "x": 1}
    typed = PartRecord(
        part=5, time=np.float64(0.5), status="done", inputs={"a": "b"}, worker={"pid": 1},
        summary={"pct_disc": 1.5}, outputs={"vtp": "vtp/y.vtp"}, vtp="vtp/y.vtp",
    )  # fmt: skip
    again = json.loads(manifest_text({"parts": [typed]}))
    assert again["parts"][0] == json_safe(typed.as_dict())
    assert PartRecord.from_dict(again["parts"][0]) == dataclasses.replace(typed, time=0.5)
    assert list(again["parts"][0]) == [
        "part", "time", "status", "n_particles", "vtp", "inputs", "outputs", "summary",
        "notes", "worker",
    ]  # fmt: skip
    sized = dataclasses.replace(typed, sizes={"flagged": 120})
    assert list(json.loads(manifest_text({"parts": [sized]}))["parts"][0]) == [
        "part", "time", "status", "n_particles", "vtp", "inputs", "outputs", "sizes",
        "summary", "notes", "worker",
    ]  # fmt: skip


def test_more_jobs_than_cores_is_named(small_run: Path, tmp_path: Path, monkeypatch):
    """--jobs above the usable cores runs, with a warning that the workers share them;
    none at or below, nor for the parts a batch does not compute."""
    from dsph_post.batch import run as batch_run

    monkeypatch.setattr(batch_run, "usable_cores", lambda: 1)
    settings = Settings()
    settings.run.jobs = 3
    result = run_pipeline(small_run, tmp_path / "out", settings, parts="0-1")
    assert result.counts()["done"] == 2
    named = [w for w in result.warnings if w.startswith("--jobs 3 on 1 usable core(s)")]
    assert len(named) == 1 and "the 2 workers share them" in named[0]
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert named[0] in manifest["warnings"]
    monkeypatch.setattr(batch_run, "usable_cores", lambda: 4)
    again = run_pipeline(small_run, tmp_path / "out", settings, parts="0-1", force=True)
    assert not [w for w in again.warnings if w.startswith("--jobs")]
    monkeypatch.setattr(batch_run, "usable_cores", lambda: 1)
    skipped = run_pipeline(small_run, tmp_path / "out", settings, parts="0-1")
    assert skipped.counts()["skipped"] == 2
    assert not [w for w in skipped.warnings if w.startswith("--jobs")]
