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
can keep the neighbour sets.

Round-off at the support radius (issue 13 item 4; docs/performance.md): every stage works
on positions relative to a local origin in float64, so a rigid shift by (1000, 0, 1000) m
of exact positions (float32 values shifted in float64, or float64 positions as a bi4
``Posd`` holds them) leaves *every* output of *every* stage unchanged bit for bit, period
images, both coherent transforms and the movement stage's next part included. Positions
rounded to float32 after the shift have lost what decides ``r_ij <= 2h`` (no search can
recover it): that case gets a named warning, tested here, instead of silently changed flags.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from dsph_post.batch import run_pipeline
from dsph_post.frame import CaseConstants, Frame
from dsph_post.io import read_frame
from dsph_post.io.partvtk import write_partvtk
from dsph_post.settings import Settings
from dsph_post.sph.neighbours import float32_roundoff, pairs_near_support
from dsph_post.stages import PartContext, plan, run_stages
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import scene_pressure_step, scene_sloshing
from dsph_post.timeline import FramesTimeline
from dsph_post.wavelets.fdr import STATUS

FLAGS = ("seq_len", "disc_count", "disc_first", "disc_status", "disc_spikes")
#: Per method, the float outputs in the units of the sequence (they scale with it) and
#: those without units (a critical value, a p-value: unchanged by a change of units).
FLOATS = {
    "paper": (("disc_sigma", "disc_threshold"), ()),
    "step": (("disc_sigma", "disc_step"), ("disc_threshold", "disc_pvalue")),
}
METHODS = tuple(FLOATS)
#: ``step``: seeded pressure noise (Pa) added to the scenes. Their sequences are two-valued
#: (the pressure step) or smooth (the sloshing tank at dp 0.005), so the step method, whose
#: residuals are then constant or below its floor, finds about nothing to flag in them; with
#: 50 Pa (the floor rho0 |g| dp is 49 Pa) every sequence is tested and a few dozen flagged.
STEP_NOISE_PA = 50.0


def disc_arrays(frame: Frame, constants: CaseConstants, method: str) -> dict[str, np.ndarray]:
    """The per-particle outputs of the ``discontinuities`` stage (and the stages it needs)."""
    settings = Settings().update({"discontinuities": {"method": method}})
    ctx = run_stages(PartContext(frame, constants, settings), plan(["discontinuities"]))
    return ctx.arrays


def noisy(frame: Frame, seed: int) -> Frame:
    """``frame`` with :data:`STEP_NOISE_PA` of seeded noise on the pressure."""
    rng = np.random.default_rng(seed)
    return dataclasses.replace(frame, press=frame.press + rng.normal(0, STEP_NOISE_PA, frame.n))


@pytest.fixture(scope="module", params=METHODS)
def method(request) -> str:
    """Every invariance below holds for both detectors."""
    return request.param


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
def cases(method, step_jitter, step_lattice, sloshing):
    """The scenes the method is tested on: as built (paper), with pressure noise (step)."""
    out = {"jitter": step_jitter, "lattice": step_lattice, "sloshing": sloshing}
    if method == "step":
        out = {
            name: (noisy(frame, seed), constants)
            for seed, (name, (frame, constants)) in enumerate(out.items())
        }
    return out


@pytest.fixture(scope="module")
def reference(method, cases):
    out = {}
    for name, (frame, constants) in cases.items():
        arrays = disc_arrays(frame, constants, method)
        assert np.count_nonzero(arrays["disc_count"] > 0) > 10, f"{name}: no flags to compare"
        out[name] = arrays
    return out


def assert_same_flags(
    ref: dict, got: dict, method: str, float_scale: float | None = 1.0, rtol: float = 0.0
):
    """Integer outputs identical; float outputs times ``float_scale`` within ``rtol``.

    The outputs without units (:data:`FLOATS`) are compared unscaled. With ``rtol > 0`` (a
    transformation that rounds) the floats are compared where the status is ``ok``: a
    *degenerate* sequence (two-valued, constant between its jumps) has a noise estimate made
    of round-off, which no tolerance relative to it bounds.
    """
    for name in FLAGS:
        a, b = ref[name], got[name]
        differ = int(np.count_nonzero(a != b))
        assert differ == 0, f"{name} differs for {differ} of {a.size} particles"
    if float_scale is None:
        return
    where = ref["disc_status"] == STATUS["ok"] if rtol else np.ones(ref["disc_status"].size, bool)
    assert np.count_nonzero(where) > 100
    scaled, unitless = FLOATS[method]
    for names, factor in ((scaled, float_scale), (unitless, 1.0)):
        for name in names:
            np.testing.assert_allclose(
                got[name][where],
                ref[name][where] * factor,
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
def test_translation_by_a_float32_shift(scene, method, reference, cases):
    frame, constants = cases[scene]
    moved, consts = translated(frame, constants, SHIFT)
    np.testing.assert_array_equal(  # the premise: differences unchanged bit for bit
        moved.pos[1:] - moved.pos[:-1], frame.pos[1:] - frame.pos[:-1]
    )
    assert_same_flags(reference[scene], disc_arrays(moved, consts, method), method)


def test_translation_of_a_jittered_case_by_1000_m_in_float64(method, reference, cases):
    """Positions kept in float64: r_ij changes by round-off only, far from 2h without ties."""
    frame, constants = cases["jitter"]
    moved, consts = translated(frame, constants, (1000.0, 0.0, 1000.0))
    assert_same_flags(reference["jitter"], disc_arrays(moved, consts, method), method, rtol=1e-9)


SHIFT_1000 = np.array([1000.0, 0.0, 1000.0])


def exact_pair(scene, precision: str, periodic: bool):
    """Two parts near the origin and the same moved by 1000 m, the shift exact in float64.

    ``float32``: the scene's float32-valued positions, shifted in float64 (exact).
    ``float64``: positions with float64 detail (a ``Posd`` file), taken as ``p = fl(q + S)``
    at 1000 m and ``p - S`` near the origin (exact by Sterbenz's lemma), so the pair differs
    by exactly S. ``periodic``: a period along x one spacing longer than the extent.
    """
    rng = np.random.default_rng(11)
    near, far = [], []
    for frame in scene.frames[:2]:
        q = frame.pos
        if precision == "float64":
            q = q + rng.normal(0.0, 1e-4, q.shape) * [1.0, 0.0, 1.0]
        p = q + SHIFT_1000
        near.append(dataclasses.replace(frame, pos=p - SHIFT_1000, notes=[]))
        far.append(dataclasses.replace(frame, pos=p, notes=[]))
        np.testing.assert_array_equal(near[-1].pos + SHIFT_1000, far[-1].pos)  # the premise
    constants = scene.constants
    if periodic:
        x = near[0].pos[:, 0]
        period = ((float(np.ptp(x)) + constants.dp, 0.0, 0.0),)
        constants = dataclasses.replace(
            constants, periodic=period, domain_min=None, domain_max=None
        )
    _, moved = translated(near[0], constants, SHIFT_1000)
    return (near, constants), (far, moved)


def all_stages(frames, constants, transform, method):
    settings = Settings().update({"discontinuities": {"method": method}})
    settings.coherent.transform = transform
    ctx = PartContext(frames[0], constants, settings, timeline=FramesTimeline(frames))
    return run_stages(ctx, plan(None))


#: Outputs that are positions: they move with the case (exactly, or to round-off of 1000 m).
POSITION_STATS = ("split_height",)
POSITION_COLUMNS = {"x": 0, "y": 1, "z": 2}


@pytest.mark.parametrize(
    "precision, periodic, transform",
    [
        ("float32", False, "scattered"),
        ("float64", False, "scattered"),
        ("float64", False, "grid"),
        ("float64", True, "scattered"),
        ("float64", True, "grid"),
    ],
)
def test_every_output_of_every_stage_unchanged_by_an_exact_1000_m_shift(
    precision, periodic, transform, method, sloshing_scene
):
    """The issue's test: a rigid shift of 1000 m leaves the flags (and all else) unchanged."""
    scene = sloshing_scene
    if method == "step":
        scene = dataclasses.replace(scene, frames=[noisy(f, k) for k, f in enumerate(scene.frames)])
    (near, c_near), (far, c_far) = exact_pair(scene, precision, periodic)
    ref = all_stages(near, c_near, transform, method)
    got = all_stages(far, c_far, transform, method)
    assert np.count_nonzero(ref.arrays["disc_count"] > 0) > 10
    if periodic:  # the period is used: some neighbours are reached through an image
        neigh = ref.results["neighbours"]
        i = neigh.centres[neigh.rows()]
        direct = np.abs(near[0].pos[i, 0] - near[0].pos[neigh.indices, 0])
        assert np.count_nonzero(direct > neigh.support) > 10
    for name in ("offsets", "indices", "distances", "displacements"):
        a, b = getattr(ref.results["neighbours"], name), getattr(got.results["neighbours"], name)
        np.testing.assert_array_equal(b, a, err_msg=name, strict=True)
    assert set(ref.arrays) == set(got.arrays)
    for name, a in ref.arrays.items():
        np.testing.assert_array_equal(got.arrays[name], a, err_msg=name, strict=True)
    assert set(ref.stats) == set(got.stats)
    for name, a in ref.stats.items():
        if name in POSITION_STATS:
            assert got.stats[name] - 1000.0 == pytest.approx(a, abs=1e-12), name
        else:
            np.testing.assert_equal(got.stats[name], a, err_msg=name)
    assert set(ref.tables) == set(got.tables)
    for name, table in ref.tables.items():
        other = got.tables[name]
        assert list(other.columns) == list(table.columns), name
        for col in table.columns:
            b = other[col].to_numpy()
            if col in POSITION_COLUMNS:
                b = b - SHIFT_1000[POSITION_COLUMNS[col]]  # exact (Sterbenz)
            np.testing.assert_array_equal(b, table[col].to_numpy(), err_msg=f"{name}.{col}")
    assert far[0].notes == near[0].notes == [], "exact positions: no round-off warning"


@pytest.fixture(scope="module")
def sloshing_scene():
    return scene_sloshing(dp=0.005, parts=2, seed=1)


def test_float32_positions_at_1000_m_get_the_roundoff_warning(step_lattice):
    """The issue's case: the file holds float32 positions shifted by (1000, 0, 1000) m.

    Rounding to float32 at 1000 m moves the positions by up to 3e-5 m: the lattice pairs at
    r = 2h fall either side, so the flags change and no search can undo it. The neighbours
    stage names the pairs within the round-off of 2h; the unshifted case has none to name.
    """
    frame, constants = step_lattice
    quiet = dataclasses.replace(frame, notes=[])
    ctx = run_stages(PartContext(quiet, constants, Settings()), plan(["neighbours"]))
    assert not [n for n in quiet.notes if "round-off" in n]

    moved, consts = translated(frame, constants, SHIFT_1000, to_float32=True)
    moved.notes = []
    ctx = run_stages(PartContext(moved, consts, Settings()), plan(["neighbours"]))
    neigh = ctx.results["neighbours"]
    (note,) = [n for n in moved.notes if "round-off" in n]
    eps = float32_roundoff(moved.pos, consts.dim)
    assert eps == pytest.approx(np.sqrt(2) * 6.1035e-5, rel=1e-4)  # float32 spacing at 1000 m
    # the count, against the plain set of unordered pairs (i, j) near 2h
    rows = np.repeat(np.arange(neigh.n_centres), neigh.counts)
    pairs = set()
    for row, j, r in zip(rows, neigh.indices, neigh.distances, strict=True):
        if neigh.support - r < eps:
            i = int(neigh.centres[row])
            pairs.add((min(i, int(j)), max(i, int(j))))
    assert len(pairs) > 100
    assert pairs_near_support(neigh, eps) == len(pairs)
    assert note.startswith(f"{len(pairs)} pairs lie within float32 round-off (8.6e-05 m")
    assert f"of 2h in {moved.source}: their neighbour status is decided by round-off" in note


def test_roundoff_warning_counts_each_pair_once_when_the_lists_are_in_blocks(step_lattice):
    """A part processed in blocks (chunk_entries) names the same pairs as the whole lists."""
    frame, constants = step_lattice
    notes = []
    for chunk in (0, 500):
        moved, consts = translated(frame, constants, SHIFT_1000, to_float32=True)
        moved.notes = []
        settings = Settings()
        settings.neighbours.chunk_entries = chunk
        ctx = run_stages(PartContext(moved, consts, settings), plan(["neighbours"]))
        blocks = getattr(ctx.results["neighbours"], "n_blocks", 1)
        assert (blocks > 1) == (chunk > 0)
        notes.append([n for n in moved.notes if "round-off" in n])
    assert len(notes[0]) == 1 and notes[1] == notes[0]


def test_float64_positions_at_1000_m_get_no_roundoff_warning(step_lattice):
    """The same shift kept in float64 (a Posd file): exact, nothing to warn of."""
    frame, constants = step_lattice
    moved, consts = translated(frame, constants, SHIFT_1000)
    moved.notes = []
    run_stages(PartContext(moved, consts, Settings()), plan(["neighbours"]))
    assert float32_roundoff(moved.pos, consts.dim) == 0.0
    assert not moved.notes


def test_roundoff_warning_reaches_the_run_warnings(tmp_path: Path):
    """Through ``dsph-post run`` on a bi4 run whose float32 positions sit at 1000 m."""
    scene = scene_pressure_step(dp=0.005, parts=1, seed=3, jitter=0.0)
    frame, consts = translated(scene.frames[0], scene.constants, SHIFT_1000, to_float32=True)
    scene = dataclasses.replace(scene, constants=consts, frames=[frame])
    run = write_run(scene, tmp_path / "run", formats=("bi4",))
    result = run_pipeline(run, tmp_path / "out", requests=["neighbours"])
    hits = [w for w in result.warnings if "pairs lie within float32 round-off" in w]
    assert len(hits) == 1 and "Part_0000.bi4" in hits[0]


@pytest.mark.parametrize("binary", [True, False])
def test_reordering_the_particles_in_the_file(binary, method, reference, cases, tmp_path: Path):
    """A PartVTK file written in a random particle order reads and flags the same."""
    frame, constants = cases["sloshing"]
    order = np.random.default_rng(5).permutation(frame.n)
    path = tmp_path / "PartAll_0001.vtk"
    # pressure and mass from the constants, as before (step: the noisy pressure, written)
    arrays = ["Idp", "Vel", "Rhop", "Type"] + (["Press"] if method == "step" else [])
    write_partvtk(path, frame, arrays=arrays, binary=binary, order=order)
    again = read_frame(path, constants)
    np.testing.assert_array_equal(again.idp, frame.idp)
    np.testing.assert_array_equal(again.pos, frame.pos)  # float32 values: exact both ways
    if method == "step":  # the file holds float32: the reference is the frame as written
        frame = dataclasses.replace(frame, press=again.press)
        ref = disc_arrays(frame, constants, method)
    else:
        ref = reference["sloshing"]
    assert_same_flags(ref, disc_arrays(again, constants, method), method)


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
def test_units_scaled_by_powers_of_two(scene, method, reference, cases):
    """Every scaled value is exact, lattice ties at 2h included: identical flags."""
    frame, constants = cases[scene]
    f, c, seq_scale = rescaled(frame, constants, length=1024.0, time=4.0, mass=0.125)
    assert_same_flags(reference[scene], disc_arrays(f, c, method), method, float_scale=seq_scale)


def test_units_metres_to_millimetres(method, reference, cases):
    """m -> mm, kg and s kept: r_ij and the sequences round, no pair is near 2h."""
    frame, constants = cases["jitter"]
    f, c, seq_scale = rescaled(frame, constants, length=1000.0, time=1.0, mass=1.0)
    got = disc_arrays(f, c, method)
    assert_same_flags(reference["jitter"], got, method, float_scale=seq_scale, rtol=1e-9)


@pytest.mark.parametrize("y", [0.0, 0.37, -12.5])
@pytest.mark.parametrize("scene", ["lattice", "sloshing"])
def test_2d_case_in_another_plane(scene, y, method, reference, cases):
    """A 2D case at y = const: the flags do not depend on the constant."""
    frame, constants = cases[scene]
    assert constants.data2d
    pos = frame.pos.copy()
    pos[:, 1] = y
    moved = dataclasses.replace(frame, pos=pos)
    consts = dataclasses.replace(constants, data2d_posy=y)
    assert_same_flags(reference[scene], disc_arrays(moved, consts, method), method)


def relabelled(frame: Frame, seed: int) -> tuple[Frame, np.ndarray]:
    """The frame with its Idp values permuted at random (sorted again by the new Idp).

    Returns the frame and ``where``: the new row of each old row.
    """
    new_idp = np.random.default_rng(seed).permutation(frame.n).astype(frame.idp.dtype)
    order = np.argsort(new_idp, kind="stable")  # new row k holds old row order[k]
    take = {name: getattr(frame, name)[order] for name in ("pos", "vel", "rho", "press", "mass")}
    ptype, mk = frame.ptype[order], None if frame.mk is None else frame.mk[order]
    moved = dataclasses.replace(frame, idp=new_idp[order], ptype=ptype, mk=mk, **take)
    where = np.empty(frame.n, dtype=np.int64)
    where[order] = np.arange(frame.n)
    return moved, where


def test_idp_relabelling_of_a_jittered_case(method, reference, cases):
    """New Idp values, the same particles: Idp only breaks ties of r_ij, which jitter avoids."""
    frame, constants = cases["jitter"]
    moved, where = relabelled(frame, seed=9)
    got = disc_arrays(moved, constants, method)
    back = {name: np.asarray(a)[where] for name, a in got.items()}
    assert_same_flags(reference["jitter"], back, method)


@pytest.mark.parametrize("scene", ["jitter", "lattice", "sloshing"])
def test_2d_case_rotated_by_a_quarter_turn(scene, method, reference, cases):
    """(x, z) -> (-z, x): exact in floating point, distances and ties kept, |g| the same.

    The step method's fit ``s ~ a + b . r`` swaps its columns, so its least squares round
    differently: its float outputs agree to round-off (measured 1.3e-15), the flags exactly.
    """
    frame, constants = cases[scene]
    pos = frame.pos.copy()
    pos[:, 0], pos[:, 2] = -frame.pos[:, 2], frame.pos[:, 0]
    moved = dataclasses.replace(frame, pos=pos)
    gx, gy, gz = constants.gravity
    consts = dataclasses.replace(constants, gravity=(-gz, gy, gx), domain_min=None, domain_max=None)
    rtol = 1e-9 if method == "step" else 0.0
    assert_same_flags(reference[scene], disc_arrays(moved, consts, method), method, rtol=rtol)
