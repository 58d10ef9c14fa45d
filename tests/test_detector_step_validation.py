"""METHOD.md 3.0 pinned on real shared parts (issue 22): the order null and injected steps.

The 3D dam break at t = 0.4 s (part 20, about 150 neighbours a particle) and the 2D tank at
dp 0.002 (part 30, about 19), through the harness's own functions
(benchmarks/validate_detector.py): the order-null rate of the step method at most q in
every region, the recall of injected steps of 5 and 8 residual scales on real interior
sequences, the tank at rest (part 0) unflagged inside, and the paper method beside it as
the control that fails.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from benchmarks import validate_detector as vd
from dsph_post.batch import process_part
from dsph_post.detector import step
from dsph_post.frame import FLUID
from dsph_post.io.discover import discover
from dsph_post.settings import Settings
from dsph_post.stages import plan
from dsph_post.stages.discontinuities import near_boundary, surface_mask
from dsph_post.wavelets import fdr


def _load(folder, part):
    logging.disable(logging.WARNING)
    try:
        run = discover(folder)
        ctx = process_part(run, run.select(part)[0], Settings(), plan(["sequences"]))
    finally:
        logging.disable(logging.NOTSET)
    nb = ctx.results["neighbours"]
    lengths = np.diff(nb.offsets)
    wall = near_boundary(nb, ctx.frame.ptype)
    surface = surface_mask(lengths, wall)
    return dict(
        values=ctx.results["sequences"],
        offsets=nb.offsets,
        disp=nb.displacements,
        fluid=ctx.frame.ptype[nb.indices] == FLUID,
        regions={"wall": wall, "surface": surface, "interior": ~wall & ~surface},
        floor=step.FLOOR_FACTOR * step.physical_floor(ctx.constants),
    )


@pytest.fixture(scope="module")
def dambreak(dsph_data):
    return _load(dsph_data / "v5.4-CaseDambreak3D_dp0.02_out", "20")


@pytest.fixture(scope="module")
def tank(dsph_data):
    return _load(dsph_data / "v5.4-CaseSloshingMotion_dp0.002_out", "30")


@pytest.mark.slow
@pytest.mark.realdata
def test_order_null_at_most_q_in_every_region(dambreak):
    d = dambreak
    perm = vd.permute_rows(d["offsets"], np.random.default_rng(1))
    args = (d["values"][perm], d["offsets"], d["disp"][perm], d["fluid"][perm])
    res = step.detect(*args, floor=d["floor"])
    real = step.detect(d["values"], d["offsets"], d["disp"], d["fluid"], floor=d["floor"])
    for name, mask in d["regions"].items():
        assert mask.sum() > 300, name
        rate = res.flagged[mask].mean()
        assert rate <= 0.02, (name, rate)  # measured about 0.01 (docs/detector.md)
    # the real sequences are flagged more where the flow breaks (walls), not less
    assert real.flagged[d["regions"]["wall"]].mean() > 5 * res.flagged[d["regions"]["wall"]].mean()
    # the control: the paper method flags the order-destroyed sequences at large
    paper = fdr.detect(args[0], d["offsets"])
    assert paper.flagged[d["regions"]["interior"]].mean() > 0.3


@pytest.mark.slow
@pytest.mark.realdata
def test_injected_steps_are_found_where_they_are(dambreak):
    d = dambreak
    rng = np.random.default_rng(2)
    interior = np.flatnonzero(d["regions"]["interior"])
    pick = np.sort(rng.choice(interior, size=1200, replace=False))
    sv, so, sd, sf = vd.sub_csr(d["values"], d["offsets"], d["disp"], d["fluid"], pick)
    scale = vd.residual_scale(sv, so, sd, sf, np.arange(pick.size))
    recall = {}
    for m in (5, 8):
        vals, k = vd.inject(sv, so, np.arange(pick.size), m, scale, rng)
        res = step.detect(vals, so, sd, sf, floor=d["floor"])
        recall[m] = np.mean(res.flagged & (np.abs(res.disc_first - k) <= 2))
        paper = fdr.detect(vals, so)
        assert np.mean(paper.flagged & (np.abs(paper.disc_first - k) <= 2)) < 0.2
    # measured 0.87-0.90 and 0.97 (docs/detector.md)
    assert recall[5] >= 0.84 and recall[8] >= 0.92, recall


@pytest.mark.slow
@pytest.mark.realdata
def test_2d_order_null_and_injected_steps(tank):
    """L about 19: the order null at most q per region, 8-scale steps found (aim 0.8)."""
    d = tank
    perm = vd.permute_rows(d["offsets"], np.random.default_rng(3))
    res = step.detect(
        d["values"][perm], d["offsets"], d["disp"][perm], d["fluid"][perm], floor=d["floor"]
    )
    for name, mask in d["regions"].items():
        if mask.sum() >= 300:
            assert res.flagged[mask].mean() <= 0.025, name  # measured about 0.01
    rng = np.random.default_rng(4)
    interior = np.flatnonzero(d["regions"]["interior"] & (np.diff(d["offsets"]) >= 8))
    pick = np.sort(rng.choice(interior, size=1500, replace=False))
    sv, so, sd, sf = vd.sub_csr(d["values"], d["offsets"], d["disp"], d["fluid"], pick)
    scale = vd.residual_scale(sv, so, sd, sf, np.arange(pick.size))
    vals, k = vd.inject(sv, so, np.arange(pick.size), 8, scale, rng)
    hit = step.detect(vals, so, sd, sf, floor=d["floor"])
    recall = np.mean(hit.flagged & (np.abs(hit.disc_first - k) <= 2))
    assert recall >= 0.85, recall  # measured 0.91 (docs/detector.md)
    # the full floor rho0 |g| dp of METHOD.md 3.1 would drop most of them (measured 0.15)
    full = step.detect(vals, so, sd, sf, floor=d["floor"] / step.FLOOR_FACTOR)
    assert np.mean(full.flagged & (np.abs(full.disc_first - k) <= 2)) < 0.4


@pytest.mark.slow
@pytest.mark.realdata
def test_2d_tank_at_rest_is_not_flagged_inside(dsph_data):
    d = _load(dsph_data / "v5.4-CaseSloshingMotion_dp0.002_out", "0")
    res = step.detect(d["values"], d["offsets"], d["disp"], d["fluid"], floor=d["floor"])
    assert res.flagged[d["regions"]["interior"]].mean() <= 0.005  # measured 0
    # without the floor the lattice's deterministic trends are flagged (measured 1.25%)
    bare = step.detect(d["values"], d["offsets"], d["disp"], d["fluid"], floor=0.0)
    assert bare.flagged[d["regions"]["interior"]].mean() > 0.005
