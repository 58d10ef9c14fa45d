"""Particles followed across parts (issue 10 item 5): tracks.csv and the .vtp track arrays."""

from __future__ import annotations

import hashlib
import math
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dsph_post.batch import run_pipeline
from dsph_post.io.vtp import read_vtp
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import SCENES
from dsph_post.tracks import TRACKS, longest_runs, longest_runs_reference

CASE = "CaseSloshing"
PARTS = 4


@pytest.fixture(scope="module")
def rundir(tmp_path_factory) -> Path:
    scene = SCENES["sloshing"](dp=0.008, parts=PARTS)
    return write_run(scene, tmp_path_factory.mktemp("tracks") / "run", formats=("bi4",))


@pytest.fixture(scope="module")
def full(rundir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tracks_full") / "out"
    run_pipeline(rundir, out, settings=paper())
    return out


def paper():
    """The scene's flags are the paper detector's (the step method finds about none)."""
    from dsph_post.settings import Settings

    return Settings().update({"discontinuities": {"method": "paper"}})


def vtp_of(out: Path, part: int) -> dict[str, np.ndarray]:
    return read_vtp(out / "vtp" / f"{CASE}_{part:04d}.vtp")[1]


def reference_tracks(out: Path, parts: list[int]) -> tuple[dict, dict]:
    """Per-particle loop over the .vtp arrays: the tracks row and the per-part cumulatives."""
    rows: dict[int, dict] = {}
    cumulative: dict[int, dict[int, tuple[int, float]]] = {}
    for part in parts:
        a = vtp_of(out, part)
        cumulative[part] = {}
        for i in range(a["Idp"].size):
            idp = int(a["Idp"][i])
            r = rows.setdefault(
                idp,
                dict(n=0, disc=0, coh=0, sel=0, run=0, best=0, moved=0.0, first=part, last=part),
            )
            disc = a["disc_count"][i] >= 1
            r["n"] += 1
            r["disc"] += int(disc)
            r["coh"] += int(a["coherent"][i] == 1)
            if a["region"][i] != -1:
                r["sel"] += 1
                r["moved"] += float(a["movement_delta"][i])
            r["run"] = r["run"] + 1 if disc else 0
            r["best"] = max(r["best"], r["run"])
            r["last"] = part
            cumulative[part][idp] = (r["disc"], r["moved"])
    return rows, cumulative


def assert_tracks_match(out: Path, parts: list[int]) -> pd.DataFrame:
    rows, cumulative = reference_tracks(out, parts)
    table = pd.read_csv(out / TRACKS)
    assert list(table["idp"]) == sorted(rows)
    for rec in table.itertuples():
        r = rows[rec.idp]
        assert (rec.n_parts, rec.disc_parts, rec.coherent_parts, rec.selected_parts) == (
            r["n"],
            r["disc"],
            r["coh"],
            r["sel"],
        )
        assert rec.longest_disc_run == r["best"]
        assert (rec.first_part, rec.last_part) == (r["first"], r["last"])
        assert rec.movement_cumulative == pytest.approx(r["moved"], rel=1e-8, abs=1e-300)
    for part in parts:
        a = vtp_of(out, part)
        want = [cumulative[part][int(i)] for i in a["Idp"]]
        np.testing.assert_array_equal(a["disc_parts"], [w[0] for w in want])
        np.testing.assert_allclose(a["movement_cumulative"], [w[1] for w in want], rtol=1e-12)
    return table


def digests(out: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (out / "vtp").iterdir()}


def test_tracks_match_a_per_particle_loop_over_the_vtp_arrays(full):
    table = assert_tracks_match(full, list(range(PARTS)))
    # the scene has particles that stay discontinuous, and ones that move
    assert table["disc_parts"].max() >= 2 and table["longest_disc_run"].max() >= 2
    assert (table["movement_cumulative"] > 0).sum() > 10
    # the ParaView series shows the counts growing
    last = vtp_of(full, PARTS - 1)
    first = vtp_of(full, 0)
    assert np.all(last["disc_parts"] >= first["disc_parts"])
    assert last["disc_parts"].sum() > first["disc_parts"].sum()


def test_longest_run_scan_equals_the_loop():
    rng = np.random.default_rng(3)
    for shape in ((1, 5), (7, 40), (30, 200), (0, 4)):
        flags = rng.random(shape) < 0.6
        np.testing.assert_array_equal(longest_runs(flags), longest_runs_reference(flags))
    np.testing.assert_array_equal(longest_runs(np.array([[1, 0], [1, 1], [0, 1], [1, 1]])), [2, 3])


def test_a_parts_subset_then_the_rest_gives_the_full_result(rundir, full, tmp_path):
    out = tmp_path / "out"
    run_pipeline(rundir, out, parts="0,2", settings=paper())
    assert_tracks_match(out, [0, 2])
    # runs over the folder's parts: 0 and 2 are adjacent here
    assert pd.read_csv(out / TRACKS)["n_parts"].max() == 2
    run_pipeline(rundir, out, parts="1,3", settings=paper())
    pd.testing.assert_frame_equal(pd.read_csv(out / TRACKS), pd.read_csv(full / TRACKS))
    assert_tracks_match(out, list(range(PARTS)))


def test_a_forced_rerun_keeps_the_result_and_rewrites_only_what_changed(rundir, full, tmp_path):
    import shutil

    out = tmp_path / "out"
    shutil.copytree(full, out)
    # the manifest names the input only, so the copied folder is the same result
    before = digests(out)
    result = run_pipeline(rundir, out, parts="2", force=True, settings=paper())
    assert result.counts() == {"done": 1, "skipped": 0, "failed": 0}
    after = digests(out)
    pd.testing.assert_frame_equal(pd.read_csv(out / TRACKS), pd.read_csv(full / TRACKS))
    assert_tracks_match(out, list(range(PARTS)))
    # parts whose track arrays did not change are not rewritten
    for k in (0, 1, 3):
        name = f"{CASE}_{k:04d}.vtp"
        assert after[name] == before[name]
    # an unchanged re-run rewrites nothing
    run_pipeline(rundir, out, settings=paper())
    assert digests(out) == after


def test_only_discontinuities_gives_disc_columns_only(rundir, tmp_path):
    out = tmp_path / "out"
    run_pipeline(rundir, out, requests=["discontinuities"], settings=paper())
    table = pd.read_csv(out / TRACKS)
    assert table["disc_parts"].max() >= 1
    for col in ("coherent_parts", "selected_parts", "movement_cumulative"):
        assert table[col].isna().all()
    a = vtp_of(out, PARTS - 1)
    assert "disc_parts" in a and "movement_cumulative" not in a
    # without discontinuities there is no track and no tracks.csv
    out2 = tmp_path / "out2"
    run_pipeline(rundir, out2, requests=["neighbours"], settings=paper())
    assert not (out2 / TRACKS).exists()
    assert not list(out2.rglob("*_track.npz"))
    assert "disc_parts" not in vtp_of(out2, 0)
    # --force into the folder with other stages removes the old tracks.csv
    run_pipeline(rundir, out, requests=["neighbours"], force=True, settings=paper())
    assert not (out / TRACKS).exists()


def test_a_removed_part_leaves_the_tracks(rundir, full, tmp_path):
    """A part whose outputs were deleted leaves the series, and the tracks follow."""
    import shutil

    out = tmp_path / "out"
    shutil.copytree(full, out)
    (out / "vtp" / f"{CASE}_0001.vtp").unlink()
    run_pipeline(rundir, out, parts="0", settings=paper())
    table = assert_tracks_match(out, [0, 2, 3])
    assert table["n_parts"].max() == 3
    assert not math.isnan(table["movement_cumulative"].iloc[0])


def test_every_tracks_column_is_documented(full):
    doc = (Path(__file__).resolve().parents[1] / "docs" / "outputs.md").read_text()
    for column in pd.read_csv(full / TRACKS).columns:
        assert f"`{column}`" in doc, column
    for array in ("disc_parts", "movement_cumulative"):
        assert f"`{array}`" in doc


def test_a_serial_batch_writes_each_vtp_once(rundir, full, tmp_path, monkeypatch):
    """In part order the track arrays are known at the first write: none is rewritten."""
    from dsph_post import tracks

    calls = []
    real = tracks.add_track_arrays
    monkeypatch.setattr(tracks, "add_track_arrays", lambda *a: calls.append(a[0]) or real(*a))
    out = tmp_path / "out"
    run_pipeline(rundir, out, settings=paper())
    assert calls == []
    assert_tracks_match(out, list(range(PARTS)))
    # bit for bit the arrays of a batch that adds them afterwards (rebuild_tracks)
    for part in range(PARTS):
        for name in tracks.track_arrays():
            np.testing.assert_array_equal(vtp_of(out, part)[name], vtp_of(full, part)[name])
    # a part recomputed before the parts after it: those are rewritten, as before
    run_pipeline(rundir, out, parts="1", force=True, settings=paper())
    assert_tracks_match(out, list(range(PARTS)))


def test_a_serial_batch_reads_no_sidecar_back_from_the_disk(rundir, full, tmp_path, monkeypatch):
    """The sidecars a serial batch writes are read back from memory (SidecarCache), for
    each part's sums and for tracks.csv, with the same results as a batch that reads them."""
    real = np.load
    loads = []

    def counted(path, *args, **kwargs):
        if str(path).endswith("_track.npz"):
            loads.append(Path(path).name)
        return real(path, *args, **kwargs)

    monkeypatch.setattr(np, "load", counted)
    out = tmp_path / "out"
    run_pipeline(rundir, out, settings=paper())
    assert loads == []
    assert digests(out) == digests(full)
    assert (out / TRACKS).read_bytes() == (full / TRACKS).read_bytes()
    # outside a batch (and in the next batch) the files are read
    from dsph_post.tracks import read_sidecar

    read_sidecar(next((out / "parts").glob("*_track.npz")))
    assert len(loads) == 1


def test_sidecar_cache_keeps_only_unchanged_files_within_its_budget(tmp_path):
    from dsph_post.tracks import SidecarCache, read_sidecar, sidecar_cache, write_sidecar

    def sidecar(n: int, seed: int) -> dict[str, np.ndarray]:
        rng = np.random.default_rng(seed)
        return {"idp": np.arange(n, dtype=np.int64), "disc": rng.random(n) < 0.5}

    a, b = tmp_path / "a_track.npz", tmp_path / "b_track.npz"
    with sidecar_cache(budget=1500) as cache:
        write_sidecar(a, sidecar(100, 0))  # 900 bytes
        held = cache.get(a)
        assert held is not None and cache.nbytes == 900
        for name, values in read_sidecar(a).items():
            assert not values.flags.writeable
            np.testing.assert_array_equal(values, sidecar(100, 0)[name])
        write_sidecar(b, sidecar(100, 1))  # over the budget: the oldest (a) is dropped
        assert cache.get(a) is None and cache.get(b) is not None and cache.nbytes == 900
        write_sidecar(a, sidecar(200, 2))  # more than the budget: not kept
        assert cache.get(a) is None
        np.testing.assert_array_equal(read_sidecar(a)["disc"], sidecar(200, 2)["disc"])
    # changed by someone else (a new file in its place): read from the disk
    other = SidecarCache()
    other.put(b, sidecar(100, 1))
    assert other.get(b) is not None
    from dsph_post.synth.rundir import write_npz

    write_npz(tmp_path / "c.npz", sidecar(100, 3), compress=False)
    os.replace(tmp_path / "c.npz", b)
    assert other.get(b) is None and other.nbytes == 0


def _no_cache_here() -> bool:
    from dsph_post.tracks import _batch_cache

    return _batch_cache() is None


def test_a_process_forked_in_a_batch_keeps_no_sidecars():
    """A --jobs worker forked while the batch's cache is active writes and reads its
    sidecars on the disk (its main process reads them there), not into a copy of it."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from dsph_post.tracks import _batch_cache, sidecar_cache

    with sidecar_cache() as cache:
        assert _batch_cache() is cache
        context = multiprocessing.get_context("fork")
        with ProcessPoolExecutor(1, mp_context=context) as pool:
            assert pool.submit(_no_cache_here).result() is True
    assert _batch_cache() is None


def test_track_prefix_equals_the_track_table_cumsum_as_particles_come_and_go():
    """TrackPrefix's sums, part after part, are track_table's cumulative rows bit for bit.

    Parts with particles that leave, come back and are new (the union path of add), in a
    shuffled point order, with and without movement.
    """
    from dsph_post.batch.track_order import TrackPrefix
    from dsph_post.tracks import track_table

    rng = np.random.default_rng(5)
    for movement in (True, False):
        sidecars = []
        for _ in range(6):
            idp = rng.permutation(np.flatnonzero(rng.random(400) < 0.7)).astype(np.int64)
            side = {"idp": idp, "disc": rng.random(idp.size) < 0.4}
            if movement:
                side["selected"] = rng.random(idp.size) < 0.5
                side["delta"] = np.where(side["selected"], rng.normal(size=idp.size), 0.0)
            sidecars.append(side)
        _, idps, cumulative = track_table(list(range(len(sidecars))), sidecars)
        prefix = TrackPrefix()
        for k, side in enumerate(sidecars):
            before = prefix.idps
            values = prefix.values(side)
            cols = np.searchsorted(idps, side["idp"])
            assert sorted(values) == sorted(cumulative)
            for name, mat in cumulative.items():
                assert values[name].dtype == mat.dtype
                np.testing.assert_array_equal(
                    values[name].view(np.uint8), mat[k, cols].view(np.uint8)
                )
            prefix.add(side)
            assert np.all(np.diff(prefix.idps) > 0)
            assert before is not prefix.idps or np.isin(side["idp"], before).all()


def test_track_order_gives_each_part_the_sums_of_the_parts_before_it(full, tmp_path):
    """Parts collected out of order: published sums, add-later jobs, bit for bit the cumsum."""
    import dataclasses
    import json
    import shutil

    from dsph_post.batch import PartRecord
    from dsph_post.batch.track_order import PublishedPrefix, TrackOrder, TrackPrefix
    from dsph_post.tracks import read_sidecar, track_table

    out = tmp_path / "out"
    shutil.copytree(full, out)
    parts = json.loads((out / "manifest.json").read_text())["parts"]
    done = {p["part"]: PartRecord.from_dict(p) for p in parts}
    for record in done.values():
        record.track_digest = None  # as a worker that had no sums returns it
    sidecars = [read_sidecar(out / done[n].outputs["track"]) for n in range(PARTS)]
    _, idps, cumulative = track_table(list(range(PARTS)), sidecars)

    def want(n):
        cols = np.searchsorted(idps, sidecars[n]["idp"])
        return {name: mat[n, cols] for name, mat in cumulative.items()}

    def check(values, n):
        assert sorted(values) == sorted(want(n))
        for name, array in values.items():  # the same bytes (zeros' signs included)
            assert array.dtype == want(n)[name].dtype
            np.testing.assert_array_equal(array.view(np.uint8), want(n)[name].view(np.uint8))

    # part 0 is kept from an earlier batch; this one computes 1, 2 and 3
    records = {0: done[0]}
    order = TrackOrder(out, records, [1, 2, 3])
    first = order.before(1)
    assert isinstance(first, TrackPrefix)  # the parts before it are all done
    check(first.values(sidecars[1]), 1)
    later = {n: order.before(n) for n in (2, 3)}
    assert all(isinstance(p, PublishedPrefix) for p in later.values())
    assert later[2].values(sidecars[2]) is None  # nothing published yet
    # part 3 finishes first, written without track arrays: nothing known yet
    records[3] = done[3]
    assert order.collected() == []
    # part 1 comes back with its arrays: part 2, still running, gets its sums
    records[1] = dataclasses.replace(done[1], track_digest="from the worker")
    assert order.collected() == []
    check(later[2].values(sidecars[2]), 2)
    assert later[3].values(sidecars[3]) is None
    # part 2 finished before it saw them: it and part 3 get their arrays added
    records[2] = done[2]
    jobs = order.collected()
    assert [n for n, _, _ in jobs] == [2, 3]
    for n, path, values in jobs:
        assert path == out / done[n].vtp
        check(values, n)
        order.finished(n, "digest")
    assert records[2].track_digest == records[3].track_digest == "digest"
    assert not list((out / "parts").glob(".prefix-*")), "published sums are removed"
    assert order.collected() == []


def _logged_add(path, values, compressor):
    """tracks.add_track_arrays, logged with the calling process (run in pool workers)."""
    with open(_LOG["path"], "a") as fh:
        fh.write(f"{os.getpid()} {Path(path).name}\n")
    return _LOG["real"](path, values, compressor)


def _part_1_last(run, entry, *args, **kwargs):
    """batch.part.process_part, but part 1 waits until part 3's .vtp is written."""
    if entry.number == 1:
        other = _LOG["out"] / "vtp" / f"{CASE}_0003.vtp"
        for _ in range(1200):
            if other.is_file():
                break
            time.sleep(0.05)
    return _LOG["process"](run, entry, *args, **kwargs)


_LOG: dict = {}


def test_two_jobs_write_the_track_arrays_in_the_workers(rundir, full, tmp_path, monkeypatch):
    """--jobs 2 with part 1 last: it reads the sums published while it ran, parts 2 and 3
    (written before part 1 was done) get theirs in a pool task; the main process rewrites
    no .vtp, and the arrays are bit for bit the serial batch's."""
    import functools
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from dsph_post import tracks
    from dsph_post.batch import executors
    from dsph_post.batch import part as batch_part

    out = tmp_path / "out"
    _LOG.update(
        path=tmp_path / "calls.txt",
        out=out,
        real=tracks.add_track_arrays,
        process=batch_part.process_part,
    )
    monkeypatch.setattr(tracks, "add_track_arrays", _logged_add)  # rebuild_tracks'
    monkeypatch.setattr(executors, "add_track_arrays", _logged_add)  # the pool task
    monkeypatch.setattr(batch_part, "process_part", _part_1_last)
    # the workers inherit the patches (fork, the default on Linux up to Python 3.13)
    fork = multiprocessing.get_context("fork")
    monkeypatch.setattr(
        executors, "ProcessPoolExecutor", functools.partial(ProcessPoolExecutor, mp_context=fork)
    )
    settings = paper()
    settings.run.jobs = 2
    result = run_pipeline(rundir, out, settings=settings)
    assert result.counts()["done"] == PARTS
    calls = [line.split() for line in _LOG["path"].read_text().splitlines()]
    assert sorted(name for _, name in calls) == [f"{CASE}_0002.vtp", f"{CASE}_0003.vtp"]
    assert str(os.getpid()) not in {pid for pid, _ in calls}, "no rewrite in the main process"
    assert_tracks_match(out, list(range(PARTS)))
    for part in range(PARTS):
        for name in tracks.track_arrays():
            np.testing.assert_array_equal(vtp_of(out, part)[name], vtp_of(full, part)[name])
    assert not list((out / "parts").glob(".prefix-*"))


def test_two_jobs_give_the_serial_batch_track_arrays(rundir, full, tmp_path):
    """--jobs 2: the track arrays of every .vtp are bit for bit the serial batch's."""
    from dsph_post import tracks

    out = tmp_path / "out"
    settings = paper()
    settings.run.jobs = 2
    result = run_pipeline(rundir, out, settings=settings)
    assert result.counts()["done"] == PARTS
    assert_tracks_match(out, list(range(PARTS)))
    for part in range(PARTS):
        for name in tracks.track_arrays():
            np.testing.assert_array_equal(vtp_of(out, part)[name], vtp_of(full, part)[name])
    assert (out / TRACKS).read_bytes() == (full / TRACKS).read_bytes()


def test_down_parts_and_track_columns_match_numpy():
    """down_parts is numpy's accumulation down the parts bit for bit; track_columns gives
    each part's places among the sorted Idps (the whole slice: all of them in order), shared by a
    part with the same Idps as the one before it, and track_table the same either way."""
    from dsph_post.tracks import down_parts, track_columns, track_table

    rng = np.random.default_rng(11)
    d = rng.normal(size=(7, 500))
    b = rng.random((7, 500)) < 0.3
    np.testing.assert_array_equal(
        down_parts(np.add, d, np.float64).view(np.uint64), np.cumsum(d, axis=0).view(np.uint64)
    )
    np.testing.assert_array_equal(down_parts(np.add, b, np.int32), np.cumsum(b, 0, np.int32))
    i = rng.integers(0, 9, (7, 500))
    np.testing.assert_array_equal(down_parts(np.maximum, i, np.int64), np.maximum.accumulate(i))
    assert down_parts(np.add, d[:0], np.float64).shape == (0, 500)

    base = np.arange(0, 1000, 2, dtype=np.int64)
    shuffled = rng.permutation(base)
    parts = [base, base.copy(), shuffled, shuffled.copy(), base[::-1], base[::2]]
    sidecars = [{"idp": p, "disc": rng.random(p.size) < 0.5} for p in parts]
    idps, cols = track_columns(sidecars)
    np.testing.assert_array_equal(idps, np.unique(np.concatenate(parts)))
    for p, c in zip(parts, cols, strict=True):
        np.testing.assert_array_equal(idps[c], p)
    whole = slice(None)
    assert cols[0] == whole == cols[1] and cols[3] is cols[2] and isinstance(cols[4], np.ndarray)
    table, _, cumulative = track_table(list(range(len(parts))), sidecars)
    # the same table from columns made by a plain search, with no sharing
    plain = (idps, [np.searchsorted(idps, p) for p in parts])
    table2, _, cumulative2 = track_table(list(range(len(parts))), sidecars, plain)
    pd.testing.assert_frame_equal(table, table2)
    np.testing.assert_array_equal(cumulative["disc_parts"], cumulative2["disc_parts"])
    # a new particle in a later part: no part holds all the Idps in order
    grown = [{"idp": p, "disc": rng.random(p.size) < 0.5} for p in (base, np.append(base, 7))]
    idps, cols = track_columns(grown)
    assert idps.size == base.size + 1 and all(isinstance(c, np.ndarray) for c in cols)
    for side, c in zip(grown, cols, strict=True):
        np.testing.assert_array_equal(idps[c], side["idp"])
