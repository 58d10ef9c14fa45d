"""Invariance of the ``discontinuities`` flags (issue 13 item 6).

Moving the whole case, reordering the file, changing units consistently or moving a 2D
case to another plane y = const changes nothing physical, so the per-particle outputs
``disc_count``, ``disc_first``, ``disc_status`` (and ``seq_len``) must be identical.

Tolerances: the integer outputs are compared exactly. The float outputs ``disc_sigma``
and ``disc_threshold`` are compared exactly where the transformation is exact in binary
floating point (a translation by a float32 shift of float32-valued positions, a
reordering, a power-of-two change of units, a new y in 2D), and to ``rtol = 1e-9`` after
scaling by the factor of the sequence values for a change of units by 1000 (mm), whose
products round (there only for particles of status ``ok``: a degenerate sequence's noise
estimate is round-off).

The synthetic scenes hold float32-valued positions in float64 (as read from a file). With
lattice scenes (no jitter) many pairs sit at exactly r = 2h, so only exact transformations
can keep the neighbour sets: the translation by (1000, 0, 1000) m with positions rounded
to float32, as a file would hold them, does not (issue 13 item 4), and is an xfail.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from dsph_post.frame import CaseConstants, Frame
from dsph_post.io import read_frame
from dsph_post.io.partvtk import write_partvtk
from dsph_post.settings import Settings
from dsph_post.stages import PartContext, plan, run_stages
from dsph_post.synth.scenes import scene_pressure_step, scene_sloshing
from dsph_post.wavelets.fdr import STATUS

FLAGS = ("seq_len", "disc_count", "disc_first", "disc_status")
FLOATS = ("disc_sigma", "disc_threshold")


def disc_arrays(frame: Frame, constants: CaseConstants) -> dict[str, np.ndarray]:
    """The per-particle outputs of the ``discontinuities`` stage (and the stages it needs)."""
    ctx = run_stages(PartContext(frame, constants, Settings()), plan(["discontinuities"]))
    return ctx.arrays


@pytest.fixture(scope="module")
def step_jitter():
    """A jittered pressure step: many flagged particles, no pair at exactly 2h."""
    scene = scene_pressure_step(dp=0.005, parts=1, seed=3, jitter=0.05)
    return scene.frames[0], scene.constants


@pytest.fixture(scope="module")
def step_lattice():
    """The pressure step on GenCase's perfect lattice: many pairs at exactly r = 2h."""
    scene = scene_pressure_step(dp=0.005, parts=1, seed=3, jitter=0.0)
    return scene.frames[0], scene.constants


@pytest.fixture(scope="module")
def sloshing():
    """A sloshing tank with moving walls (the paper's kind of case)."""
    scene = scene_sloshing(dp=0.005, parts=2, seed=1)
    return scene.frames[1], scene.constants


@pytest.fixture(scope="module")
def reference(step_jitter, step_lattice, sloshing):
    out = {}
    for name, (frame, constants) in {
        "jitter": step_jitter,
        "lattice": step_lattice,
        "sloshing": sloshing,
    }.items():
        arrays = disc_arrays(frame, constants)
        assert np.count_nonzero(arrays["disc_count"] > 0) > 10, f"{name}: no flags to compare"
        out[name] = arrays
    return out


def assert_same_flags(ref: dict, got: dict, float_scale: float | None = 1.0, rtol: float = 0.0):
    """Integer outputs identical; float outputs times ``float_scale`` within ``rtol``.

    With ``rtol > 0`` (a transformation that rounds) the floats are compared where the
    status is ``ok``: a *degenerate* sequence (two-valued, constant between its jumps) has a
    noise estimate made of round-off, which no tolerance relative to it bounds.
    """
    for name in FLAGS:
        a, b = ref[name], got[name]
        differ = int(np.count_nonzero(a != b))
        assert differ == 0, f"{name} differs for {differ} of {a.size} particles"
    if float_scale is None:
        return
    where = ref["disc_status"] == STATUS["ok"] if rtol else np.ones(ref["disc_status"].size, bool)
    assert np.count_nonzero(where) > 100
    for name in FLOATS:
        np.testing.assert_allclose(
            got[name][where],
            ref[name][where] * float_scale,
            rtol=rtol,
            atol=0,
            equal_nan=True,
            err_msg=name,
        )


def translated(frame: Frame, constants: CaseConstants, shift, to_float32: bool = False):
    """The case moved by ``shift`` (positions, particle limits; period vectors unchanged)."""
    shift = np.asarray(shift, dtype=np.float64)
    pos = frame.pos + shift
    if to_float32:  # the positions a file would hold
        pos = pos.astype(np.float32).astype(np.float64)
    moved = dataclasses.replace(frame, pos=pos)

    def move(limits):
        return None if limits is None else tuple(float(v) for v in np.asarray(limits) + shift)

    consts = dataclasses.replace(
        constants,
        domain_min=move(constants.domain_min),
        domain_max=move(constants.domain_max),
        data2d_posy=constants.data2d_posy + float(shift[1]),
    )
    return moved, consts


#: A shift of a few metres whose components are float32 numbers: added in float64 to
#: float32-valued positions it is exact, and so are the differences r_ij.
SHIFT = (float(np.float32(3.7)), 0.0, float(np.float32(-1.35)))


@pytest.mark.parametrize("scene", ["jitter", "lattice", "sloshing"])
def test_translation_by_a_float32_shift(scene, reference, step_jitter, step_lattice, sloshing):
    frame, constants = {"jitter": step_jitter, "lattice": step_lattice, "sloshing": sloshing}[scene]
    moved, consts = translated(frame, constants, SHIFT)
    np.testing.assert_array_equal(  # the premise: differences unchanged bit for bit
        moved.pos[1:] - moved.pos[:-1], frame.pos[1:] - frame.pos[:-1]
    )
    assert_same_flags(reference[scene], disc_arrays(moved, consts))


def test_translation_of_a_jittered_case_by_1000_m_in_float64(reference, step_jitter):
    """Positions kept in float64: r_ij changes by round-off only, far from 2h without ties."""
    frame, constants = step_jitter
    moved, consts = translated(frame, constants, (1000.0, 0.0, 1000.0))
    assert_same_flags(reference["jitter"], disc_arrays(moved, consts), rtol=1e-9)


@pytest.mark.xfail(
    strict=True,
    reason="float32 round-off at 1000 m (2.9e-5 m, 0.41% of 2h) decides who is a neighbour "
    "at exactly r = 2h on a lattice; kept exact by decision: docs/performance.md",
)
def test_translation_by_1000_m_of_float32_positions(reference, step_lattice):
    """The issue's case: the file holds float32 positions shifted by (1000, 0, 1000) m."""
    frame, constants = step_lattice
    moved, consts = translated(frame, constants, (1000.0, 0.0, 1000.0), to_float32=True)
    assert_same_flags(reference["lattice"], disc_arrays(moved, consts), float_scale=None)


@pytest.mark.parametrize("binary", [True, False])
def test_reordering_the_particles_in_the_file(binary, reference, sloshing, tmp_path: Path):
    """A PartVTK file written in a random particle order reads and flags the same."""
    frame, constants = sloshing
    order = np.random.default_rng(5).permutation(frame.n)
    path = tmp_path / "PartAll_0001.vtk"
    arrays = ["Idp", "Vel", "Rhop", "Type"]  # pressure and mass from the constants, as before
    write_partvtk(path, frame, arrays=arrays, binary=binary, order=order)
    again = read_frame(path, constants)
    np.testing.assert_array_equal(again.idp, frame.idp)
    np.testing.assert_array_equal(again.pos, frame.pos)  # float32 values: exact both ways
    assert_same_flags(reference["sloshing"], disc_arrays(again, constants))


def rescaled(frame: Frame, constants: CaseConstants, length: float, time: float, mass: float):
    """The case in other units: lengths times ``length``, times ``time``, masses ``mass``."""
    density = mass / length**3
    pressure = mass / (length * time**2)
    velocity = length / time
    acceleration = length / time**2
    f = dataclasses.replace(
        frame,
        pos=frame.pos * length,
        vel=frame.vel * velocity,
        rho=frame.rho * density,
        press=frame.press * pressure,
        mass=frame.mass * mass,
        time=frame.time * time,
    )

    def scale(limits):
        return None if limits is None else tuple(float(v) * length for v in limits)

    c = dataclasses.replace(
        constants,
        h=constants.h * length,
        dp=constants.dp * length,
        b=constants.b * pressure,
        rho0=constants.rho0 * density,
        massfluid=constants.massfluid * mass,
        massbound=constants.massbound * mass,
        gravity=tuple(g * acceleration for g in constants.gravity),
        data2d_posy=constants.data2d_posy * length,
        periodic=tuple(tuple(v * length for v in vec) for vec in constants.periodic),
        domain_min=scale(constants.domain_min),
        domain_max=scale(constants.domain_max),
        mk_blocks=tuple(
            dataclasses.replace(b, masspart=None if b.masspart is None else b.masspart * mass)
            for b in constants.mk_blocks
        ),
        time_out=None if constants.time_out is None else constants.time_out * time,
    )
    # the sequence s_ij = m (p_i + p_j) / (rho_i rho_j) scales by m p / rho^2
    return f, c, mass * pressure / density**2


@pytest.mark.parametrize("scene", ["lattice", "sloshing"])
def test_units_scaled_by_powers_of_two(scene, reference, step_lattice, sloshing):
    """Every scaled value is exact, lattice ties at 2h included: identical flags."""
    frame, constants = {"lattice": step_lattice, "sloshing": sloshing}[scene]
    f, c, seq_scale = rescaled(frame, constants, length=1024.0, time=4.0, mass=0.125)
    assert_same_flags(reference[scene], disc_arrays(f, c), float_scale=seq_scale)


def test_units_metres_to_millimetres(reference, step_jitter):
    """m -> mm, kg and s kept: r_ij and the sequences round, no pair is near 2h."""
    frame, constants = step_jitter
    f, c, seq_scale = rescaled(frame, constants, length=1000.0, time=1.0, mass=1.0)
    assert_same_flags(reference["jitter"], disc_arrays(f, c), float_scale=seq_scale, rtol=1e-9)


@pytest.mark.parametrize("y", [0.0, 0.37, -12.5])
@pytest.mark.parametrize("scene", ["lattice", "sloshing"])
def test_2d_case_in_another_plane(scene, y, reference, step_lattice, sloshing):
    """A 2D case at y = const: the flags do not depend on the constant."""
    frame, constants = {"lattice": step_lattice, "sloshing": sloshing}[scene]
    assert constants.data2d
    pos = frame.pos.copy()
    pos[:, 1] = y
    moved = dataclasses.replace(frame, pos=pos)
    consts = dataclasses.replace(constants, data2d_posy=y)
    assert_same_flags(reference[scene], disc_arrays(moved, consts))
