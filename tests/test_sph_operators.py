"""SPH operators: vorticity, eqn-1 acceleration, segmentwise acceleration.

Fast against the reference loops, exactness on linear fields, the synthetic scenes with
known answers, and DualSPHysics's PartVTK ``Vor`` and ``Ace`` on the real v5.0 part.
"""

from __future__ import annotations

import numpy as np
import pytest

from dsph_post.errors import SettingsError
from dsph_post.sph.kernels import get_kernel, kernel_of_case
from dsph_post.sph.neighbours import find_neighbours
from dsph_post.sph.operators import (
    acceleration,
    acceleration_reference,
    correction_matrices,
    segment_acceleration,
    segment_acceleration_reference,
    segment_h,
    vorticity,
    vorticity_reference,
)
from dsph_post.synth.scenes import SCENES

F32_EPS = float(np.finfo(np.float32).eps)


def cloud(dim, n=400, seed=0, periodic=()):
    """A jittered lattice in the unit square / cube with random fields, and its lists."""
    rng = np.random.default_rng(seed)
    side = int(round(n ** (1 / dim)))
    dp = 1.0 / side
    g = (np.arange(side) + 0.5) * dp
    grids = np.meshgrid(*([g] * dim), indexing="ij")
    pts = np.stack([a.ravel() for a in grids], axis=1)
    pts += rng.uniform(-0.1, 0.1, pts.shape) * dp
    pos = np.zeros((pts.shape[0], 3))
    pos[:, [0, 2] if dim == 2 else [0, 1, 2]] = pts
    m = pos.shape[0]
    h = 1.3 * dp
    fields = dict(
        vel=rng.normal(0, 1, (m, 3)) * (np.array([1, 0, 1]) if dim == 2 else 1),
        rho=rng.uniform(990, 1010, m),
        press=rng.uniform(-50, 500, m),
        mass=np.full(m, 1000 * dp**dim) * rng.uniform(0.98, 1.02, m),
        boundary=rng.random(m) < 0.2,
    )
    centres = np.flatnonzero(~fields["boundary"])
    nb = find_neighbours(pos, 2 * h, centres, dim=dim, periodic=periodic)
    return pos, h, nb, fields


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("corrected", [False, True])
@pytest.mark.parametrize("volume", ["centre", "neighbour"])
def test_vorticity_matches_reference(dim, corrected, volume):
    pos, h, nb, f = cloud(dim, periodic=((1.0, 0, 0),))
    k = get_kernel("wendland", dim)
    args = (nb, f["vel"], f["mass"], f["rho"], k, h)
    fast, fb = vorticity(*args, corrected=corrected, volume=volume, return_fallback=True)
    ref = vorticity_reference(*args, corrected=corrected, volume=volume)
    scale = np.abs(ref).max()
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12 * scale)
    assert scale > 1
    if dim == 2:
        assert np.all(fast[:, [0, 2]] == 0)
    assert not fb.any() or corrected
    # a per-row smoothing length is honoured (only inside the lists' support)
    hr = h * np.linspace(0.8, 1.0, nb.n_centres)
    fast = vorticity(nb, f["vel"], f["mass"], f["rho"], k, hr, volume=volume)
    ref = vorticity_reference(nb, f["vel"], f["mass"], f["rho"], k, hr, volume=volume)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("dim", [2, 3])
def test_corrected_vorticity_is_exact_for_linear_fields_up_to_the_edge(dim):
    # no period: the cloud's edges are free surfaces with half-empty neighbourhoods
    pos, h, nb, f = cloud(dim, n=500 if dim == 2 else 729, seed=1)
    rng = np.random.default_rng(2)
    a = rng.normal(size=(3, 3))
    if dim == 2:
        a[1, :] = a[:, 1] = 0
    vel = pos @ a.T + 0.3  # v = A x + c
    curl = np.array([a[2, 1] - a[1, 2], a[0, 2] - a[2, 0], a[1, 0] - a[0, 1]])
    k = get_kernel("wendland", dim)
    om, fb = vorticity(nb, vel, f["mass"], f["rho"], k, h, corrected=True, return_fallback=True)
    assert not fb.any()
    np.testing.assert_allclose(om[:, 1], curl[1], atol=1e-10)
    if dim == 3:
        np.testing.assert_allclose(om, np.broadcast_to(curl, om.shape), atol=1e-10)
    plain = vorticity(nb, vel, f["mass"], f["rho"], k, h)
    assert np.abs(plain[:, 1] - curl[1]).max() > 0.1 * abs(curl[1])  # the edge needs it


def test_correction_falls_back_where_the_matrix_is_singular():
    # a particle with one neighbour (rank 1 in 2D) and a pair on a line, beside a full lattice
    x, z = np.meshgrid(np.arange(10) * 0.1, np.arange(10) * 0.1, indexing="ij")
    pos = np.zeros((103, 3))
    pos[:100, 0], pos[:100, 2] = x.ravel(), z.ravel()
    pos[100] = [5.0, 0, 5.0]
    pos[101] = [5.1, 0, 5.0]
    pos[102] = [9.0, 0, 9.0]  # isolated
    nb = find_neighbours(pos, 0.26, dim=2)
    vel = np.zeros((103, 3))
    vel[:, 0] = pos[:, 2]
    mass, rho = np.full(103, 10.0), np.full(103, 1000.0)
    k = get_kernel("wendland", 2)
    _, fb_l = correction_matrices(nb, mass, rho, k, 0.13)
    om, fb = vorticity(nb, vel, mass, rho, k, 0.13, corrected=True, return_fallback=True)
    np.testing.assert_array_equal(fb, fb_l)
    assert fb[100] and fb[101] and fb[102] and not fb[:100].any()
    plain = vorticity(nb, vel, mass, rho, k, 0.13)
    np.testing.assert_array_equal(om[fb], plain[fb])  # the fallback is the uncorrected value
    assert om[102, 1] == 0
    np.testing.assert_allclose(om[:100, 1], 1.0, atol=1e-12)  # d vx / dz = 1


def test_vorticity_of_a_periodic_cloud_is_shift_invariant():
    """Across the period the displacement of the image is used: shifting every particle
    along the period (and wrapping) changes nothing."""
    pos, h, nb, f = cloud(2, seed=3, periodic=((1.0, 0, 0),))
    k = get_kernel("wendland", 2)
    om = vorticity(nb, f["vel"], f["mass"], f["rho"], k, h)
    moved = pos.copy()
    moved[:, 0] = np.mod(moved[:, 0] + 0.37, 1.0)
    nb2 = find_neighbours(moved, 2 * h, nb.centres, dim=2, periodic=((1.0, 0, 0),))
    om2 = vorticity(nb2, f["vel"], f["mass"], f["rho"], k, h)
    np.testing.assert_allclose(om2, om, atol=1e-9 * np.abs(om).max())
    wrong = nb.displacements.copy()
    rows = nb.rows()
    assert np.abs(pos[nb.centres[rows]] - pos[nb.indices] - wrong).max() > 0.9  # pairs across


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize(
    ("name", "tensile"), [("wendland", False), ("cubic", True), ("quadratic", False)]
)
def test_acceleration_matches_reference(dim, name, tensile):
    pos, h, nb, f = cloud(dim, periodic=((1.0, 0, 0),), seed=4)
    k = get_kernel(name, dim)
    rows = np.arange(0, nb.n_centres, 3)
    args = (nb, f["vel"], f["press"], f["mass"], f["rho"], f["boundary"], k, h, 30.0, 0.05)
    kw = dict(visco_bound_factor=0.5, gravity=(0, 0, -9.81), rows=rows, tensile=tensile)
    fast = acceleration(*args, **kw)
    ref = acceleration_reference(*args, **kw)
    assert fast.shape == (rows.size, 3)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    full = acceleration(*args, visco_bound_factor=0.5, tensile=tensile)
    np.testing.assert_array_equal(full[rows], fast)
    if tensile:
        plain = acceleration(*args, **{**kw, "tensile": False})
        assert np.abs(plain - fast).max() > 0


def test_acceleration_viscosity_only_on_approaching_pairs_and_boundary_factor():
    # two particles: with no pressure only the artificial viscosity acts
    pos = np.array([[0.0, 0, 0], [0.01, 0, 0]])
    k = get_kernel("wendland", 2)
    h = 0.01
    nb = find_neighbours(pos, 2 * h, [0], dim=2)
    rho, mass, press = np.full(2, 1000.0), np.full(2, 0.1), np.zeros(2)
    approach = np.array([[1.0, 0, 0], [0, 0, 0]])
    args = (nb, approach, press, mass, rho)
    fluid = acceleration(*args, np.zeros(2, bool), k, h, 10.0, 0.1, gravity=(0, 0, 0))
    wall = acceleration(*args, np.array([False, True]), k, h, 10.0, 0.1, 0.5, (0, 0, 0))
    dot = -0.01  # v_ij . r_ij
    mu = h * dot / (0.01**2 + 0.01 * h**2)
    expect = -0.1 * (-0.1 * 10.0 * mu / 1000.0) * k.grad_factor(0.01, h) * (-0.01)
    assert fluid[0, 0] == pytest.approx(expect) and fluid[0, 0] < 0  # it brakes particle 0
    assert wall[0, 0] == pytest.approx(0.5 * expect)
    recede = acceleration(nb, -approach, press, mass, rho, np.zeros(2, bool), k, h, 10.0, 0.1,
                          gravity=(0, 0, 0))  # fmt: skip
    assert np.all(recede == 0)


@pytest.mark.parametrize("norm", ["analytic", "shepard"])
def test_segment_acceleration_matches_reference(norm):
    pos, h, nb, f = cloud(2, periodic=((1.0, 0, 0),), seed=5)
    rng = np.random.default_rng(6)
    disc_first = np.where(rng.random(nb.n_centres) < 0.4, rng.integers(3, 12, nb.n_centres), 0)
    k = get_kernel("wendland", 2)
    args = (nb, disc_first, f["vel"], f["press"], f["mass"], f["rho"], f["boundary"], k, 30.0, 0.05)
    a1, h1 = segment_acceleration(*args, segment_norm=norm)
    r1, rh = segment_acceleration_reference(*args, segment_norm=norm)
    np.testing.assert_allclose(h1, rh, rtol=1e-15)
    np.testing.assert_allclose(a1, r1, rtol=0, atol=1e-12 * np.abs(r1).max())
    assert a1.shape[0] == np.count_nonzero(disc_first)
    # h1: 2 h1 midway between neighbour k and k + 1 (1-based)
    rows, hh = segment_h(nb, disc_first)
    c = rows[0]
    d = nb.of(c)[1]
    kk = disc_first[c]
    assert 2 * hh[0] == pytest.approx(0.5 * (d[kk - 1] + d[kk]))
    # rows without a break, asked for explicitly, are NaN
    none = np.flatnonzero(disc_first == 0)[:3]
    a0, h0 = segment_acceleration(*args, rows=none)
    assert np.isnan(a0).all() and np.isnan(h0).all()


@pytest.mark.parametrize("dim", [2, 3])
def test_segment_covering_the_whole_neighbourhood_with_h_is_the_full_acceleration(dim):
    pos, h, nb, f = cloud(dim, seed=7)
    k = get_kernel("wendland", dim)
    rows = np.flatnonzero(nb.counts >= 2)
    whole = nb.counts.copy()
    common = (f["vel"], f["press"], f["mass"], f["rho"], f["boundary"], k)
    a1, h1 = segment_acceleration(nb, whole, *common, 30.0, 0.05, 0.7, rows=rows,
                                  h1=np.full(rows.size, h))  # fmt: skip
    a = acceleration(nb, *common, h, 30.0, 0.05, 0.7, rows=rows)
    np.testing.assert_allclose(a1, a, rtol=1e-12, atol=1e-12 * np.abs(a).max())
    np.testing.assert_array_equal(h1, h)


def test_shepard_sum_of_a_complete_neighbourhood_is_one():
    # pressure-free, motion-free lattice with gravity off: the Shepard-normalised segment
    # acceleration of a constant pressure gradient equals the analytic one / S, S ~ 1
    sc = SCENES["hydrostatic"](dp=0.01, parts=1)
    fr, c = sc.frames[0], sc.constants
    fl = np.flatnonzero(fr.fluid)
    nb = find_neighbours(fr.pos, 2 * c.h, fl, dim=2, idp=fr.idp)
    k = kernel_of_case(c)
    interior = sc.truth[0]["interior"][fl]
    rows = np.flatnonzero(interior)
    common = (nb, nb.counts, fr.vel, fr.press, fr.mass, fr.rho, ~fr.fluid, k, c.cs0, c.visco)
    h1 = np.full(rows.size, c.h)
    an, _ = segment_acceleration(*common, rows=rows, h1=h1, gravity=(0, 0, 0))
    sh, _ = segment_acceleration(
        *common, rows=rows, h1=h1, gravity=(0, 0, 0), segment_norm="shepard"
    )
    ratio = an[:, 2] / sh[:, 2]
    np.testing.assert_allclose(ratio, 1.0, atol=0.01)


def test_bad_arguments():
    pos, h, nb, f = cloud(2, n=100)
    k = get_kernel("wendland", 2)
    with pytest.raises(SettingsError):
        vorticity(nb, f["vel"][:5], f["mass"], f["rho"], k, h)
    with pytest.raises(SettingsError):
        vorticity(nb, f["vel"], f["mass"], f["rho"], k, -h)
    with pytest.raises(SettingsError):
        vorticity(nb, f["vel"], f["mass"], f["rho"], k, h, volume="mine")
    with pytest.raises(SettingsError, match="exceeds the neighbour lists' support"):
        vorticity(nb, f["vel"], f["mass"], f["rho"], k, 1.01 * h)
    args = (nb, f["vel"], f["press"], f["mass"], f["rho"], f["boundary"], k, h, 30.0, 0.05)
    with pytest.raises(SettingsError):
        acceleration(*args, tensile=True)  # Wendland has none
    with pytest.raises(SettingsError):
        acceleration(*args, rows=[nb.n_centres])
    seg = (nb, nb.counts, f["vel"], f["press"], f["mass"], f["rho"], f["boundary"], k, 30.0, 0.05)
    with pytest.raises(SettingsError, match="segment 1 must end before"):
        segment_acceleration(*seg)
    with pytest.raises(SettingsError):
        segment_acceleration(*seg[:1], nb.counts[:3], *seg[2:])
    with pytest.raises(SettingsError):
        segment_acceleration(*seg[:1], np.minimum(nb.counts, 1), *seg[2:], segment_norm="x")
    nb.displacements = None
    with pytest.raises(SettingsError, match="displacements"):
        vorticity(nb, f["vel"], f["mass"], f["rho"], k, h)


# --------------------------------------------------------------------------------------
# synthetic scenes with known answers
# --------------------------------------------------------------------------------------


def _scene_lists(scene):
    fr, c = scene.frames[0], scene.constants
    fl = np.flatnonzero(fr.fluid)
    nb = find_neighbours(fr.pos, 2 * c.h, fl, dim=c.dim, periodic=c.periodic, idp=fr.idp)
    return fr, c, fl, nb


@pytest.mark.parametrize("dp", [0.01, 0.005])
def test_solid_body_rotation_gives_twice_omega(dp):
    sc = SCENES["rotation"](dp=dp, parts=1)
    fr, c, fl, nb = _scene_lists(sc)
    k = kernel_of_case(c)
    truth = sc.truth[0]["vorticity"][fl]
    omega = float(sc.truth[0]["omega"])
    plain = vorticity(nb, fr.vel, fr.mass, fr.rho, k, c.h)[:, 1]
    corr, fb = vorticity(nb, fr.vel, fr.mass, fr.rho, k, c.h, corrected=True, return_fallback=True)
    # interior: a complete neighbourhood, at least 2h below the highest fluid particle
    top = fr.pos[fl, 2].max()
    interior = fr.pos[fl, 2] < top - 2 * c.h - 0.05 * dp
    assert interior.sum() > 100
    err = np.abs(plain - truth)
    assert np.median(err[interior]) < 0.02 * 2 * omega
    assert err[~interior].max() > 0.2 * 2 * omega  # the free surface without correction
    assert not fb.any()
    # corrected: exact up to the float32 rounding of the positions, free surface included
    np.testing.assert_allclose(corr[:, 1], truth, atol=1e-5 * 2 * omega)


@pytest.mark.parametrize("dp", [0.01, 0.005])
def test_hydrostatic_acceleration_vanishes_away_from_walls(dp):
    sc = SCENES["hydrostatic"](dp=dp, parts=1)
    fr, c, fl, nb = _scene_lists(sc)
    k = kernel_of_case(c)
    interior = sc.truth[0]["interior"][fl]
    assert interior.sum() > 50
    a = acceleration(nb, fr.vel, fr.press, fr.mass, fr.rho, ~fr.fluid, k, c.h, c.cs0, c.visco,
                     c.visco_bound_factor, c.gravity)  # fmt: skip
    g = abs(c.gravity[2])
    err = np.linalg.norm(a[interior], axis=1)
    assert np.max(err) < 0.03 * g  # docs/sph.md: 1.7% of g at dp 0.01
    assert np.all(a[:, 1] == 0)
    # with the exact constants the imbalance is of the same size (lattice error dominates)
    ke = kernel_of_case(c, "exact")
    ae = acceleration(nb, fr.vel, fr.press, fr.mass, fr.rho, ~fr.fluid, ke, c.h, c.cs0, c.visco,
                      c.visco_bound_factor, c.gravity)  # fmt: skip
    assert np.max(np.linalg.norm(ae[interior], axis=1)) < 0.03 * g


# --------------------------------------------------------------------------------------
# DualSPHysics PartVTK on the real v5.0 part (docs/sph.md)
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def partvtk(allvars, run2d):
    """vtkAll_0050.vtk (PartVTK output of Part_0050.bi4, all particles) as a frame."""
    from dsph_post.io import read_frame
    from dsph_post.io.casexml import read_case_xml

    case = read_case_xml(run2d / "CaseOpenFtMove.xml")
    frame = read_frame(allvars / "vtkAll_0050.vtk", case)
    fl = np.flatnonzero(frame.fluid)
    # PartVTK's neighbours: every particle type, the period ignored (docs/sph.md)
    nb = find_neighbours(frame.pos, 2 * case.h, fl, dim=2, idp=frame.idp)
    x = frame.pos[fl, 0]
    lo, hi = case.domain_min[0], case.domain_max[0]
    near = (x < lo + 2 * case.h) | (x > hi - 2 * case.h)  # neighbours across the period
    return frame, case, fl, nb, near


@pytest.mark.realdata
def test_vorticity_equals_partvtk_vor_bit_for_bit(partvtk, run2d):
    """With the h of the bi4 head (float32-rounded, which PartVTK reads), the float64 sum
    rounded to float32 is PartVTK's Vor exactly, for every fluid particle."""
    from dsph_post.io.bi4 import read_head

    frame, case, fl, nb, near = partvtk
    head = read_head(run2d / "data" / "Part_Head.ibi4")
    assert head.h != case.h and head.h == pytest.approx(case.h, rel=1e-7)
    k = get_kernel("wendland", 2)  # PartVTK's kernel, whatever the run used
    om = vorticity(nb, frame.vel, frame.mass, frame.rho, k, head.h)
    vor = frame.extra["Vor"][fl]
    np.testing.assert_array_equal(om.astype(np.float32), vor)
    assert near.sum() > 100  # explicitly: the particles within 2h of the periodic x limits
    np.testing.assert_array_equal(om[near].astype(np.float32), vor[near])
    assert np.abs(vor[:, 1]).max() > 10  # a real, non-trivial field


@pytest.mark.realdata
def test_vorticity_equals_partvtk_vor_for_every_fluid_particle(partvtk):
    frame, case, fl, nb, near = partvtk
    k = get_kernel("wendland", 2)
    om = vorticity(nb, frame.vel, frame.mass, frame.rho, k, case.h)  # the case XML's h
    vor = frame.extra["Vor"][fl].astype(np.float64)
    # float32 precision of the sum: an ulp of the stored value plus eps32 times the sum of
    # the magnitudes of the terms
    rows = nb.rows()
    i, j, d = fl[rows], nb.indices, nb.displacements
    dv = frame.vel[i] - frame.vel[j]
    terms = k.grad_factor(nb.distances, case.h) * frame.mass[j] / frame.rho[i]
    terms = np.abs(terms * (dv[:, 2] * d[:, 0] - dv[:, 0] * d[:, 2]))
    mag = np.bincount(rows, weights=terms, minlength=fl.size)
    ulp = np.spacing(np.abs(vor[:, 1]).astype(np.float32)).astype(np.float64)
    tol = ulp + F32_EPS * mag
    err = np.abs(om[:, 1] - vor[:, 1])
    assert np.all(err <= tol), f"{np.count_nonzero(err > tol)} particles off"
    assert np.all(err[near] <= tol[near])
    assert np.all(vor[:, [0, 2]] == 0) and np.all(om[:, [0, 2]] == 0)
    # the other density convention (m_j / rho_j, METHOD.md) misses PartVTK by far more
    other = vorticity(nb, frame.vel, frame.mass, frame.rho, k, case.h, volume="neighbour")
    assert np.count_nonzero(np.abs(other[:, 1] - vor[:, 1]) > tol) > fl.size // 4
    # and so does leaving out the boundary particles as neighbours
    only_fluid = find_neighbours(frame.pos[fl], 2 * case.h, dim=2, idp=frame.idp[fl])
    only_fluid.indices = fl[only_fluid.indices]
    only_fluid.centres = fl[only_fluid.centres]
    off = vorticity(only_fluid, frame.vel, frame.mass, frame.rho, k, case.h)
    assert np.count_nonzero(np.abs(off[:, 1] - vor[:, 1]) > tol) > 100


@pytest.mark.realdata
def test_partvtk_ignores_the_period(partvtk):
    """PartVTK's Vor near x = 0 and x = 3 is the sum over the one side only.

    With the period, those particles gain ~10 neighbours across it: the vorticity changes
    there and only there, and the neighbourhood becomes complete (the kernel-gradient sum
    sum_j V_j grad W_ij, zero for a complete one, drops to interior values).
    """
    frame, case, fl, nb, near = partvtk
    k = get_kernel("wendland", 2)
    per = find_neighbours(frame.pos, 2 * case.h, fl, dim=2, periodic=case.periodic, idp=frame.idp)
    assert np.all(per.counts[~near] == nb.counts[~near])
    assert per.counts[near].sum() > nb.counts[near].sum() + 500
    om_p = vorticity(per, frame.vel, frame.mass, frame.rho, k, case.h)[:, 1]
    om = vorticity(nb, frame.vel, frame.mass, frame.rho, k, case.h)[:, 1]
    np.testing.assert_array_equal(om_p[~near], om[~near])
    vor = frame.extra["Vor"][fl, 1].astype(np.float64)
    assert np.median(np.abs(om_p[near] - vor[near])) > 1e-3

    def gradient_sum(lists):
        w = k.grad_factor(lists.distances, case.h) * frame.mass[lists.indices] / 1000.0
        s = [np.bincount(lists.rows(), weights=w * lists.displacements[:, a], minlength=fl.size)
             for a in (0, 2)]  # fmt: skip
        return np.hypot(*s)

    deep = near & (frame.pos[fl, 2] > 0.1) & (frame.pos[fl, 2] < 0.3)  # away from floor, surface
    assert deep.sum() > 20
    assert np.median(gradient_sum(per)[deep]) < 0.1 * np.median(gradient_sum(nb)[deep])


@pytest.mark.realdata
def test_acceleration_equals_partvtk_ace(partvtk):
    """Median 2e-6 m/s^2 with the case XML's h (4e-7 with the bi4 head's)."""
    frame, case, fl, nb, near = partvtk
    k = get_kernel("wendland", 2)
    # PartVTK: gravity included, alpha doubled, pressure from its own density (the EOS)
    args = (nb, frame.vel, case.eos_pressure(frame.rho), frame.mass, frame.rho, ~frame.fluid)
    a = acceleration(*args, k, case.h, case.cs0, 2 * case.visco, case.visco_bound_factor,
                     case.gravity)  # fmt: skip
    ace = frame.extra["Ace"][fl].astype(np.float64)
    err = np.linalg.norm(a - ace, axis=1)
    assert np.median(err) < 1e-5
    assert np.median(err[near]) < 1e-5
    assert np.max(err) < 1e-4 and np.abs(ace).max() > 100
    # the run's own alpha, or the exact Wendland constants, are clearly not PartVTK's
    a1 = acceleration(*args, k, case.h, case.cs0, case.visco, case.visco_bound_factor,
                      case.gravity)  # fmt: skip
    assert np.median(np.linalg.norm(a1 - ace, axis=1)) > 1e-2
    ke = get_kernel("wendland", 2, "exact")
    ae = acceleration(*args, ke, case.h, case.cs0, 2 * case.visco, case.visco_bound_factor,
                      case.gravity)  # fmt: skip
    assert np.median(np.linalg.norm(ae - ace, axis=1)) > 1e-5
