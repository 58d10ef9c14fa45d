"""The calibrated null (``fdr_quantile="calibrated"``) and the per-region / per-band stats."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import pywt

from dsph_post.batch import process_part
from dsph_post.errors import SettingsError
from dsph_post.frame import FLUID
from dsph_post.io.discover import discover
from dsph_post.settings import Settings
from dsph_post.sph.neighbours import Neighbours
from dsph_post.stages import plan
from dsph_post.stages.discontinuities import (
    BANDS,
    near_boundary,
    near_boundary_reference,
    region_band_stats,
)
from dsph_post.wavelets import fdr

Q = 0.025


def null_frame(length, n_seq, dof, seed, step=0.0, share=0.0):
    """``n_seq`` sequences: a cosine plus noise whose inside coif1 details are iid Student-t
    (``dof`` 0: Gaussian) with MAD sigma 1; a fraction ``share`` carries a ``step``-sigma
    jump. Returns values, offsets and the true break of each sequence (0: none)."""
    rng = np.random.default_rng(seed)
    n = 1 << int(np.ceil(np.log2(length)))
    shape = (n_seq, n // 2)
    if dof:
        d = rng.standard_t(dof, shape) / (np.median(np.abs(rng.standard_t(dof, 10**6))) / 0.6745)
    else:
        d = rng.standard_normal(shape)
    noise = pywt.idwt(np.zeros(shape), d, fdr.WAVELET, mode="periodization", axis=-1)
    t = np.arange(length)
    x = 3.0 * np.cos(2 * np.pi * t / length + rng.uniform(0, 2 * np.pi, (n_seq, 1)))
    x = x + noise[:, :length]
    truth = np.zeros(n_seq, dtype=np.int64)
    jumps = rng.random(n_seq) < share
    truth[jumps] = rng.integers(3, length - 2, jumps.sum())
    x[jumps] += step * (t[None, :] >= truth[jumps, None])
    return x.reshape(-1), np.arange(n_seq + 1, dtype=np.int64) * length, truth


@pytest.mark.parametrize("length", [20, 150])
@pytest.mark.parametrize("sigma", ["particle", "pooled"])
@pytest.mark.parametrize("dof", [3, 5])
def test_calibrated_false_alarm_rate_on_heavy_tailed_null(length, sigma, dof):
    """Within 0.5 q .. 2 q where the normal null's rate is many times q."""
    values, offsets, _ = null_frame(length, 4000, dof, seed=100 + length + dof)
    cal = fdr.detect(values, offsets, sigma=sigma, fdr_quantile="calibrated")
    assert 0.5 * Q <= cal.fraction_flagged() <= 2 * Q
    assert 1.5 <= cal.null.dof <= 2 * dof
    default = fdr.detect(values, offsets, sigma=sigma)
    assert default.fraction_flagged() > 4 * Q


@pytest.mark.parametrize("length", [20, 150])
def test_calibrated_gaussian_null_and_recall(length):
    """Gaussian noise: nominal rate (the per-particle median's 7-11% excess is removed) and a
    16-sigma step in 10% of the sequences is still found: 0.64 at L = 20 (m = 8, where the
    per-particle median needs a factor 1.3 on the thresholds), > 0.9 at L = 150."""
    values, offsets, _ = null_frame(length, 4000, 0, seed=7 + length)
    cal = fdr.detect(values, offsets, fdr_quantile="calibrated")
    assert 0.5 * Q <= cal.fraction_flagged() <= 2 * Q
    assert cal.null.dof >= 10
    assert fdr.detect(values, offsets).fraction_flagged() > 2 * Q
    values, offsets, truth = null_frame(length, 4000, 0, seed=8 + length, step=16.0, share=0.1)
    res = fdr.detect(values, offsets, fdr_quantile="calibrated")
    rows = np.flatnonzero(truth)
    found = np.mean([np.any(np.abs(res.breaks_of(c) - truth[c]) <= 1) for c in rows])
    assert found >= (0.9 if length == 150 else 0.55)


@pytest.mark.parametrize("sigma", ["particle", "pooled"])
def test_calibrated_fast_equals_reference(sigma):
    rng = np.random.default_rng(5)
    seqs = []
    for length in list(range(0, 70)) * 3:
        x = rng.standard_t(3, length) + np.linspace(0, 2, length)
        if length > 10 and rng.random() < 0.3:
            x[length // 2 :] += 20.0
        if length == 30:
            x = np.zeros(length)  # degenerate: left out of the fit
        seqs.append(x)
    offsets = np.concatenate([[0], np.cumsum([len(s) for s in seqs])]).astype(np.int64)
    values = np.concatenate(seqs)
    fast = fdr.detect(values, offsets, sigma=sigma, fdr_quantile="calibrated")
    ref = fdr.detect_reference(values, offsets, sigma=sigma, fdr_quantile="calibrated")
    for name in ("disc_count", "breaks", "disc_threshold", "disc_sigma", "disc_status"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=name)
    assert fast.null == ref.null
    assert fast.disc_count.sum() > 0
    assert (fast.disc_status == fdr.DEGENERATE).any() == (sigma == "particle")


def test_calibrated_needs_inside_coefficients():
    values, offsets = np.arange(20.0), np.array([0, 20])
    with pytest.raises(SettingsError, match="inside"):
        fdr.detect(values, offsets, fdr_quantile="calibrated", coefficients="all")
    with pytest.raises(SettingsError, match="inside"):
        Settings().update(
            {"discontinuities": {"fdr_quantile": "calibrated", "coefficients": "all"}}
        ).validate()
    Settings().update({"discontinuities": {"fdr_quantile": "calibrated"}}).validate()


def test_null_multiplier_is_one_for_the_gaussian_with_known_sigma():
    """BH on an all-null Gaussian vector has false-alarm rate q: the factor is 1 (pooled),
    and above 1 with a per-particle median of few coefficients."""
    for m in (9, 40):
        assert fdr.null_multiplier(m, Q, 0.0, False) == pytest.approx(1.0, abs=0.03)
    assert fdr.null_multiplier(9, Q, 0.0, True) > 1.2
    assert fdr.null_multiplier(9, Q, 0.5, True) > fdr.null_multiplier(9, Q, 0.0, True)


def test_region_band_stats():
    lengths = np.array([5, 9, 20, 20, 150, 300])
    flagged = np.array([False, True, True, False, True, False])
    wall = np.array([True, True, False, False, False, False])
    out = region_band_stats(flagged, lengths, wall)
    assert out["n_wall"] == 2 and out["pct_disc_wall"] == 50.0
    assert out["n_interior"] == 4 and out["pct_disc_interior"] == 50.0
    assert out["n_L8_15"] == 1 and out["pct_disc_L8_15"] == 100.0
    assert out["n_L16_31"] == 2 and out["pct_disc_L16_31"] == 50.0
    assert out["n_L128_255"] == 1 and out["n_L256_up"] == 1 and out["pct_disc_L256_up"] == 0
    assert np.isnan(out["pct_disc_L64_127"]) and out["n_L64_127"] == 0
    assert sum(out[f"n_{b}"] for b in BANDS) == 5  # L = 5 is in no band
    ptype = np.array([FLUID, FLUID, 0, FLUID, 2])
    neigh = Neighbours(
        offsets=np.array([0, 2, 3, 4, 4]),
        indices=np.array([1, 2, 0, 4]),
        distances=np.zeros(4),
        centres=np.array([0, 1, 3, 2]),  # the last has no neighbours
    )
    np.testing.assert_array_equal(near_boundary(neigh, ptype), [True, False, True, False])


def test_near_boundary_equals_the_row_loop():
    """Empty rows first, inside and last; rows of one entry; all-fluid and all-wall rows."""
    rng = np.random.default_rng(5)
    counts = rng.integers(0, 6, size=2000)
    counts[[0, 1, 700, 1999]] = 0
    counts[[2, 3]] = 1
    offsets = np.concatenate([[0], np.cumsum(counts)])
    ptype = np.where(rng.random(300) < 0.2, 0, FLUID)
    neigh = Neighbours(
        offsets=offsets,
        indices=rng.integers(0, 300, offsets[-1]),
        distances=np.zeros(offsets[-1]),
        centres=np.arange(counts.size),
    )
    fast = near_boundary(neigh, ptype)
    np.testing.assert_array_equal(fast, near_boundary_reference(neigh, ptype))
    assert 0 < fast.sum() < counts.size and not fast[[0, 1, 700, 1999]].any()


@pytest.mark.realdata
def test_real_2d_part_region_stats_and_calibrated(run2d):
    logging.disable(logging.WARNING)
    try:
        run = discover(run2d)
        entry = run.select("10")[0]
        paper = {"method": "paper"}
        base = process_part(run, entry, Settings().update({"discontinuities": paper}), plan())
        cal = process_part(
            run,
            entry,
            Settings().update({"discontinuities": {**paper, "fdr_quantile": "calibrated"}}),
            plan(),
        )
    finally:
        logging.disable(logging.NOTSET)
    for ctx in (base, cal):
        s = ctx.stats
        assert s["n_wall"] + s["n_surface"] + s["n_interior"] == s["n_fluid"]
        assert s["n_wall"] > 0
        # the 2D run's flags sit at walls and bodies (docs/results.md)
        assert s["pct_disc_wall"] > 10 * s["pct_disc_interior"]
        assert s["n_L16_31"] > 0.5 * s["n_fluid"]
    assert np.isnan(base.stats["disc_null_dof"])
    assert cal.stats["disc_null_dof"] >= 5 and cal.stats["disc_null_factor"] > 1
    assert 0 < cal.stats["pct_disc"] < base.stats["pct_disc"]
