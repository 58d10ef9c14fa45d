"""METHOD.md 3.0 pinned on a real shared part (issue 22): the order null and injected steps.

The 3D dam break at t = 0.4 s (part 20, about 150 neighbours a particle) through the
harness's own functions (benchmarks/validate_detector.py): the order-null rate of the step
method at most q in every region, the recall of injected steps of 5 and 8 residual scales
on real interior sequences, and the paper method beside it as the control that fails.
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


@pytest.fixture(scope="module")
def dambreak(dsph_data):
    logging.disable(logging.WARNING)
    try:
        run = discover(dsph_data / "v5.4-CaseDambreak3D_dp0.02_out")
        ctx = process_part(run, run.select("20")[0], Settings(), plan(["sequences"]))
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
        floor=step.physical_floor(ctx.constants),
    )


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
    # measured 0.88 and 0.93 on all interior particles (docs/detector.md)
    assert recall[5] >= 0.84 and recall[8] >= 0.89, recall
