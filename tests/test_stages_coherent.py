"""Stages vorticity and coherent wired into the pipeline (issue 9 items 2, 5)."""

from __future__ import annotations

import numpy as np
import pytest

from dsph_post.errors import InputError, SettingsError
from dsph_post.frame import FLUID
from dsph_post.settings import Settings
from dsph_post.stages import PartContext, plan, run_stages
from dsph_post.stages.coherent import NOT_CLASSIFIED
from dsph_post.synth.scenes import SCENES

COHERENT_ARRAYS = (
    "wavelet_coeff",
    "coherent",
    "coherent_high",
    "vorticity_coherent",
    "vorticity_incoherent",
)


def _run(scene, requests, settings=None, part=0):
    ctx = PartContext(scene.frames[part], scene.constants, settings or Settings())
    return run_stages(ctx, plan(requests))


def test_plan_of_coherent():
    assert [s.name for s in plan(["coherent"])] == ["neighbours", "kernel", "vorticity", "coherent"]
    assert [s.name for s in plan(["vorticity_coherent"])][-1] == "coherent"


def test_vorticity_stage_on_solid_body_rotation():
    scene = SCENES["rotation"](dp=0.02, parts=1, seed=0)
    ctx = _run(scene, ["vorticity"])
    fluid = scene.frames[0].ptype == FLUID
    vort = ctx.arrays["vorticity"]
    assert np.all(np.isnan(vort[~fluid]))
    truth = scene.truth[0]["vorticity"][fluid]
    # the interior (full neighbourhoods): 2 Omega to the discretisation error
    full = ctx.results["neighbours"].counts >= np.median(ctx.results["neighbours"].counts)
    err = np.abs(vort[fluid][full] - truth[full])
    assert np.median(err) < 0.02 * np.abs(truth).max()
    np.testing.assert_array_equal(ctx.arrays["Vor"][fluid][:, 1], vort[fluid])
    assert ctx.stats["n_vorticity_uncorrected"] == 0


def test_corrected_vorticity_is_exact_for_rotation_also_at_the_surface():
    scene = SCENES["rotation"](dp=0.02, parts=1, seed=0)
    settings = Settings().update({"vorticity": {"corrected": True}})
    ctx = _run(scene, ["vorticity"], settings)
    fluid = scene.frames[0].ptype == FLUID
    ok = np.isfinite(ctx.arrays["vorticity"][fluid])
    truth = scene.truth[0]["vorticity"][fluid]
    err = np.abs(ctx.arrays["vorticity"][fluid] - truth)
    n_fallback = ctx.stats["n_vorticity_uncorrected"]
    assert ok.all()
    # exact for a linear field wherever the correction applies
    assert np.sort(err)[: fluid.sum() - n_fallback].max() < 1e-6 * np.abs(truth).max()


def test_vorticity_from_the_file():
    scene = SCENES["coherent-noise"](dp=0.02, parts=1, seed=0)
    settings = Settings().update({"vorticity": {"source": "file"}})
    ctx = _run(scene, ["vorticity"], settings)
    fluid = scene.frames[0].ptype == FLUID
    np.testing.assert_array_equal(
        ctx.arrays["Vor"][fluid], scene.frames[0].extra["Vor"][fluid].astype(np.float64)
    )
    frame = scene.frames[0]
    frame_without = type(frame)(**{**frame.__dict__, "extra": {}})
    ctx = PartContext(frame_without, scene.constants, settings)
    with pytest.raises(InputError, match="no Vor array"):
        run_stages(ctx, plan(["vorticity"]))


def test_coherent_stage_arrays_and_stats():
    # 28,441 fluid particles, noise 0.25 1/s: the resolution where the threshold (c = 2/3)
    # recovers the vortices at 0.95 (tests/test_wavelets_threshold.py has the sweep)
    scene = SCENES["coherent-noise"](dp=0.0025, parts=1, seed=0, noise_sigma=0.25)
    settings = Settings().update({"vorticity": {"source": "file"}})
    ctx = _run(scene, ["coherent", "discontinuities"], settings)
    frame = scene.frames[0]
    fluid = frame.ptype == FLUID
    for name in COHERENT_ARRAYS:
        assert ctx.arrays[name].shape[0] == frame.n
    coherent = ctx.arrays["coherent"]
    assert set(np.unique(coherent[fluid])) <= {0, 1}
    assert np.all(coherent[~fluid] == NOT_CLASSIFIED)
    # coherent + incoherent is the vorticity, particle by particle
    total = ctx.arrays["vorticity_coherent"] + ctx.arrays["vorticity_incoherent"]
    np.testing.assert_allclose(total[fluid], ctx.arrays["vorticity"][fluid], atol=1e-9)
    # high cut above low cut, coherent_high a subset of coherent
    assert ctx.stats["high_cut"] >= ctx.stats["low_cut"] > 0
    assert np.all(coherent[ctx.arrays["coherent_high"] == 1] == 1)
    assert ctx.stats["n_coherent"] == int(np.count_nonzero(coherent == 1))
    assert ctx.stats["captured_fraction"] == 1.0
    assert 1 <= ctx.stats["coherent_iterations"] <= 50
    both = (ctx.arrays["disc_count"] >= 1) & (coherent == 1)
    assert ctx.stats["n_coherent_disc"] == int(np.count_nonzero(both))
    # the coherent part follows the true vortices
    truth = scene.truth[0]["vorticity_coherent"][fluid]
    corr = np.corrcoef(ctx.arrays["vorticity_coherent"][fluid], truth)[0, 1]
    assert corr > 0.95
    assert ctx.stats["coherent_noise_sigma"] == pytest.approx(0.25, rel=0.2)


def test_grid_transform_reports_its_captured_fraction():
    scene = SCENES["coherent-noise"](dp=0.02, parts=1, seed=0)
    settings = Settings().update(
        {"vorticity": {"source": "file"}, "coherent": {"transform": "grid"}}
    )
    ctx = _run(scene, ["coherent"], settings)
    fluid = scene.frames[0].ptype == FLUID
    captured = ctx.arrays["coherent"][fluid] != NOT_CLASSIFIED
    assert 0 < ctx.stats["captured_fraction"] <= 1
    assert ctx.stats["captured_fraction"] == pytest.approx(captured.mean())


def test_coherent_options_are_validated():
    with pytest.raises(SettingsError, match="coherent.transform must be one of"):
        Settings().update({"coherent": {"transform": "fft"}}).validate()
    with pytest.raises(SettingsError, match="coherent.c must be positive"):
        Settings().update({"coherent": {"c": 0.0}}).validate()
