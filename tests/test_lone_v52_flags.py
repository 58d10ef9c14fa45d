"""Why the lone v5.2 3D part (``v5.2-pydsphtools-files/Part_0000.bi4``) flags 30-51% under step.

It is GenCase's state at t = 0 of a hydrostatic box: the constants taken from the part are
right (dp 0.05, h = 1.2 sqrt(3) dp, rho0 1000, massfluid rho0 dp^3, and the fluid's pressure
is hydrostatic under the assumed |g| = 9.81 to 1e-5), and every flag is in region ``wall``.
The boundary particles sit at rho0, so p = 0, beside fluid at up to 8.8 kPa: the sequences of
the fluid within 2h of a wall change level where the wall neighbours begin in rank order,
dozens of them, not a spike. Control: the same part with the boundary given the hydrostatic
pressure and density flags almost nothing. So the flags are structure of the data, not
wrong constants. Measured with the rank statistic (main before the detector merge): 40.9%
(wall 52.6%), control 0.0%, order null on the part (``python -m benchmarks
validate_detector``) wall 0.59%; with the values CUSUM and floor factor 0.01 now: 30.2%
(wall 38.7%, interior and surface 0.0%), control 1.6% (wall 2.0%), order null wall 0.95%;
with the Huber-clipped CUSUM (the default since issue 22's second sitting, which sees the
boundary-neighbour block better, docs/detector.md "The Huber decision") and the fixed
permutation tables: 50.8% (wall 65.2%, interior and surface 0.0%), control 2.5% (wall 3.2%),
order null wall 0.95% (the harness on this part, 00:05 UTC).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import dsph_post as dp
from dsph_post.settings import Settings
from dsph_post.stages import PartContext, plan, run_stages


def _stats(frame, constants) -> dict:
    ctx = run_stages(PartContext(frame, constants, Settings()), plan(["discontinuities"]))
    return ctx.stats


@pytest.mark.slow
@pytest.mark.realdata
def test_flags_are_the_walls_at_rest_density_not_the_constants(dsph_data: Path):
    part = dp.read(dsph_data / "v5.2-pydsphtools-files" / "Part_0000.bi4")
    frame, c = part.frame, part.constants
    fluid = frame.fluid
    assert (c.dim, c.dp, c.rho0) == (3, 0.05, 1000.0)
    assert c.h == pytest.approx(1.2 * np.sqrt(3.0) * c.dp, rel=1e-6)
    assert c.massfluid == pytest.approx(c.rho0 * c.dp**3, rel=1e-6)
    top = frame.pos[fluid, 2].max()  # p = 0 at the top layer (GenCase)
    hydro = c.rho0 * np.linalg.norm(c.gravity) * (top - frame.pos[fluid, 2])
    np.testing.assert_allclose(frame.press[fluid], hydro, rtol=1e-4, atol=1.0)
    assert np.all(frame.press[~fluid] == 0.0) and np.all(frame.rho[~fluid] == c.rho0)

    got = _stats(frame, c)
    assert 40.0 < got["pct_disc"] < 60.0  # measured 50.8 (30.2 unclipped, 40.9 rank statistic)
    assert got["pct_disc_interior"] == 0.0 and got["pct_disc_surface"] == 0.0
    assert got["pct_disc_wall"] > 55.0  # measured 65.2 (38.7 unclipped, 52.6 rank)

    wall = ~fluid  # control: the boundary at the hydrostatic pressure it does not have
    press, rho = frame.press.copy(), frame.rho.copy()
    press[wall] = c.rho0 * np.linalg.norm(c.gravity) * np.clip(top - frame.pos[wall, 2], 0, None)
    rho[wall] = c.rho0 * (press[wall] / c.b + 1.0) ** (1.0 / c.gamma)
    control = _stats(dataclasses.replace(frame, press=press, rho=rho), c)
    assert control["pct_disc"] < 0.15 * got["pct_disc"]  # measured 2.5 (1.6 unclipped, 0.0 rank)
