"""The pipeline's ``Vor`` against DualSPHysics PartVTK's, through ``run_pipeline``.

``v5.0-partvtk-allvars`` holds ``Part_0050.bi4`` and PartVTK's output of that part with its
``Vor``. The pipeline reads the bi4 part, merges PartVTK's arrays by Idp, recomputes ``Vor``
(stage ``vorticity``) and writes both into the part's .vtp: ours as ``Vor``, the input's as
``Vor_input``. PartVTK ignores the case's period (docs/sph.md), so with
``neighbours.periodic = false`` the two agree for every fluid particle, those within 2h of
the period included; with the period (the default) they differ there, and only there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dsph_post.batch import process_part, run_pipeline
from dsph_post.io.discover import discover
from dsph_post.io.vtp import read_vtp
from dsph_post.settings import Settings
from dsph_post.stages import plan

F32_EPS = float(np.finfo(np.float32).eps)
FLUID = 3


def _run(allvars: Path, case: Path, out: Path, periodic: bool) -> dict[str, np.ndarray]:
    """Run stage ``vorticity`` on part 50 and read the point arrays of the .vtp written."""
    settings = Settings().update(
        {"input": {"case": str(case)}, "neighbours": {"periodic": periodic}}
    )
    result = run_pipeline(allvars, out, settings.validate(), requests=["vorticity"], force=True)
    assert result.counts()["done"] == 1
    vtps = sorted((out / "vtp").glob("*.vtp"))
    assert len(vtps) == 1
    _, arrays, _ = read_vtp(vtps[0])
    return arrays


def _sum_of_abs_terms(allvars: Path, case: Path) -> tuple[np.ndarray, np.ndarray]:
    """Per particle (frame order), sum_j |V_j ((v_i - v_j) x grad_i W_ij)_y|, and the near-
    period mask: the scale of the float32 error of the sum, from the same lists."""
    settings = Settings().update({"input": {"case": str(case)}, "neighbours": {"periodic": False}})
    run = discover(allvars, case=case)
    ctx = process_part(run, run.parts[0], settings.validate(), plan(["vorticity"]))
    frame, const = ctx.frame, ctx.constants
    nb, kernel = ctx.results["neighbours"], ctx.results["kernel"]
    rows = nb.rows()
    i, j, d = nb.centres[rows], nb.indices, nb.displacements
    dv = frame.vel[i] - frame.vel[j]
    terms = kernel.grad_factor(nb.distances, const.h) * frame.mass[j] / frame.rho[i]
    terms = np.abs(terms * (dv[:, 2] * d[:, 0] - dv[:, 0] * d[:, 2]))
    mag = np.zeros(frame.n)
    mag[nb.centres] = np.bincount(rows, weights=terms, minlength=nb.n_centres)
    x = frame.pos[:, 0]
    lo, hi = const.domain_min[0], const.domain_max[0]
    near = frame.fluid & ((x < lo + 2 * const.h) | (x > hi - 2 * const.h))
    return mag, near


@pytest.mark.realdata
def test_vor_equals_partvtk_without_the_period_and_differs_with_it(allvars, run2d, tmp_path):
    case = run2d / "CaseOpenFtMove.xml"
    off = _run(allvars, case, tmp_path / "off", periodic=False)
    fluid = off["Type"] == FLUID
    assert fluid.sum() == 7368
    assert {"Vor", "Vor_input", "vorticity"} <= set(off)
    ours, theirs = off["Vor"][fluid], off["Vor_input"][fluid].astype(np.float64)
    assert np.abs(theirs[:, 1]).max() > 10  # a real, non-trivial field
    assert np.all(ours[:, [0, 2]] == 0) and np.all(theirs[:, [0, 2]] == 0)  # 2D: y only
    np.testing.assert_array_equal(off["vorticity"][fluid], ours[:, 1])
    # Tolerance: PartVTK summed in double with the bi4 head's float32-rounded h
    # (0.02828427031636238); the case XML's h (0.0282842712474619) is 3.3e-8 larger, which
    # moves each term of the sum (grad W ~ h^-4 f(r/h)) by about 1e-7 of itself. So: one
    # float32 ulp of PartVTK's stored value (its own rounding) plus eps32 (1.19e-7) times the
    # sum of the terms' magnitudes. The head's own h, below, gives bit-for-bit equality.
    mag, near = _sum_of_abs_terms(allvars, case)
    ulp = np.spacing(np.abs(theirs[:, 1]).astype(np.float32)).astype(np.float64)
    tol = ulp + F32_EPS * mag[fluid]
    err = np.abs(ours[:, 1] - theirs[:, 1])
    assert np.all(err <= tol), f"{np.count_nonzero(err > tol)} fluid particles off"
    assert near.sum() > 300  # the particles within 2h of x = 0 and x = 3.02 are in this
    assert np.all(err[near[fluid]] <= tol[near[fluid]])
    assert np.count_nonzero(err > ulp) > 100  # the h difference is visible: tol is needed

    # The period applied (the default): the near-period particles gain neighbours across it.
    on = _run(allvars, case, tmp_path / "on", periodic=True)
    np.testing.assert_array_equal(on["Vor_input"], off["Vor_input"])
    diff = np.abs(on["Vor"][:, 1] - off["Vor"][:, 1])
    far = fluid & ~near
    np.testing.assert_array_equal(diff[far], 0.0)
    assert np.median(diff[near]) > 1e-3  # docs/sph.md: 0.02 1/s median
    assert np.count_nonzero(np.abs(on["Vor"][near, 1] - on["Vor_input"][near, 1]) > tol.max())


@pytest.mark.realdata
def test_vor_bit_for_bit_with_the_bi4_heads_h(allvars, run2d, tmp_path):
    """With Part_Head.ibi4 as the case (its float32 h, PartVTK's), float32(Vor) == Vor_input."""
    head = run2d / "data" / "Part_Head.ibi4"
    arrays = _run(allvars, head, tmp_path / "head", periodic=False)
    fluid = arrays["Type"] == FLUID
    np.testing.assert_array_equal(
        arrays["Vor"][fluid].astype(np.float32), arrays["Vor_input"][fluid]
    )


def test_periodic_option_is_a_bool():
    from dsph_post.errors import SettingsError

    with pytest.raises(SettingsError, match="neighbours.periodic must be true or false"):
        Settings().update({"neighbours": {"periodic": "no"}})
