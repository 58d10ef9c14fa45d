"""Stage movement on scenes (issue 10 items 3, 4): selection, delta, reference movement, tables."""

from __future__ import annotations

import numpy as np
import pytest

from dsph_post.frame import FLUID
from dsph_post.settings import Settings
from dsph_post.sph import operators
from dsph_post.stages import PartContext, movement, plan, run_stages
from dsph_post.synth.scenes import SCENES
from dsph_post.timeline import FramesTimeline


@pytest.fixture(scope="module")
def sloshing():
    return SCENES["sloshing"](dp=0.008, parts=3, seed=1)


#: The scenes' flags are the paper detector's (the step method finds few steps in them).
PAPER = {"discontinuities": {"method": "paper"}}


def _run(scene, part=0, settings=None, timeline=True):
    tl = FramesTimeline(scene.frames, part) if timeline else None
    settings = settings or Settings().update(PAPER)
    ctx = PartContext(scene.frames[part], scene.constants, settings, timeline=tl)
    return run_stages(ctx, plan(["movement"]))


def test_selection_delta_and_reference_movement(sloshing, monkeypatch):
    asked = {}
    real = operators.segment_acceleration

    def spy(neigh, disc_first, *args, rows=None, **kw):
        asked["centres"] = neigh.centres[np.asarray(rows)].copy()
        return real(neigh, disc_first, *args, rows=rows, **kw)

    monkeypatch.setattr(movement, "segment_acceleration", spy)
    ctx = _run(sloshing)
    frame, nxt = sloshing.frames[0], sloshing.frames[1]
    neigh = ctx.results["neighbours"]
    centres = neigh.centres
    disc = ctx.arrays["disc_count"][centres]
    coherent = ctx.arrays["coherent"][centres]
    selected = (disc >= 1) & (coherent == 1)
    assert selected.any() and (~selected & (disc >= 1)).any()
    # the segmentwise sum is computed for the selected rows and their control, no other
    control = ctx.results["movement"].control
    assert control.size and not np.intersect1d(control, np.flatnonzero(selected)).size
    np.testing.assert_array_equal(
        asked["centres"], centres[np.sort(np.concatenate([np.flatnonzero(selected), control]))]
    )
    delta = ctx.arrays["movement_delta"][centres]
    rel = ctx.arrays["movement_rel"][centres]
    # without a discontinuity: exactly zero, and acc_segment is acc
    assert np.all(delta[disc == 0] == 0.0) and np.all(rel[disc == 0] == 0.0)
    np.testing.assert_array_equal(
        ctx.arrays["acc_segment"][centres][disc == 0], ctx.arrays["acc"][centres][disc == 0]
    )
    # discontinuous but not selected: not computed
    assert np.all(np.isnan(delta[~selected & (disc >= 1)]))
    # delta = 0.5 |a1 - a| dt^2 for the selected
    dt = nxt.time - frame.time
    a = ctx.arrays["acc"][centres][selected]
    a1 = ctx.arrays["acc_segment"][centres][selected]
    np.testing.assert_allclose(
        delta[selected], 0.5 * np.linalg.norm(a1 - a, axis=1) * dt**2, rtol=1e-12
    )
    # D from the next part by Idp (the frames are sorted by Idp, nobody leaves)
    moved = np.linalg.norm(nxt.pos[centres] - frame.pos[centres], axis=1)[selected]
    np.testing.assert_allclose(rel[selected], delta[selected] / moved, rtol=1e-12)
    assert ctx.stats["n_selected"] == int(selected.sum())
    assert ctx.stats["movement_dt"] == pytest.approx(dt)
    # boundary particles carry no movement
    walls = frame.ptype != FLUID
    assert np.all(np.isnan(ctx.arrays["movement_delta"][walls]))
    assert np.all(ctx.arrays["region"][walls] == movement.NOT_SELECTED)


def test_regions_and_histograms(sloshing):
    ctx = _run(sloshing)
    centres = ctx.results["neighbours"].centres
    region = ctx.arrays["region"][centres]
    z = sloshing.frames[0].pos[centres, 2]
    split = ctx.stats["split_height"]
    assert split == pytest.approx(np.median(z))
    sel = region != movement.NOT_SELECTED
    assert np.all((region[sel] == movement.UPPER) == (z[sel] >= split))
    hist = ctx.tables["movement_hist"]
    for name, code in (("lower", movement.LOWER), ("upper", movement.UPPER)):
        rows = hist[(hist.region == name) & (hist.histogram == "all")]
        assert rows["count"].sum() == int(np.count_nonzero(region == code))
        assert ctx.stats[f"n_selected_{name}"] == int(np.count_nonzero(region == code))
    # the default range holds the data: [0, p99] and the tail [p90, max] of the part's delta
    delta = ctx.arrays["movement_delta"][centres][sel]
    p90, p99, top = np.percentile(delta, [90, 99, 100])
    every = hist[hist.histogram == "all"]
    assert every.delta_lo.min() == 0.0 and every[np.isfinite(every.delta_hi)].delta_hi.max() == (
        pytest.approx(p99)
    )
    tail = hist[hist.histogram == "tail"]
    assert tail.delta_lo.min() == pytest.approx(p90)
    assert tail[np.isfinite(tail.delta_hi)].delta_hi.max() == pytest.approx(top)
    assert tail.loc[~np.isfinite(tail.delta_hi), "count"].sum() == 0  # the real tail, all of it
    assert every.loc[~np.isfinite(every.delta_hi), "count"].sum() == int(np.sum(delta > p99))
    # the paper's range stays an option
    fixed = _run(sloshing, settings=Settings().update({"movement": {"hist_range": "fixed"}}))
    tail = fixed.tables["movement_hist"]
    tail = tail[tail.histogram == "tail"]
    assert tail.delta_lo.min() == pytest.approx(1e-4)
    assert tail[np.isfinite(tail.delta_hi)].delta_hi.max() == pytest.approx(2e-4)


def test_every_discontinuity_option_selects_more(sloshing):
    paper = _run(sloshing).stats["n_selected"]
    every = _run(
        sloshing,
        settings=Settings().update({**PAPER, "movement": {"select": "discontinuous"}}),
    )
    assert every.stats["n_selected"] == every.stats["n_disc"] > paper


def test_last_part_uses_the_previous_interval_and_the_speed(sloshing):
    ctx = _run(sloshing, part=2)
    frames = sloshing.frames
    assert ctx.stats["movement_dt"] == pytest.approx(frames[2].time - frames[1].time)
    assert ctx.stats["movement_next_part"] == -1
    centres = ctx.results["neighbours"].centres
    sel = ctx.arrays["region"][centres] != movement.NOT_SELECTED
    speed = np.linalg.norm(frames[2].vel[centres], axis=1)[sel] * ctx.stats["movement_dt"]
    rel = ctx.arrays["movement_rel"][centres][sel]
    delta = ctx.arrays["movement_delta"][centres][sel]
    np.testing.assert_allclose(rel, delta / speed, rtol=1e-12)


def test_a_lone_frame_has_no_movement_and_says_so():
    scene = SCENES["sloshing"](dp=0.008, parts=2, seed=1)
    ctx = _run(scene, timeline=False)
    assert np.all(np.isnan(ctx.arrays["movement_delta"]))
    assert np.all(ctx.arrays["region"] == movement.NOT_SELECTED)
    assert any("a lone frame has no next part" in note for note in scene.frames[0].notes)


def test_times_that_do_not_increase_leave_movement_uncomputed_with_a_note():
    scene = SCENES["sloshing"](dp=0.008, parts=2, seed=1)

    class Stuck(FramesTimeline):
        def time(self, part):
            return self.frames[0].time  # the next part at the same time

    ctx = PartContext(scene.frames[0], scene.constants, Settings(), timeline=Stuck(scene.frames))
    ctx = run_stages(ctx, plan(["movement"]))
    assert np.all(np.isnan(ctx.arrays["movement_delta"]))
    assert any("part times must increase" in note for note in scene.frames[0].notes)


def test_min_image_folds_a_move_across_the_period():
    d = np.array([[2.99, 0.0, 0.01], [0.01, 0.0, 0.0]])
    out = movement._min_image(d, ((3.0, 0.0, 0.0),), 2)
    np.testing.assert_allclose(out, [[-0.01, 0.0, 0.01], [0.01, 0.0, 0.0]])


def test_a_run_of_one_part_has_no_movement_but_keeps_its_other_results():
    scene = SCENES["sloshing"](dp=0.008, parts=1, seed=1)
    ctx = _run(scene)
    assert np.all(np.isnan(ctx.arrays["movement_delta"]))
    assert any("movement not computed" in note for note in scene.frames[0].notes)
    assert ctx.stats["n_disc"] >= 0 and "coherent" in ctx.arrays


def test_particles_collapsed_onto_a_point_have_no_segment_and_no_warning():
    """A break between coincident neighbours gives h1 = 0: NaN, counted, noted, no warning."""
    import dataclasses
    import warnings

    scene = SCENES["sloshing"](dp=0.004, parts=2, seed=0)
    frames = []
    for frame in scene.frames:
        pos = frame.pos.copy()
        fluid = np.flatnonzero(frame.fluid)
        mid = fluid.size // 2
        pos[fluid[mid : mid + 800]] = pos[fluid[mid]]  # 800 particles on one point
        frames.append(dataclasses.replace(frame, pos=pos, notes=[]))
    scene = dataclasses.replace(scene, frames=frames)
    settings = Settings()
    settings.movement.select = "discontinuous"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ctx = _run(scene, settings=settings)
    undefined = ctx.stats["n_segment_undefined"]
    assert undefined > 0
    (note,) = [n for n in ctx.frame.notes if "h1 = 0" in n]
    assert note.startswith(f"movement of part 0: {undefined} selected particles")
    neigh, disc = ctx.results["neighbours"], ctx.results["discontinuities"]
    rows, h1 = operators.segment_h(neigh, disc.disc_first)
    zero = rows[np.isnan(h1) & (disc.disc_first[rows] >= 1)]
    assert zero.size == undefined
    delta = ctx.arrays["movement_delta"][neigh.centres]
    assert np.all(np.isnan(delta[zero])) and np.all(np.isfinite(ctx.arrays["acc"][neigh.centres]))
    # the reference loop leaves the same rows undefined
    common = movement.momentum_inputs(ctx)
    sample = np.concatenate([zero[:5], rows[np.isfinite(h1)][:5]])
    fast, _ = operators.segment_acceleration(neigh, disc.disc_first, rows=sample, **common)
    ref, _ = operators.segment_acceleration_reference(neigh, disc.disc_first, rows=sample, **common)
    np.testing.assert_array_equal(np.isnan(fast), np.isnan(ref))
    np.testing.assert_allclose(fast[5:], ref[5:], rtol=1e-9, atol=1e-12)


def _bands_and_regions(ctx):
    disc = ctx.results["discontinuities"]
    res = ctx.results["movement"]
    return disc, res, movement.length_band(disc.seq_len)


def test_the_control_is_unflagged_in_the_same_region_and_band(sloshing):
    ctx = _run(sloshing)
    disc, res, band = _bands_and_regions(ctx)
    assert res.selected.size and res.control.size
    control, cut = res.control, res.control_cut
    # the stage returns its control sorted by row; re-derive the pairing from the draw
    drawn, drawn_cut, matched = movement.control_particles(
        res.selected, disc.disc_count == 0, res.region, disc.seq_len, disc.disc_first, 0
    )
    order = np.argsort(drawn)
    np.testing.assert_array_equal(drawn[order], control)
    np.testing.assert_array_equal(drawn_cut[order], cut)
    sel = res.selected[matched]
    assert np.all(disc.disc_count[drawn] == 0)  # unflagged
    assert np.unique(drawn).size == drawn.size  # distinct
    np.testing.assert_array_equal(res.region[drawn], res.region[sel])  # same region
    np.testing.assert_array_equal(band[drawn], band[sel])  # same sequence-length band
    # cut at the same relative rank, inside the sequence
    rel_sel = disc.disc_first[sel] / disc.seq_len[sel]
    assert np.all(np.abs(drawn_cut / disc.seq_len[drawn] - rel_sel) <= 0.5 / disc.seq_len[drawn])
    assert np.all((drawn_cut >= 1) & (drawn_cut <= disc.seq_len[drawn] - 1))
    # the summary has both medians per region and their ratio
    for name in ("lower", "upper"):
        ratio = ctx.stats[f"delta_ratio_{name}"]
        want = ctx.stats[f"delta_median_{name}"] / ctx.stats[f"control_delta_median_{name}"]
        assert ratio == pytest.approx(want)
    assert ctx.stats["n_control"] == control.size
    # seeded: the same draw again, another with another seed
    again = _run(sloshing)
    np.testing.assert_array_equal(again.results["movement"].control, control)
    other = _run(sloshing, settings=Settings().update({"movement": {"control_seed": 7}}))
    assert not np.array_equal(other.results["movement"].control, control)


def test_control_particles_against_the_reference():
    rng = np.random.default_rng(3)
    n = 400
    seq_len = rng.integers(8, 40, n)
    region = rng.integers(0, 2, n)
    flagged = rng.random(n) < 0.2
    disc_first = np.where(flagged, rng.integers(1, 7, n), 0)
    selected = np.flatnonzero(flagged)
    control, cut, matched = movement.control_particles(
        selected, ~flagged, region, seq_len, disc_first, seed=1
    )
    ref = movement.control_particles_reference(selected, ~flagged, region, seq_len, disc_first)
    assert np.unique(control).size == control.size
    for c, k, m in zip(control, cut, matched, strict=True):
        cands, cuts = ref[int(m)]
        assert int(c) in cands and cuts[cands.index(int(c))] == k
    # every selected particle whose group has candidates left is matched: a group matches
    # min(selected, candidates) of its particles
    keys = region * 1000 + movement.length_band(seq_len)
    for key in np.unique(keys[selected]):
        n_sel = int(np.sum(keys[selected] == key))
        n_cand = int(np.sum((keys == key) & ~flagged))
        assert int(np.sum(keys[selected[matched]] == key)) == min(n_sel, n_cand)


def test_segment_lists_of_the_computed_rows_alone_give_the_same_bits(sloshing):
    """The stage's segment 1 from the computed rows' lists == from the whole block's lists.

    ``segment_rows_reference`` takes the rows whose segmentwise acceleration is computed
    and ``_rows_result`` their spikes (found from the part's sequences) before the spikes
    are dropped; ``segment_rows`` (compiled) only their segment 1 and the entry after it.
    Both must give the whole block's result, row for row, bit for bit, for a block that
    starts after the first row.
    """
    from types import SimpleNamespace

    from dsph_post.detector.step import segment_lists

    ctx = _run(sloshing)
    neigh = ctx.results["neighbours"]
    common = movement.momentum_inputs(ctx)
    counts = neigh.counts
    rng = np.random.default_rng(3)
    spike = rng.random(int(neigh.offsets[-1])) < 0.05
    first = np.where(counts >= 3, rng.integers(1, np.maximum(counts - 1, 2)), 0)
    disc = SimpleNamespace(seq_len=counts, disc_first=first, spike=spike)
    part = slice(7, neigh.n_centres - 5)
    lo, hi = int(neigh.offsets[part.start]), int(neigh.offsets[part.stop])
    block, _ = neigh.take_rows(np.arange(part.start, part.stop))
    assert np.array_equal(block.indices, neigh.indices[lo:hi])
    mine = np.flatnonzero((first[part] >= 1) & (rng.random(block.n_centres) < 0.3))
    assert mine.size > 10 and spike[lo:hi].any()
    # before: the whole block loses its spikes, the rows computed among all
    seg, cut = segment_lists(block, disc, part, first[part])
    a_all, h_all = operators.segment_acceleration(seg, cut, rows=mine, **common)
    # now: the computed rows alone
    rows = part.start + mine
    seg1, cut1 = movement.segment_rows_reference(neigh, rows, disc, rows, first[rows])
    every = np.arange(mine.size)
    a_sub, h_sub = operators.segment_acceleration(seg1, cut1, rows=every, **common)
    assert np.array_equal(cut1, cut[mine])
    assert np.array_equal(a_sub, a_all, equal_nan=True)
    assert np.array_equal(h_sub, h_all, equal_nan=True)
    for t, c in enumerate(mine):  # the rows themselves, spikes dropped
        np.testing.assert_array_equal(seg1.of(t)[0], seg.of(c)[0])
    # compiled: segment 1 and the entry after it, from the part's lists and from a block's
    for lists, at in ((neigh, rows), (block, mine)):
        seg2, cut2 = movement.segment_rows(lists, at, disc, rows, first[rows])
        assert np.array_equal(cut2, cut[mine]) and cut2.dtype == cut1.dtype
        a_fast, h_fast = operators.segment_acceleration(seg2, cut2, rows=every, **common)
        assert a_fast.view(np.int64).tolist() == a_all.view(np.int64).tolist()
        assert h_fast.view(np.int64).tolist() == h_all.view(np.int64).tolist()
        for t, c in enumerate(mine):
            k = int(cut2[t])
            want = slice(0, k + 1 if k else 0)
            for got, ref in zip(seg2.of(t), seg.of(c), strict=True):
                np.testing.assert_array_equal(got, ref[want])
            np.testing.assert_array_equal(seg2.displacements_of(t), seg.displacements_of(c)[want])
    # without spikes (the paper detector's result): the rows' first entries as they are
    plain = SimpleNamespace(seq_len=counts, disc_first=first)
    seg3, cut3 = movement.segment_rows(neigh, rows, plain, rows, first[rows])
    assert np.array_equal(cut3, first[rows])
    for t, c in enumerate(rows):
        np.testing.assert_array_equal(seg3.of(t)[0], neigh.of(c)[0][: first[c] + 1])


def test_a_segment_without_an_entry_after_it_is_refused_as_by_the_reference(sloshing):
    """Every entry after segment 1 a spike: h1 has no far side; both paths raise the same."""
    from types import SimpleNamespace

    from dsph_post.errors import SettingsError

    ctx = _run(sloshing)
    neigh = ctx.results["neighbours"]
    counts = neigh.counts
    row = int(np.flatnonzero(counts >= 4)[0])
    spike = np.zeros(int(neigh.offsets[-1]), bool)
    spike[neigh.offsets[row] + 2 : neigh.offsets[row + 1]] = True
    first = np.zeros(counts.size, np.int64)
    first[row] = 2
    disc = SimpleNamespace(seq_len=counts, disc_first=first, spike=spike)
    rows = np.array([row])
    common = movement.momentum_inputs(ctx)
    messages = []
    for fn in (movement.segment_rows, movement.segment_rows_reference):
        seg, cut = fn(neigh, rows, disc, rows, first[rows])
        with pytest.raises(SettingsError) as err:
            operators.segment_acceleration(seg, cut, rows=np.arange(1), **common)
        messages.append(str(err.value))
    assert messages[0] == messages[1] and "segment 1 must end before the last one" in messages[0]


def test_the_controls_order_is_lexsorts():
    """``_order`` (a sort of the draws, then a radix sort of the groups) == ``np.lexsort``."""
    rng = np.random.default_rng(11)
    for n in (0, 1, 2, 17, 500, 14_902):
        region = rng.integers(0, 2, n)
        band = rng.integers(-1, 30, n)
        key = region * (1 << 32) + band
        group = region * 31 + band + 1
        for draw in (rng.random(n), rng.integers(0, 4, n) / 4.0):  # the second has ties
            assert np.array_equal(movement._order(key, group, draw), np.lexsort((draw, key)))
