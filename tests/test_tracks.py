"""Particles followed across parts (issue 10 item 5): tracks.csv and the .vtp track arrays."""

from __future__ import annotations

import hashlib
import math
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
    run_pipeline(rundir, out)
    return out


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
    run_pipeline(rundir, out, parts="0,2")
    assert_tracks_match(out, [0, 2])
    # runs over the folder's parts: 0 and 2 are adjacent here
    assert pd.read_csv(out / TRACKS)["n_parts"].max() == 2
    run_pipeline(rundir, out, parts="1,3")
    pd.testing.assert_frame_equal(pd.read_csv(out / TRACKS), pd.read_csv(full / TRACKS))
    assert_tracks_match(out, list(range(PARTS)))


def test_a_forced_rerun_keeps_the_result_and_rewrites_only_what_changed(rundir, full, tmp_path):
    import shutil

    out = tmp_path / "out"
    shutil.copytree(full, out)
    # the manifest names the input only, so the copied folder is the same result
    before = digests(out)
    result = run_pipeline(rundir, out, parts="2", force=True)
    assert result.counts() == {"done": 1, "skipped": 0, "failed": 0}
    after = digests(out)
    pd.testing.assert_frame_equal(pd.read_csv(out / TRACKS), pd.read_csv(full / TRACKS))
    assert_tracks_match(out, list(range(PARTS)))
    # parts whose track arrays did not change are not rewritten
    for k in (0, 1, 3):
        name = f"{CASE}_{k:04d}.vtp"
        assert after[name] == before[name]
    # an unchanged re-run rewrites nothing
    run_pipeline(rundir, out)
    assert digests(out) == after


def test_only_discontinuities_gives_disc_columns_only(rundir, tmp_path):
    out = tmp_path / "out"
    run_pipeline(rundir, out, requests=["discontinuities"])
    table = pd.read_csv(out / TRACKS)
    assert table["disc_parts"].max() >= 1
    for col in ("coherent_parts", "selected_parts", "movement_cumulative"):
        assert table[col].isna().all()
    a = vtp_of(out, PARTS - 1)
    assert "disc_parts" in a and "movement_cumulative" not in a
    # without discontinuities there is no track and no tracks.csv
    out2 = tmp_path / "out2"
    run_pipeline(rundir, out2, requests=["neighbours"])
    assert not (out2 / TRACKS).exists()
    assert not list(out2.rglob("*_track.npz"))
    assert "disc_parts" not in vtp_of(out2, 0)
    # --force into the folder with other stages removes the old tracks.csv
    run_pipeline(rundir, out, requests=["neighbours"], force=True)
    assert not (out / TRACKS).exists()


def test_a_removed_part_leaves_the_tracks(rundir, full, tmp_path):
    """A part whose outputs were deleted leaves the series, and the tracks follow."""
    import shutil

    out = tmp_path / "out"
    shutil.copytree(full, out)
    (out / "vtp" / f"{CASE}_0001.vtp").unlink()
    run_pipeline(rundir, out, parts="0")
    table = assert_tracks_match(out, [0, 2, 3])
    assert table["n_parts"].max() == 3
    assert not math.isnan(table["movement_cumulative"].iloc[0])


def test_every_tracks_column_is_documented(full):
    doc = (Path(__file__).resolve().parents[1] / "docs" / "outputs.md").read_text()
    for column in pd.read_csv(full / TRACKS).columns:
        assert f"`{column}`" in doc, column
    for array in ("disc_parts", "movement_cumulative"):
        assert f"`{array}`" in doc


def test_each_vtp_gets_its_track_arrays_once_after_the_batch(rundir, full, tmp_path, monkeypatch):
    """The batch adds the track arrays to each .vtp once, after its parts; a re-run that
    changes nothing rewrites none; a part recomputed has its own and the later parts'
    rewritten (their sums changed), with the folder's tracks as a whole batch's."""
    from dsph_post import tracks

    calls = []
    real = tracks.add_track_arrays
    monkeypatch.setattr(tracks, "add_track_arrays", lambda *a: calls.append(a[0].name) or real(*a))
    out = tmp_path / "out"
    run_pipeline(rundir, out)
    assert calls == [f"{CASE}_{k:04d}.vtp" for k in range(PARTS)]
    assert_tracks_match(out, list(range(PARTS)))
    for part in range(PARTS):
        for name in tracks.track_arrays():
            np.testing.assert_array_equal(vtp_of(out, part)[name], vtp_of(full, part)[name])
    calls.clear()
    assert run_pipeline(rundir, out).counts()["skipped"] == PARTS
    assert calls == []
    run_pipeline(rundir, out, parts="1", force=True)
    assert_tracks_match(out, list(range(PARTS)))


def test_two_jobs_give_the_serial_batch_track_arrays(rundir, full, tmp_path):
    """--jobs 2: the track arrays of every .vtp are bit for bit the serial batch's."""
    from dsph_post import tracks
    from dsph_post.settings import Settings

    out = tmp_path / "out"
    settings = Settings()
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
