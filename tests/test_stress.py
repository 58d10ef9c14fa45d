"""Numerical stress: every stage on extreme but valid frames (issue 13 item 5).

Each case builds a 2D frame (fluid in a tank of wall particles unless said) and runs
``plan(None)`` -- neighbours, kernel, sequences, vorticity, discontinuities, coherent,
movement -- through ``run_stages`` under ``warnings.simplefilter("error")`` (numpy's
``RuntimeWarning`` included), with a two-part timeline (the frame and the same particles
moved by ``v dt``). Every case must give each fluid particle a defined ``disc_status``,
arrays of one value per particle with no infinity (NaN only where a stage documents
"not computed": no neighbours, not tested, not selected), finite frame statistics (or
NaN), and the case's own expected outcome. docs/reliability.md tabulates the outcomes
(:func:`outcome_rows` prints that table: ``python tests/test_stress.py``).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dsph_post.frame import FLUID, CaseConstants, Frame, build_frame
from dsph_post.io import RawPart
from dsph_post.settings import Settings
from dsph_post.stages import PartContext, plan, run_stages
from dsph_post.synth.scenes import gencase_constants, tank_lattice
from dsph_post.wavelets.fdr import STATUS

DT = 0.01
NAN_OK = {
    # array: when a fluid particle may hold NaN (docs/outputs.md)
    "disc_sigma": "not tested (too_short, isolated)",
    "disc_threshold": "no significant coefficient",
    "movement_delta": "not selected",
    "movement_dx": "not selected / no next part",
}


class Timeline:
    """Two parts: the frame, then the same particles moved by ``v dt`` (what the pipeline
    provides for a run; see tests/test_stages_movement.py)."""

    def __init__(self, frame: Frame):
        self.frames = [frame, dataclasses.replace(frame, pos=frame.pos + frame.vel * DT)]

    def adjacent(self, step, same_series=False):
        return 1 if step == 1 else None

    def time(self, part):
        return part * DT

    def positions(self, part):
        return self.frames[part].idp, self.frames[part].pos


def make_case(
    fluid_xz: np.ndarray,
    walls_xz: np.ndarray,
    dp: float = 0.01,
    press=None,
    vel=None,
    rho=None,
    constants: CaseConstants | None = None,
) -> tuple[Frame, CaseConstants]:
    """A frame of walls (Idp first) and fluid, values as a file would hold them (float32)."""
    nw, nf = len(walls_xz), len(fluid_xz)
    c = constants or gencase_constants(
        "Stress", dp, hswl=0.2, casenfixed=nw, casenfluid=nf, time_out=DT
    )
    xz = np.vstack([walls_xz, fluid_xz]) if nw else np.asarray(fluid_xz, float)
    n = nw + nf
    pos = np.column_stack([xz[:, 0], np.zeros(n), xz[:, 1]])
    if rho is None:
        rho = np.full(n, c.rho0)
    arrays = {
        "idp": np.arange(n, dtype=np.uint32),
        "pos": pos.astype(np.float32),
        "vel": (np.zeros((n, 3)) if vel is None else np.asarray(vel)).astype(np.float32),
        "rho": np.asarray(rho, dtype=np.float32),
        "press": (c.eos_pressure(np.asarray(rho)) if press is None else press).astype(np.float32),
    }
    raw = RawPart(Path("stress/Part_0000"), arrays, time=0.0, part=0, fmt="synth")
    return build_frame(raw, c), c


def run_all_stages(frame: Frame, constants: CaseConstants, options: Settings | None = None):
    """``plan(None)`` on the frame, warnings as errors; the checks common to every case."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ctx = PartContext(frame, constants, options or Settings(), timeline=Timeline(frame))
        ctx = run_stages(ctx, plan(None))
    fluid = frame.ptype == FLUID
    status = ctx.arrays["disc_status"]
    assert set(np.unique(status[fluid])) <= set(STATUS.values())
    for name, arr in ctx.arrays.items():
        assert arr.shape[0] == frame.n, name
        if arr.dtype.kind == "f":
            assert not np.isinf(arr).any(), f"{name}: infinite values"
            if name in ("seq_len", "disc_count", "disc_first", "vorticity", "wavelet_coeff"):
                assert np.isfinite(arr[fluid]).all(), f"{name}: NaN for a fluid particle"
    for key, value in ctx.stats.items():
        if isinstance(value, float):
            assert not math.isinf(value), f"stat {key} is infinite"
    return ctx


def outcome(ctx) -> dict[str, object]:
    """The row of docs/reliability.md's table: statuses, flags, NaNs, coherent, movement."""
    fluid = ctx.frame.ptype == FLUID
    status = ctx.arrays["disc_status"][fluid]
    names = {v: k for k, v in STATUS.items()}
    counts = {
        names[int(k)]: int(v) for k, v in zip(*np.unique(status, return_counts=True), strict=True)
    }
    nan = {
        name: int(np.isnan(arr[fluid]).sum())
        for name, arr in ctx.arrays.items()
        if arr.dtype.kind == "f" and np.isnan(arr[fluid]).any()
    }
    return {
        "fluid": int(fluid.sum()),
        "status": counts,
        "flagged": int((ctx.arrays["disc_count"][fluid] >= 1).sum()),
        "nan": nan,
        "stats": ctx.stats,
        "notes": list(ctx.frame.notes),
    }


def lattice(dp=0.01, width=0.3, fill=0.15):
    return tank_lattice(width, fill, dp)


# --------------------------------------------------------------------------------------
# The cases (each returns frame, constants)


def case_constant():
    fluid, walls = lattice()
    return make_case(fluid, walls)  # rho = rho0 everywhere: p = 0, every s_ij = 0


def case_hydrostatic_constant_pressure():
    fluid, walls = lattice()
    c = gencase_constants("Stress", 0.01, hswl=0.2, casenfixed=len(walls), casenfluid=len(fluid))
    rho = np.full(len(fluid) + len(walls), c.rho0 * 1.001)
    return make_case(fluid, walls, rho=rho, constants=c)  # constant nonzero s


def case_too_short():
    # particles 1.6 h apart: 2 to 4 neighbours within 2h, shorter than the filter (6 taps)
    c = gencase_constants("Stress", 0.01, hswl=0.2, casenfluid=400, time_out=DT)
    ii, kk = np.meshgrid(np.arange(20), np.arange(20))
    fluid = np.column_stack([ii.ravel(), kk.ravel()]) * 1.6 * c.h
    return make_case(fluid, np.zeros((0, 2)), constants=c)


def case_isolated_and_coincident():
    fluid, walls = lattice()
    far = np.array([[50.0, 50.0], [80.0, -20.0]])  # isolated
    twins = fluid[[10, 10, 200, 200, 200]]  # coincident with lattice particles
    fluid = np.vstack([fluid, far, twins])
    c = gencase_constants("Stress", 0.01, hswl=0.2, casenfixed=len(walls), casenfluid=len(fluid))
    n = len(fluid) + len(walls)
    rng = np.random.default_rng(2)
    rho = c.rho0 * (1 + 1e-3 * rng.standard_normal(n))
    vel = np.zeros((n, 3))
    vel[:, 0] = 0.1 * rng.standard_normal(n)  # twins move apart: no zero distance next part
    return make_case(fluid, walls, rho=rho, vel=vel, constants=c)


def case_pressure_orders():
    rng = np.random.default_rng(3)
    fluid, walls = lattice()
    n = len(fluid) + len(walls)
    press = 10.0 ** rng.uniform(-3, 26, n) * rng.choice([-1.0, 1.0], n)
    return make_case(fluid, walls, press=press)


def case_one_extreme_pressure():
    fluid, walls = lattice()
    c = gencase_constants("Stress", 0.01, hswl=0.2, casenfixed=len(walls), casenfluid=len(fluid))
    rng = np.random.default_rng(4)
    rho = c.rho0 * (1 + 1e-3 * rng.standard_normal(len(fluid) + len(walls)))
    press = c.eos_pressure(rho)
    press[len(walls) + len(fluid) // 2] = 1e26
    return make_case(fluid, walls, press=press, rho=rho, constants=c)


def case_dense():
    # 4 particles per dp in each direction: about 16 x 13 = 200 neighbours each
    fluid, walls = lattice(dp=0.01 / 4, width=0.1, fill=0.05)
    c = gencase_constants(
        "Stress", 0.01, hswl=0.2, casenfixed=len(walls), casenfluid=len(fluid), time_out=DT
    )
    rng = np.random.default_rng(5)
    rho = c.rho0 * (1 + 1e-3 * rng.standard_normal(len(fluid) + len(walls)))
    return make_case(fluid, walls, rho=rho, constants=c)


def _scaled(dp):
    fluid, walls = lattice(dp=dp, width=30 * dp, fill=15 * dp)
    rng = np.random.default_rng(6)
    # jittered: on the lattice many pairs sit at exactly r = 2h, where float32 rounding at
    # each scale decides (the known round-off of tests/test_invariance.py)
    fluid = fluid + 0.05 * dp * rng.standard_normal(fluid.shape)
    c = gencase_constants(
        "Stress", dp, hswl=20 * dp, casenfixed=len(walls), casenfluid=len(fluid), time_out=DT
    )
    n = len(fluid) + len(walls)
    rho = c.rho0 * (1 + 1e-3 * rng.standard_normal(n))
    vel = np.zeros((n, 3))
    vel[:, 0] = np.sqrt(9.81 * dp) * rng.standard_normal(n)
    return make_case(fluid, walls, rho=rho, vel=vel, constants=c)


def case_large_h():
    return _scaled(1000.0)  # h = 1414 m


def case_small_h():
    return _scaled(1e-6)  # h = 1.4 micrometre


def case_vorticity_zero():
    fluid, walls = lattice()
    c = gencase_constants("Stress", 0.01, hswl=0.2, casenfixed=len(walls), casenfluid=len(fluid))
    n = len(fluid) + len(walls)
    rho = c.rho0 * (1 + 1e-3 * np.random.default_rng(7).standard_normal(n))
    return make_case(fluid, walls, rho=rho, constants=c)  # v = 0: vorticity exactly 0


def case_vorticity_noise():
    fluid, walls = lattice()
    c = gencase_constants("Stress", 0.01, hswl=0.2, casenfixed=len(walls), casenfluid=len(fluid))
    rng = np.random.default_rng(8)
    n = len(fluid) + len(walls)
    vel = np.zeros((n, 3))
    vel[len(walls) :, [0, 2]] = rng.standard_normal((len(fluid), 2))
    rho = c.rho0 * (1 + 1e-3 * rng.standard_normal(n))
    return make_case(fluid, walls, rho=rho, vel=vel, constants=c)


def case_float32_limits():
    fluid, walls = lattice()
    c = gencase_constants("Stress", 0.01, hswl=0.2, casenfixed=len(walls), casenfluid=len(fluid))
    rng = np.random.default_rng(9)
    n = len(fluid) + len(walls)
    press = rng.choice([3.0e38, -3.0e38, 1e-44, -1e-44, 0.0], n)  # max, subnormal
    vel = rng.choice([1e30, -1e30, 1e-40], (n, 3))
    vel[:, 1] = 0.0
    return make_case(fluid, walls, press=press, vel=vel, constants=c)


CASES = {
    "constant (p = 0, v = 0)": case_constant,
    "constant nonzero pressure": case_hydrostatic_constant_pressure,
    "shorter than the filter (2-4 neighbours)": case_too_short,
    "isolated and coincident particles": case_isolated_and_coincident,
    "pressures +-1e-3 .. 1e26 Pa": case_pressure_orders,
    "one particle at 1e26 Pa": case_one_extreme_pressure,
    "dense (about 200 neighbours)": case_dense,
    "h = 1414 m": case_large_h,
    "h = 1.4 micrometre": case_small_h,
    "vorticity exactly zero": case_vorticity_zero,
    "vorticity pure noise": case_vorticity_noise,
    "float32 limits (p 3e38, 1e-44; v 1e30)": case_float32_limits,
}


@pytest.fixture(scope="module")
def results():
    return {}


def run_case(name):
    frame, constants = CASES[name]()
    return run_all_stages(frame, constants)


@pytest.mark.parametrize("name", list(CASES))
def test_every_stage_defined_on_extreme_frames(name):
    ctx = run_case(name)
    out = outcome(ctx)
    st_ = out["status"]
    if name.startswith("constant"):
        assert st_ == {"degenerate": out["fluid"]} or set(st_) <= {"degenerate", "ok"}
        assert st_.get("degenerate", 0) >= 0.5 * out["fluid"]
    if name.startswith("shorter"):
        assert set(st_) == {"too_short"}
        assert out["flagged"] == 0
    if name.startswith("isolated"):
        assert st_["isolated"] == 2 and st_["ok"] == out["fluid"] - 2
    if name == "one particle at 1e26 Pa":
        assert st_.get("degenerate", 0) == 0
    if name.startswith("dense"):
        assert np.median(ctx.arrays["seq_len"][ctx.frame.fluid]) > 150
    if name.startswith("h = "):
        assert st_.get("ok", 0) > 0.5 * out["fluid"]
    if name == "vorticity exactly zero":
        fluid = ctx.frame.fluid
        assert np.all(ctx.arrays["vorticity"][fluid] == 0)
        # the threshold's collapse: no noise to separate, the (zero) field is all coherent
        assert ctx.stats["coherent_collapsed"] and ctx.stats["low_cut"] == 0.0
        assert np.all(ctx.arrays["vorticity_incoherent"][fluid] == 0)
    if name == "vorticity pure noise":
        assert not ctx.stats["coherent_collapsed"]
        assert ctx.stats["pct_coherent"] < 50


def test_scale_invariance_of_large_and_small_h():
    """h = 1414 m and h = 1.4 um are the same lattice: the same statuses and flags."""
    a, b = run_case("h = 1414 m"), run_case("h = 1.4 micrometre")
    for name in ("seq_len", "disc_status", "disc_count"):
        np.testing.assert_array_equal(a.arrays[name], b.arrays[name], err_msg=name)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.integers(0, 2**32 - 1),
    st.floats(-3, 26),
    st.floats(-40, 30),
    st.integers(1, 40),
)
def test_random_extreme_frames(seed, log_p, log_v, n_odd):
    """Random magnitudes of pressure and velocity on a small tank; a few odd particles."""
    rng = np.random.default_rng(seed)
    fluid, walls = tank_lattice(0.12, 0.08, 0.01)
    n = len(fluid) + len(walls)
    press = 10.0**log_p * rng.standard_normal(n)
    vel = np.zeros((n, 3))
    vel[:, [0, 2]] = 10.0**log_v * rng.standard_normal((n, 2))
    odd = rng.integers(0, len(fluid), n_odd)
    fluid = fluid.copy()
    fluid[odd] = fluid[rng.integers(0, len(fluid), n_odd)]  # coincident pairs
    frame, c = make_case(fluid, walls, press=press, vel=vel)
    run_all_stages(frame, c)


def outcome_rows() -> list[str]:
    """The table of docs/reliability.md (one row per case)."""
    rows = [
        "| case | fluid | disc_status | flagged | NaN for fluid particles | coherent | movement |",
        "|---|---:|---|---:|---|---|---|",
    ]
    for name in CASES:
        out = outcome(run_case(name))
        status = ", ".join(f"{k} {v}" for k, v in out["status"].items())
        nan = ", ".join(f"{k} {v}" for k, v in out["nan"].items()) or "none"
        stats = out["stats"]
        coh = (
            f"{stats['pct_coherent']:.0f}%"
            + (", collapsed" if stats["coherent_collapsed"] else "")
            + (f", {stats['coherent_iterations']} it." if not stats["coherent_collapsed"] else "")
        )
        mov = f"{stats['n_selected']} selected"
        rows.append(
            f"| {name} | {out['fluid']} | {status} | {out['flagged']} | {nan} | {coh} | {mov} |"
        )
    return rows


if __name__ == "__main__":
    print("\n".join(outcome_rows()))
