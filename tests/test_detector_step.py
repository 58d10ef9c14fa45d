"""The ``step`` detector (METHOD.md 3.1) and the ``method`` switch of the discontinuities stage.

- ``method = "paper"`` gives the arrays of the code before the switch, bit for bit (digests
  computed with the old code on the real v5.0 run, parts 0, 10 and 20);
- the compiled kernel agrees with the plain per-particle reference;
- a spike is not a break; a step is found where it is.
"""

from __future__ import annotations

import hashlib
import logging

import numpy as np
import pytest

from dsph_post.batch import process_part
from dsph_post.detector import step
from dsph_post.errors import SettingsError
from dsph_post.frame import FLUID
from dsph_post.io.discover import discover
from dsph_post.settings import Settings
from dsph_post.stages import plan

#: sha256 of the paper detector's arrays and breaks on the v5.0 run, computed with the code
#: of main at 5f82060 (before ``method`` existed) by the same function as below.
PAPER_DIGESTS = {
    0: "4a3864b4fc8e83a601bc10a8d582f67e1fbaadfd653b6b1b3516835aaa27c06a",
    10: "77a4f9198921b643ed91ec9c90f7c50890ade897fe899b2233fb7ba08a794812",
    20: "6c7def5f6230c3da33e8fe515b17379c108ffe03beaf0e5196134892918710ee",
}
NAMES = ("seq_len", "disc_count", "disc_first", "disc_status", "disc_sigma", "disc_threshold")


def digest(ctx) -> str:
    h = hashlib.sha256()
    for name in NAMES:
        a = np.ascontiguousarray(ctx.arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(a.tobytes())
    res = ctx.results["discontinuities"]
    h.update(res.break_offsets.astype(np.int64).tobytes())
    h.update(res.breaks.astype(np.int64).tobytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def part10(run2d):
    logging.disable(logging.WARNING)
    run = discover(run2d)
    entry = run.select("10")[0]
    try:
        yield run, entry
    finally:
        logging.disable(logging.NOTSET)


@pytest.mark.slow
@pytest.mark.realdata
def test_paper_method_is_bit_identical_to_before(part10):
    run, entry = part10
    settings = Settings()
    settings.discontinuities.method = "paper"
    ctx = process_part(run, entry, settings, plan(["discontinuities"]))
    assert digest(ctx) == PAPER_DIGESTS[10]
    assert ctx.stats["disc_method"] == "paper"
    assert np.all(np.isnan(ctx.arrays["disc_pvalue"]))


@pytest.mark.realdata
def test_step_is_the_default_and_differs(part10):
    run, entry = part10
    ctx = process_part(run, entry, Settings(), plan(["discontinuities"]))
    assert ctx.stats["disc_method"] == "step"
    assert digest(ctx) != PAPER_DIGESTS[10]
    fluid = ctx.frame.ptype == FLUID
    p = ctx.arrays["disc_pvalue"][fluid]
    tested = ctx.arrays["disc_status"][fluid] == 0
    assert np.all((p[tested] > 0) & (p[tested] <= 1))
    flagged = ctx.arrays["disc_count"][fluid] >= 1
    assert np.all(p[flagged] <= Settings().discontinuities.level)
    for region in ("wall", "surface", "interior"):
        assert f"pct_disc_{region}" in ctx.stats
    assert ctx.stats["n_wall"] + ctx.stats["n_surface"] + ctx.stats["n_interior"] == fluid.sum()


@pytest.mark.slow
@pytest.mark.realdata
def test_compiled_equals_reference_on_a_real_part(part10):
    run, entry = part10
    ctx = process_part(run, entry, Settings(), plan(["sequences"]))
    nb = ctx.results["neighbours"]
    s = ctx.results["sequences"]
    fl = ctx.frame.ptype[nb.indices] == FLUID
    rows = 700
    end = nb.offsets[rows]
    args = (s[:end], nb.offsets[: rows + 1], nb.displacements[:end], fl[:end])
    for fit in ("linear", "quadratic"):
        a = step.detect(*args, fit=fit, floor=0.0)
        b = step.detect_reference(*args, fit=fit, floor=0.0)
        for name in ("disc_count", "disc_first", "disc_status", "disc_spikes", "spike"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        for name in ("disc_pvalue", "draws"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        for name in ("disc_stat", "disc_step", "disc_sigma", "gradient"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-9)
        assert (a.disc_status == 0).sum() > 600 and a.disc_spikes.any()
        # the plain CUSUM (huber = 0; the default clips at 6 scales): the same agreement,
        # and other statistics than the default
        h = step.detect(*args, fit=fit, floor=0.0, huber=0.0)
        g = step.detect_reference(*args, fit=fit, floor=0.0, huber=0.0)
        for name in ("disc_count", "disc_first", "disc_status", "disc_pvalue", "draws"):
            np.testing.assert_array_equal(getattr(h, name), getattr(g, name), err_msg=name)
        np.testing.assert_allclose(h.disc_stat, g.disc_stat, rtol=1e-9)
        np.testing.assert_allclose(h.disc_step, g.disc_step, rtol=1e-9)
        assert not np.array_equal(h.disc_stat, a.disc_stat, equal_nan=True)
        # the threaded kernel (blocks of rows over numba's threads) gives the same bits
        c = step.detect(*args, fit=fit, floor=0.0, parallel=True)
        d = step.detect(*args, fit=fit, floor=0.0, parallel=False)
        for name in ("disc_count", "disc_first", "disc_status", "disc_spikes", "spike", "draws"):
            np.testing.assert_array_equal(getattr(c, name), getattr(a, name), err_msg=name)
            np.testing.assert_array_equal(getattr(d, name), getattr(a, name), err_msg=name)
        for name in ("disc_stat", "disc_step", "disc_sigma", "disc_pvalue", "gradient"):
            np.testing.assert_array_equal(getattr(c, name), getattr(a, name), err_msg=name)
            np.testing.assert_array_equal(getattr(d, name), getattr(a, name), err_msg=name)


def _scene(n_rows, length, rng, step_at=None, size=0.0, spike_at=None, spike=0.0):
    """Rows of noise on a linear trend in r (the fit removes it), a step or a spike added."""
    r = rng.normal(size=(n_rows, length, 3))
    dist = np.sort(np.linalg.norm(r, axis=2), axis=1)
    r *= (dist / np.linalg.norm(r, axis=2))[..., None]
    s = 5.0 + r @ np.array([0.3, -0.2, 0.1]) + rng.normal(size=(n_rows, length))
    if step_at is not None:
        s[:, step_at:] += size
    if spike_at is not None:
        s[:, spike_at] += spike
    offsets = np.arange(n_rows + 1) * length
    return s.ravel(), offsets, r.reshape(-1, 3)


def test_a_step_is_found_where_it_is():
    rng = np.random.default_rng(5)
    s, off, r = _scene(200, 60, rng, step_at=25, size=4.0)
    res = step.detect(s, off, r, floor=0.0)
    assert res.fraction_flagged() > 0.95
    assert np.mean(np.abs(res.disc_first[res.flagged] - 25) <= 2) > 0.9
    assert np.median(res.disc_step[res.flagged]) == pytest.approx(4.0, rel=0.15)


def test_a_spike_is_not_a_break():
    """One neighbour 50 noise sds off the others: a spike, counted, never a break or a cut."""
    rng = np.random.default_rng(6)
    s, off, r = _scene(400, 40, rng, spike_at=12, spike=50.0)
    res = step.detect(s, off, r, floor=0.0)
    assert np.all(res.disc_spikes == 1)
    assert np.all(res.spike.reshape(400, 40)[:, 12])
    assert res.spike.sum() == 400
    # the rest is noise: flags at about the test level, never at the spike
    assert res.fraction_flagged() < 0.03
    assert not np.any(res.disc_first[res.flagged] == 12)
    # without the spike rule the spike stays in the test: not counted, and still rarely a
    # break, since the permutation null moves the one outlier to every rank alike
    none = step.detect(s, off, r, floor=0.0, max_spikes=0)
    assert np.all(none.disc_spikes == 0)
    assert none.fraction_flagged() < 0.05


def test_floor_and_options():
    rng = np.random.default_rng(7)
    s, off, r = _scene(100, 60, rng, step_at=30, size=4.0)
    assert step.detect(s, off, r, floor=0.0).fraction_flagged() > 0.9
    assert step.detect(s, off, r, floor=10.0).fraction_flagged() == 0.0
    with pytest.raises(SettingsError, match="level"):
        step.detect(s, off, r, level=1.5)
    with pytest.raises(SettingsError, match="displacements"):
        step.detect(s, off, r[:-1])
    with pytest.raises(SettingsError, match="method"):
        Settings().update({"discontinuities": {"method": "wavelet"}}).validate()


def test_segment_lists_drop_spikes_and_recount_the_cut():
    """The movement stage's segment 1 without spikes: entries gone, disc_first recounted."""
    from dsph_post.sph.neighbours import Neighbours

    rng = np.random.default_rng(8)
    s, off, r = _scene(3, 40, rng, step_at=25, size=8.0, spike_at=12, spike=80.0)
    res = step.detect(s, off, r, floor=0.0)
    assert np.all(res.disc_spikes == 1) and np.all(np.abs(res.disc_first - 25) <= 2)
    lists = Neighbours(
        offsets=off,
        indices=np.arange(s.size),
        distances=np.linalg.norm(r, axis=1),
        centres=np.arange(3),
        displacements=r,
    )
    seg, first = step.segment_lists(lists, res, slice(0, 3))
    assert seg.offsets.tolist() == [0, 39, 78, 117]
    assert np.array_equal(first, res.disc_first - 1)  # the spike (rank 13) precedes the cut
    assert not np.isin(12 + off[:-1], seg.indices).any()
    # the second block only: its entries start after the first row's
    seg2, first2 = step.segment_lists(
        Neighbours(
            offsets=off[1:] - off[1],
            indices=lists.indices[off[1] :],
            distances=lists.distances[off[1] :],
            centres=np.arange(2),
            displacements=r[off[1] :],
        ),
        res,
        slice(1, 3),
    )
    assert seg2.offsets.tolist() == [0, 39, 78]
    assert np.array_equal(first2, res.disc_first[1:] - 1)


def test_permutation_tables_are_the_reference_permutations():
    """The kernel's tables (first permutations one after another, the rest transposed for
    the lanes, padded) hold the reference's permutations, fixed by the seed and m alone."""
    from dsph_post.detector import _numba_step as k

    kmin = step.KMIN
    for draws in (99, 999):
        opts = step._options(0.01, "linear", kmin, 6.0, 0, draws)
        ms = np.array([8, 19, 150])
        tab_off, tab = step._tables(ms, opts)
        lanes = k.table_width(draws) - k.FIRST
        for m in ms:
            n = m - kmin
            ref = step._reference_table(m, kmin, draws)
            t = tab[tab_off[m] : tab_off[m] + n * (k.FIRST + lanes)].astype(np.int64)
            first = t[: k.FIRST * n].reshape(k.FIRST, n)
            rest = t[k.FIRST * n :].reshape(n, lanes).T[: draws - k.FIRST]
            np.testing.assert_array_equal(np.concatenate([first, rest]), ref)
            # each a prefix of a permutation: distinct entries of 0 .. m - 1
            assert np.all(np.sort(ref, axis=1)[:, 1:] > np.sort(ref, axis=1)[:, :-1])
            assert ref.min() >= 0 and ref.max() < m
        assert len({tuple(p) for p in step._reference_table(19, kmin, draws)}) == draws


def test_rows_longer_than_a_table_agree_with_the_reference():
    """Rows of more than TABLE_MAX_M kept entries generate the same permutations per row."""
    from dsph_post.detector import _numba_step as k

    rng = np.random.default_rng(9)
    length = k.TABLE_MAX_M + 8
    s, off, r = _scene(4, length, rng)
    s[length + length // 2 : 2 * length] += 0.4  # row 1: a step, significant or nearly
    a = step.detect(s, off, r, floor=0.0)
    b = step.detect_reference(s, off, r, floor=0.0)
    for name in ("disc_count", "disc_first", "disc_pvalue", "draws"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.draws.max() > 3  # past the first permutations
