"""Skip what a scene does not need (issue 12 item 6); the savings are measured by
``benchmarks/bench_skip.py``.

- A request for the discontinuity flags only never builds the kernel, the vorticity, the
  coherent split or the accelerations (spies on the functions that compute them, through
  ``run_pipeline`` and through ``dsph-post run --stages``).
- Parts already done are skipped: a second run reports them ``skipped``, parses no part
  file and rewrites no output.
- Boundary particles never get sequences: the sequences are one value per entry of the
  fluid particles' neighbour rows.
- A 2D run never pays for a third dimension: the searches see two columns (x, z), the
  compiled one's cell grid is one cell deep in the unused axis, the SPH sums use two
  components.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import dsph_post.io.discover as discover_mod
from dsph_post.batch import run_pipeline
from dsph_post.cli import main
from dsph_post.io.vtp import read_vtp
from dsph_post.settings import Settings
from dsph_post.sph import _compiled, _numba, operators
from dsph_post.sph import neighbours as neighbours_mod
from dsph_post.stages import PartContext, coherent, kernel, movement, plan, run_stages, vorticity
from dsph_post.stages.discontinuities import NOT_FLUID
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import scene_sloshing

FLAG_ARRAYS = ("seq_len", "disc_count", "disc_first", "disc_sigma", "disc_threshold")


@pytest.fixture(scope="module")
def scene():
    """A sloshing tank with moving walls: boundary particles are neighbours."""
    return scene_sloshing(dp=0.01, parts=2, seed=1)


@pytest.fixture(scope="module")
def run_dir(scene, tmp_path_factory) -> Path:
    return write_run(scene, tmp_path_factory.mktemp("skip") / "run", formats=("bi4",))


def forbid(monkeypatch, target, name: str) -> None:
    """Make ``target.name`` fail the test if it is ever called."""

    def called(*args, **kwargs):
        raise AssertionError(f"{target.__name__}.{name} was called")

    monkeypatch.setattr(target, name, called)


def forbid_all_but_flags(monkeypatch) -> None:
    forbid(monkeypatch, kernel, "kernel_of_case")
    forbid(monkeypatch, kernel, "get_kernel")
    forbid(monkeypatch, vorticity, "vorticity")
    forbid(monkeypatch, operators, "vorticity")
    forbid(monkeypatch, coherent, "coherent_vorticity")
    forbid(monkeypatch, movement, "acceleration")
    forbid(monkeypatch, movement, "segment_acceleration")


def test_flags_only_never_builds_vorticity(run_dir: Path, tmp_path: Path, monkeypatch):
    assert [s.name for s in plan(["discontinuities"])] == [
        "neighbours",
        "sequences",
        "discontinuities",
    ]
    forbid_all_but_flags(monkeypatch)
    result = run_pipeline(run_dir, tmp_path / "out", requests=["discontinuities"])
    assert result.counts()["done"] == 2
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["stages"] == ["neighbours", "sequences", "discontinuities"]
    _, arrays, _ = read_vtp(tmp_path / "out" / manifest["parts"][0]["vtp"])
    assert set(FLAG_ARRAYS) <= set(arrays)
    assert not {"Vor", "vorticity", "coherent", "acc", "movement_delta"} & set(arrays)


def test_cli_stages_discontinuities_never_builds_vorticity(
    run_dir: Path, tmp_path: Path, monkeypatch
):
    forbid_all_but_flags(monkeypatch)
    args = ["run", str(run_dir), "-o", str(tmp_path / "cli"), "--stages", "disc_count"]
    res = CliRunner().invoke(main, args, catch_exceptions=False)
    assert res.exit_code == 0, res.output
    lines = (tmp_path / "cli" / "summary.csv").read_text().splitlines()
    rows = [dict(zip(lines[0].split(","), line.split(","), strict=True)) for line in lines[1:]]
    assert len(rows) == 2
    assert all(r["n_disc"] != "" and r["vorticity_rms"] == "" for r in rows)


def test_second_run_skips_and_reads_no_part(run_dir: Path, tmp_path: Path, monkeypatch):
    out = tmp_path / "out"
    first = run_pipeline(run_dir, out)
    assert [o.status for o in first.outcomes] == ["done", "done"]
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.vtp")}
    assert len(stamps) == 2

    def no_read(*args, **kwargs):
        raise AssertionError("a part file was parsed on the re-run")

    monkeypatch.setattr(discover_mod, "read_raw", no_read)
    monkeypatch.setattr(discover_mod, "build_frame", no_read)  # the timeline reads by load too
    forbid(monkeypatch, neighbours_mod, "find_neighbours")
    again = run_pipeline(run_dir, out)
    assert [(o.status, o.message) for o in again.outcomes] == [("skipped", "unchanged")] * 2
    for old, new in zip(first.outcomes, again.outcomes, strict=True):  # summary rows kept
        assert new.row.keys() == old.row.keys() and new.row["n_disc"] == old.row["n_disc"]
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.vtp")} == stamps


def test_boundary_particles_never_get_sequences(scene):
    frame = scene.frames[0]
    assert np.count_nonzero(~frame.fluid) > 100
    ctx = run_stages(PartContext(frame, scene.constants, Settings()), plan(["discontinuities"]))
    neigh = ctx.results["neighbours"]
    np.testing.assert_array_equal(neigh.centres, np.flatnonzero(frame.fluid))
    values = ctx.results["sequences"]
    assert values.shape == neigh.indices.shape  # one value per entry of a fluid row
    wall_neighbours = ~frame.fluid[neigh.indices]
    assert wall_neighbours.any()  # walls are neighbours of the fluid, never centres
    boundary = ~frame.fluid
    assert np.all(ctx.arrays["seq_len"][boundary] == -1)  # no sequence: "not fluid"
    assert np.all(ctx.arrays["disc_status"][boundary] == NOT_FLUID)


def test_2d_search_and_sums_use_two_columns(scene, monkeypatch):
    frame, const = scene.frames[0], scene.constants
    assert const.dim == 2
    import scipy.spatial  # the kdtree backend imports cKDTree from it when it runs

    shapes = {}
    real_tree, real_call = scipy.spatial.cKDTree, _compiled.call

    def tree(data, *args, **kwargs):
        shapes["kdtree"] = np.shape(data)
        return real_tree(data, *args, **kwargs)

    def call(fn, *args):
        out = real_call(fn, *args)
        if fn is _numba.cell_sort:  # (lo, ext, cell, ncell, ...)
            shapes["numba"] = args[0].shape
            shapes["cells"] = tuple(int(c) for c in out[3])
        return out

    monkeypatch.setattr(scipy.spatial, "cKDTree", tree)
    monkeypatch.setattr(_compiled, "call", call)
    ctx = run_stages(PartContext(frame, const, Settings()), plan(["vorticity"]))
    lists = {"numba": ctx.results["neighbours"]}
    fluid = np.flatnonzero(frame.fluid)
    lists["kdtree"] = neighbours_mod.BACKENDS["kdtree"](
        frame.pos, 2 * const.h, fluid, dim=2, periodic=const.periodic, idp=frame.idp
    )
    n = frame.n
    assert shapes["kdtree"][1] == 2 and shapes["kdtree"][0] >= n
    assert shapes["numba"] == (n, 2)
    assert shapes["cells"][2] == 1  # the third axis is one cell: 3 x 3 cells scanned
    np.testing.assert_array_equal(lists["kdtree"].indices, lists["numba"].indices)
    assert np.all(lists["numba"].displacements[:, 1] == 0)  # y: no component computed
    assert operators._cols(ctx.results["kernel"]) == [0, 2]
    vor = ctx.arrays["Vor"][frame.fluid]
    assert np.all(vor[:, [0, 2]] == 0) and np.any(vor[:, 1] != 0)  # only omega_y is summed
