"""``dp.detect_breaks``: the detector on any CSR sequences (issue 22 item 2)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import dsph_post as dp
from dsph_post.detector import step
from dsph_post.synth.scenes import scene_sloshing
from dsph_post.wavelets import fdr


def _rows(n_rows, length, seed, at=None, size=0.0, noise=1.0):
    rng = np.random.default_rng(seed)
    r = rng.normal(size=(n_rows, length, 3))
    order = np.argsort(np.linalg.norm(r, axis=2), axis=1)
    r = np.take_along_axis(r, order[..., None], axis=1)
    s = 2.0 + r @ np.array([0.5, 0.0, -0.3]) + noise * rng.normal(size=(n_rows, length))
    if at is not None:
        s[:, at:] += size
    return s.ravel(), np.arange(n_rows + 1) * length, r.reshape(-1, 3)


def test_detect_breaks_step_and_paper():
    s, off, r = _rows(300, 40, 1, at=18, size=6.0)
    res = dp.detect_breaks(s, off, r, floor=0.0)
    assert res.disc_count.shape == (300,) and res.disc_first.shape == (300,)
    assert res.fraction_flagged() > 0.95
    assert np.mean(np.abs(res.disc_first[res.flagged] - 18) <= 2) > 0.9
    assert np.all(res.disc_first[~res.flagged] == 0)
    assert res.spike.shape == s.shape
    paper = dp.detect_breaks(s, off, r, method="paper")
    ref = fdr.detect(s, off)
    np.testing.assert_array_equal(paper.disc_count, ref.disc_count)
    np.testing.assert_array_equal(paper.disc_first, ref.disc_first)


def test_detect_breaks_floor_from_constants_or_data():
    scene = scene_sloshing(dp=0.01, parts=1, seed=2)
    c = scene.constants
    s, off, r = _rows(100, 40, 3, at=20, size=6.0)
    res = dp.detect_breaks(s, off, r, constants=c)
    full = c.massfluid * 9.81 * c.dp / c.rho0  # rho0 |g| dp in the units of s
    assert res.floor == pytest.approx(step.FLOOR_FACTOR * full, rel=1e-3)
    half = dp.detect_breaks(s, off, r, constants=c, floor_factor=0.5)
    assert half.floor == pytest.approx(0.5 * full)
    s, off, r = _rows(100, 40, 3, noise=0.01)
    data = dp.detect_breaks(s, off, r, floor_factor=1.0)  # no constants: |b| x nearest
    grad = np.median(np.linalg.norm([0.5, 0.0, -0.3]) * np.linalg.norm(r[off[:-1]], axis=1))
    assert data.floor == pytest.approx(grad, rel=0.05)
    default = dp.detect_breaks(s, off, r)
    assert default.floor == pytest.approx(step.FLOOR_FACTOR * data.floor)
    big = dataclasses.replace(c, massfluid=c.massfluid * 1e9)
    assert dp.detect_breaks(s, off, r, constants=big).fraction_flagged() == 0.0


def test_detect_breaks_bad_input_is_named():
    s, off, r = _rows(10, 20, 4)
    with pytest.raises(dp.SettingsError, match="unknown option"):
        dp.detect_breaks(s, off, r, q=0.1)
    with pytest.raises(dp.SettingsError, match="method"):
        dp.detect_breaks(s, off, r, method="haar")
    with pytest.raises(dp.SettingsError, match="offsets"):
        dp.detect_breaks(s, off[:-1], r)
    bad = s.copy()
    bad[3] = np.nan
    with pytest.raises(dp.InputError, match="NaN"):
        dp.detect_breaks(bad, off, r)
    assert step.LEVEL == 0.01


def test_closing_line_names_the_method():
    from dsph_post.cli import _closing_medians

    rows = [{"pct_disc": 1.0, "disc_method": "step"}, {"pct_disc": 3.0, "disc_method": "step"}]
    assert "2.0% of fluid particles flagged (method step)" in _closing_medians(rows)
    rows[1]["disc_method"] = "paper"
    assert "(method paper/step)" in _closing_medians(rows)
