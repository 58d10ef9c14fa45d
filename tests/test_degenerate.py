"""The ``degenerate`` status uses a robust sequence scale (issue 13; METHOD.md section 3.4).

``sigma <= 1e-12 x scale`` makes a sequence ``degenerate`` (not tested). With the scale
``max |s|`` one particle at 1e26 Pa made each of its 22 neighbours degenerate although
their own noise level was normal; the scale is now the median ``|s|`` of the sequence.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dsph_post.settings import Settings
from dsph_post.stages import PartContext, plan, run_stages
from dsph_post.synth.scenes import scene_pressure_step
from dsph_post.wavelets import fdr


def csr(seqs):
    offsets = np.concatenate([[0], np.cumsum([len(s) for s in seqs])]).astype(np.int64)
    return np.concatenate([np.asarray(s, float) for s in seqs]), offsets


@pytest.mark.parametrize("backend", sorted(fdr.BACKENDS))
@pytest.mark.parametrize("where", [0, 7, 21])
def test_one_extreme_value_does_not_make_a_sequence_degenerate(backend, where):
    rng = np.random.default_rng(5)
    normal = 100.0 + rng.normal(0.0, 1.0, 22)
    extreme = normal.copy()
    extreme[where] = 1e26
    res = fdr.BACKENDS[backend](*csr([normal, extreme]))
    assert res.disc_status.tolist() == [fdr.OK, fdr.OK]
    assert np.isfinite(res.disc_sigma).all()
    # the extreme value is a jump the detector sees
    assert res.disc_count[1] >= 1


@pytest.mark.parametrize("backend", sorted(fdr.BACKENDS))
def test_constant_sequences_stay_degenerate(backend):
    seqs = [
        np.full(20, 3.5),  # constant
        np.zeros(16),  # all zero
        np.r_[np.full(10, 2.0), np.full(10, 5.0)],  # two-valued (noise is round-off)
        np.r_[np.full(21, 7.0), 1e26],  # constant but for one extreme value: no noise
    ]
    res = fdr.BACKENDS[backend](*csr(seqs))
    assert res.disc_status.tolist() == [fdr.DEGENERATE] * 4
    assert res.disc_count.tolist() == [0] * 4


def test_fast_and_reference_agree_with_extremes():
    rng = np.random.default_rng(11)
    seqs = []
    for k in range(300):
        s = rng.normal(10.0 ** rng.uniform(-3, 5), 1.0, rng.integers(8, 70))
        s[rng.integers(0, s.size, rng.integers(0, 3))] *= 10.0 ** rng.uniform(0, 26)
        if k % 7 == 0:
            s[:] = s[0]
        seqs.append(s)
    values, offsets = csr(seqs)
    for opts in ({}, {"sigma": "pooled"}, {"coefficients": "all"}):
        a = fdr.detect(values, offsets, **opts)
        b = fdr.detect_reference(values, offsets, **opts)
        for name in ("disc_status", "disc_count", "disc_first", "seq_len"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        np.testing.assert_array_equal(a.disc_sigma, b.disc_sigma)


def test_a_particle_at_1e26_pa_leaves_its_neighbours_tested():
    """The issue's reproduction: one fluid particle's pressure set to 1e26 Pa."""
    scene = scene_pressure_step(dp=0.005, parts=1, seed=3, jitter=0.05)
    frame, constants = scene.frames[0], scene.constants
    paper = Settings().update({"discontinuities": {"method": "paper"}})
    base = run_stages(PartContext(frame, constants, paper), plan(["discontinuities"]))
    fluid = np.nonzero(frame.fluid)[0]
    ok = fluid[base.arrays["disc_status"][fluid] == fdr.OK]
    victim = ok[ok.size // 2]
    press = frame.press.copy()
    press[victim] = 1e26
    hot = dataclasses.replace(frame, press=press)
    ctx = run_stages(PartContext(hot, constants, paper), plan(["discontinuities"]))
    status = ctx.arrays["disc_status"]
    neigh = ctx.results["neighbours"]
    row = int(np.nonzero(neigh.centres == victim)[0][0])
    around = neigh.indices[neigh.offsets[row] : neigh.offsets[row + 1]]
    around = around[hot.fluid[around]]
    assert around.size >= 10
    was_ok = around[base.arrays["disc_status"][around] == fdr.OK]
    assert was_ok.size >= 10
    # each neighbour still tested, and the extreme pressure is a discontinuity it sees
    assert (status[was_ok] == fdr.OK).all(), np.bincount(status[was_ok])
    assert (ctx.arrays["disc_count"][was_ok] >= 1).all()
    assert status[victim] == fdr.OK
    # the step method (METHOD.md 3.0): one neighbour far off the others is a spike, not a
    # break; the neighbours stay tested
    step = run_stages(PartContext(hot, constants, Settings()), plan(["discontinuities"]))
    assert (step.arrays["disc_status"][was_ok] == fdr.OK).all()
    assert (step.arrays["disc_spikes"][was_ok] >= 1).all()
