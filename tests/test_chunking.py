"""Memory bounded by chunking over particles (issue 12 item 3, issue 13 item 3).

Lists over the budget are built block by block of fluid particles; every per-particle
array, statistic and table of every stage must be the same, bit for bit, as with the lists
held whole.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dsph_post.errors import SettingsError
from dsph_post.settings import Settings
from dsph_post.sph.neighbours import count_neighbours, find_neighbours
from dsph_post.stages import PartContext, plan, run_stages
from dsph_post.stages.neighbours import NeighbourBlocks, split_blocks
from dsph_post.synth.scenes import scene_sloshing
from dsph_post.timeline import FramesTimeline


@pytest.fixture(scope="module")
def periodic_tank():
    """The sloshing tank made periodic in x with the walls one spacing apart across the period."""
    scene = scene_sloshing(dp=0.006, parts=2, seed=3)
    c = scene.constants
    x = scene.frames[0].pos[:, 0]
    period = float(x.max() - x.min()) + c.dp
    lo, hi = list(c.domain_min), list(c.domain_max)
    lo[0], hi[0] = float(x.min()) - 0.5 * c.dp, float(x.min()) - 0.5 * c.dp + period
    scene.constants = dataclasses.replace(
        c, periodic=((period, 0.0, 0.0),), domain_min=tuple(lo), domain_max=tuple(hi)
    )
    return scene


def _run(scene, neighbours=None, discontinuities=None, stages=None):
    settings = Settings().update(
        {"neighbours": neighbours or {}, "discontinuities": discontinuities or {}}
    )
    timeline = FramesTimeline(scene.frames)
    ctx = PartContext(scene.frames[0], scene.constants, settings, timeline=timeline)
    return run_stages(ctx, plan(stages))


def _same_bits(a, b) -> bool:
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("method", ["step", "paper"])
def test_chunked_run_is_bit_identical_to_the_whole_lists(periodic_tank, method):
    disc = {"method": method}
    whole = _run(periodic_tank, discontinuities=disc)
    assert not isinstance(whole.results["neighbours"], NeighbourBlocks)
    # the period takes part: some wall particle sees one across it
    nb = whole.results["neighbours"]
    pos = periodic_tank.frames[0].pos
    rows = nb.rows()
    assert np.any(np.abs(pos[nb.centres[rows], 0] - pos[nb.indices, 0]) > 0.5)
    chunked = _run(periodic_tank, neighbours={"chunk_entries": 900}, discontinuities=disc)
    blocks = chunked.results["neighbours"]
    assert isinstance(blocks, NeighbourBlocks) and blocks.n_blocks > 20
    assert np.array_equal(blocks.counts, nb.counts)
    assert np.array_equal(blocks.centres, nb.centres)
    assert sorted(chunked.arrays) == sorted(whole.arrays) and len(whole.arrays) > 10
    for name, arr in whole.arrays.items():
        assert _same_bits(arr, chunked.arrays[name]), name
    assert chunked.stats.keys() == whole.stats.keys()
    for name, value in whole.stats.items():
        assert _same_bits(np.asarray(value), np.asarray(chunked.stats[name])), name
    assert chunked.tables.keys() == whole.tables.keys()
    for name, table in whole.tables.items():
        assert table.equals(chunked.tables[name]), name
    # one search of every block for all the stages (vorticity, discontinuities, movement's
    # full acceleration share one pass), then only the rows of the segmentwise acceleration:
    # not one search of every block a stage (issue 24: 3 x the lists at a million particles)
    computed = chunked.stats["n_selected"] + chunked.stats["n_control"]
    assert computed > 0
    assert blocks.rows_searched == blocks.n_centres + computed
    # the time of a stage's own functions in the shared pass is its own
    assert chunked.seconds["discontinuities"] > 0 and chunked.seconds["vorticity"] > 0
    # the detector's per-particle result too (breaks and their offsets)
    a, b = whole.results["discontinuities"], chunked.results["discontinuities"]
    if method == "step":  # a smooth synthetic flow: spikes, about no steps
        assert whole.stats["n_spikes"] > 0
        assert _same_bits(a.spike, b.spike)
        return
    assert whole.stats["n_disc"] > 10 and whole.stats["n_selected"] > 0
    for field in ("breaks", "break_offsets", "n_coeffs", "disc_status"):
        assert _same_bits(getattr(a, field), getattr(b, field)), field


def test_blocks_hold_at_most_the_budget(periodic_tank):
    ctx = _run(periodic_tank, neighbours={"chunk_entries": 5000}, stages=["neighbours"])
    blocks = ctx.results["neighbours"]
    per_block = np.add.reduceat(blocks.counts, blocks.bounds[:-1])
    assert per_block.max() <= 5000 and per_block.sum() == blocks.counts.sum()
    assert per_block.min() > 2500  # greedy: no block is left half empty but the last
    assert np.all(np.diff(blocks.bounds) > 0) and blocks.bounds[-1] == blocks.n_centres


def test_split_blocks():
    counts = np.array([3, 3, 3, 1, 7, 0, 2])
    assert split_blocks(counts, 7).tolist() == [0, 2, 4, 6, 7]
    assert split_blocks(counts, 100).tolist() == [0, 7]
    assert split_blocks(np.zeros(0, dtype=np.int64), 5).tolist() == [0]
    with pytest.raises(SettingsError, match="one fluid particle alone has 7 neighbours"):
        split_blocks(counts, 6)


def test_options_that_need_every_sequence_are_refused_in_blocks(periodic_tank):
    for disc in ({"sigma": "pooled"}, {"fdr_quantile": "calibrated"}):
        disc["method"] = "paper"
        with pytest.raises(SettingsError, match="needs every sequence of the part at once"):
            _run(periodic_tank, {"chunk_entries": 900}, disc, ["discontinuities"])
        # held whole, the same options run
        _run(periodic_tank, {}, disc, ["discontinuities"])


def test_clear_errors_when_nothing_fits(periodic_tank):
    frame = periodic_tank.frames[0]
    # the per-particle arrays alone are over the limit
    with pytest.raises(SettingsError, match="per-particle arrays of this part"):
        _run(periodic_tank, {"memory_limit_gib": 1e-6}, stages=["neighbours"])
    # one particle's list is over the block budget
    most = int(np.diff(find_neighbours(frame.pos, 2 * periodic_tank.constants.h).offsets).max())
    with pytest.raises(SettingsError, match="one fluid particle alone"):
        _run(periodic_tank, {"chunk_entries": 5}, stages=["neighbours"])
    assert most > 5


def test_chunk_entries_option():
    with pytest.raises(SettingsError, match="chunk_entries"):
        type(Settings().neighbours)(chunk_entries=-1).validate()


def test_lists_over_the_budget_are_counted_once(periodic_tank, monkeypatch):
    """The search's BudgetError carries its exact count, which the stage's blocks then use
    (not a second count pass: 2.4 s of CPU at a million 3D particles, issue 24)."""
    import dsph_post.stages.neighbours as stage
    from dsph_post.sph.neighbours import BudgetError

    calls = []
    real = stage.count_neighbours
    monkeypatch.setattr(stage, "count_neighbours", lambda *a, **k: calls.append(1) or real(*a, **k))
    ctx = _run(periodic_tank, neighbours={"chunk_entries": 900}, stages=["neighbours"])
    blocks = ctx.results["neighbours"]
    assert isinstance(blocks, NeighbourBlocks) and blocks.n_blocks > 20 and calls == []
    fr, c = periodic_tank.frames[0], periodic_tank.constants
    where = dict(dim=c.dim, periodic=c.periodic, domain_min=c.domain_min, domain_max=c.domain_max)
    centres = np.flatnonzero(fr.fluid)
    counted = count_neighbours(fr.pos, 2 * c.h, centres, **where)
    assert np.array_equal(blocks.counts, counted)
    with pytest.raises(BudgetError) as err:
        find_neighbours(fr.pos, 2 * c.h, centres, idp=fr.idp, memory_limit=1000.0, **where)
    assert err.value.counts.dtype == np.int64 and np.array_equal(err.value.counts, counted)


def test_period_shorter_than_two_supports(periodic_tank):
    """A particle seen directly and through an image is counted twice by the first pass."""
    frame, c = periodic_tank.frames[0], periodic_tank.constants
    x0 = float(np.median(frame.pos[frame.fluid, 0])) - 0.5 * c.dp
    period = 4 * c.dp  # between the support (2.6 dp) and two supports
    keep = (frame.pos[:, 0] >= x0) & (frame.pos[:, 0] < x0 + period)
    per_particle = ("idp", "pos", "vel", "rho", "press", "mass", "ptype", "mk")
    strip = dataclasses.replace(
        frame,
        **{k: getattr(frame, k)[keep] for k in per_particle if getattr(frame, k) is not None},
        extra={k: v[keep] for k, v in frame.extra.items()},
    )
    lo, hi = list(c.domain_min), list(c.domain_max)
    lo[0], hi[0] = x0, x0 + period
    const = dataclasses.replace(
        c, periodic=((period, 0.0, 0.0),), domain_min=tuple(lo), domain_max=tuple(hi)
    )
    scene = dataclasses.replace(periodic_tank, frames=[strip, strip], constants=const)
    stages = ["discontinuities", "vorticity"]
    whole = _run(scene, stages=stages)
    chunked = _run(scene, neighbours={"chunk_entries": 100}, stages=stages)
    nb, blocks = whole.results["neighbours"], chunked.results["neighbours"]
    first_pass = count_neighbours(strip.pos, 2 * c.h, nb.centres, dim=2, periodic=const.periodic)
    assert first_pass.sum() > nb.indices.size  # images of the same particle were merged
    assert isinstance(blocks, NeighbourBlocks)
    assert np.array_equal(blocks.counts, nb.counts)
    for name, arr in whole.arrays.items():
        assert _same_bits(arr, chunked.arrays[name]), name


def test_the_sequence_plot_reads_one_particle_of_a_part_in_blocks():
    """``plot sequence`` on a part processed in blocks: that particle's own list, the same."""
    from dsph_post.plots import sequence_of

    scene = scene_sloshing(dp=0.01, parts=1, seed=2)
    frame, const = scene.frames[0], scene.constants
    whole = run_stages(PartContext(frame, const, Settings()), plan(["sequences"]))
    settings = Settings()
    settings.neighbours.chunk_entries = 700
    blocks = run_stages(PartContext(frame, const, settings), plan(["sequences"]))
    assert blocks.results["sequences"] is None and blocks.results["neighbours"].n_blocks > 1
    for c in (0, 17, whole.results["neighbours"].n_centres - 1):
        np.testing.assert_array_equal(sequence_of(blocks, c), sequence_of(whole, c))


def test_parts_computed_at_once_share_the_default_limit():
    """``--jobs N`` workers each get 1/N of the default limit; an explicit one is per part."""
    from dsph_post.sph.neighbours import default_memory_limit
    from dsph_post.stages.neighbours import _budget

    opts = Settings().neighbours
    alone, _ = _budget(opts, 1000)
    shared, _ = _budget(opts, 1000, sharing=4)
    assert alone == default_memory_limit() and shared == alone / 4
    opts.memory_limit_gib = 2.0
    assert _budget(opts, 1000, sharing=4)[0] == 2 * 2**30


def _seq_sum(ctx, lists, rows):
    """One block's rows, their sequences' sums and how many blocks were seen (a list)."""
    seq = ctx.of_block("sequences", lists)
    sums = np.add.reduceat(seq, lists.offsets[:-1]) if seq.size else np.zeros(0)
    return rows, np.where(np.diff(lists.offsets) > 0, sums, 0.0)


def _summing(ctx):
    from dsph_post.stages import StageOutput

    parts = ctx.blocks(lambda lists, rows: _seq_sum(ctx, lists, rows))
    rows = [p[0] for p in parts]
    assert rows[0].start == 0 and rows[-1].stop == ctx.results["neighbours"].n_centres
    assert all(a.stop == b.start for a, b in zip(rows, rows[1:], strict=False))
    sums = np.concatenate([p[1] for p in parts])
    return StageOutput(result=(len(parts), sums))


def _whole_only(settings):
    return "seqsum.everything"


def test_the_runner_hands_a_stage_its_blocks_and_refuses_what_needs_them_whole(periodic_tank):
    """A stage reads lists and sequences from the runner (``ctx.blocks``, ``ctx.of_block``):
    one block when held whole, many in blocks, the same numbers; a stage's ``whole``
    option is refused in blocks only, with the budget's message."""
    from dsph_post.stages import Stage, register, unregister

    register(Stage("seqsum", ("sequences",), (), _summing))
    try:
        whole = _run(periodic_tank, stages=["seqsum"])
        chunked = _run(periodic_tank, neighbours={"chunk_entries": 900}, stages=["seqsum"])
    finally:
        unregister("seqsum")
    (n_whole, s_whole), (n_chunked, s_chunked) = whole.results["seqsum"], chunked.results["seqsum"]
    assert n_whole == 1 and n_chunked > 20
    assert chunked.results["sequences"] is None and whole.results["sequences"] is not None
    assert s_whole.size == periodic_tank.frames[0].fluid.sum() and np.any(s_whole != 0)
    assert _same_bits(s_whole, s_chunked)

    register(Stage("seqsum", ("sequences",), (), _summing, whole=_whole_only))
    try:
        assert _run(periodic_tank, stages=["seqsum"]).results["seqsum"][0] == 1
        with pytest.raises(SettingsError, match="seqsum.everything needs every sequence"):
            _run(periodic_tank, neighbours={"chunk_entries": 900}, stages=["seqsum"])
    finally:
        unregister("seqsum")
    with pytest.raises(SettingsError, match="a run or a block function"):
        Stage("neither", (), ())
