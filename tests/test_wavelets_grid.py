"""The paper's grid transform (METHOD.md section 5, ``grid``)."""

from __future__ import annotations

import numpy as np
import pytest
import pywt

from dsph_post.errors import SettingsError
from dsph_post.synth.scenes import SCENES
from dsph_post.wavelets.grid import (
    bin_particles,
    bin_particles_reference,
    block_occupied,
    coefficient_cells,
    coefficient_cells_reference,
    grid_forward,
    grid_inverse,
)
from dsph_post.wavelets.threshold import coherent_vorticity


def _lattice(nx, nz, dp, jitter, seed=0):
    rng = np.random.default_rng(seed)
    gx, gz = np.meshgrid(np.arange(nx) * dp, np.arange(nz) * dp)
    pos = np.column_stack([gx.ravel(), gz.ravel()])
    return pos + rng.uniform(-jitter * dp, jitter * dp, size=pos.shape)


@pytest.mark.parametrize("case", ["lattice", "crowded", "uniform3d"])
def test_binning_matches_reference(case):
    rng = np.random.default_rng(1)
    if case == "lattice":
        pos, dp = _lattice(37, 11, 0.01, 0.3), 0.01
    elif case == "crowded":
        pos, dp = rng.random((3000, 2)) * [0.5, 0.2], 0.005
    else:
        pos, dp = rng.random((2000, 3)), 0.08
    fast, ref = bin_particles(pos, dp), bin_particles_reference(pos, dp)
    assert fast.shape == ref.shape
    assert all(s & (s - 1) == 0 for s in fast.shape)  # powers of two
    np.testing.assert_array_equal(fast.cell, ref.cell)
    np.testing.assert_array_equal(fast.captured, ref.captured)
    # one particle per cell, the one nearest the cell centre
    cap = np.flatnonzero(fast.captured)
    assert np.unique(fast.cell[cap]).size == cap.size == np.unique(fast.cell).size
    idx = np.array(np.unravel_index(fast.cell, fast.shape)).T
    d2 = np.sum((pos - (fast.origin + (idx + 0.5) * dp)) ** 2, axis=1)
    best = np.full(np.prod(fast.shape), np.inf)
    np.minimum.at(best, fast.cell, d2)
    np.testing.assert_array_equal(d2[cap], best[fast.cell[cap]])


def test_captured_fraction_lattice_versus_disorder():
    dp = 0.01
    # a lattice jittered by less than dp/4 sits one particle per cell: all captured ...
    assert bin_particles(_lattice(60, 30, dp, 0.1), dp).captured_fraction == 1.0
    # ... more jitter moves particles into their neighbours' cells
    assert bin_particles(_lattice(60, 30, dp, 0.4), dp).captured_fraction < 0.9
    # a fully disordered (Poisson) cloud of one particle per cell on average keeps
    # 1 - 1/e of its particles: about the paper's 60%
    rng = np.random.default_rng(2)
    n = 40000
    pos = rng.random((n, 2)) * [2.0, 2.0]  # 200 x 200 cells of dp, one particle each
    frac = bin_particles(pos, dp).captured_fraction
    assert frac == pytest.approx(1.0 - np.exp(-1.0), abs=0.01)


@pytest.mark.filterwarnings("ignore:Level value")  # pywt's note on short axes; they wrap
@pytest.mark.parametrize("shape, level", [((16, 8), 3), ((32, 16), 2), ((8, 8, 4), 2)])
def test_coefficient_cells_are_a_bijection(shape, level):
    cells = coefficient_cells(shape, level)
    flat = [cells[0].ravel()] + [c.ravel() for d in cells[1:] for c in d.values()]
    allc = np.concatenate(flat)
    np.testing.assert_array_equal(np.sort(allc), np.arange(np.prod(shape)))
    ref = coefficient_cells_reference(shape, level)
    # the same assignment, coefficient by coefficient, and shapes like pywt's
    coeffs = pywt.wavedecn(np.zeros(shape), "sym3", mode="periodization", level=level)
    assert cells[0].shape == coeffs[0].shape
    for lv, a in np.ndenumerate(cells[0]):
        assert ref[int(a)] == (0, "a" * len(shape), lv)
    for depth, (cd, pd) in enumerate(zip(cells[1:], coeffs[1:], strict=True)):
        j = level - depth  # pywt level of this dict (coarsest first)
        assert set(cd) == set(pd)
        for key, arr in cd.items():
            assert arr.shape == pd[key].shape
            for p, c in np.ndenumerate(arr):
                assert ref[int(c)] == (j, key, p)


def test_a_coefficient_sits_near_its_support():
    shape, level = (64, 32), 4
    wav = pywt.Wavelet("sym3")
    cells = coefficient_cells(shape, level)
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = np.zeros(shape)
        ij = (int(rng.integers(8, 56)), int(rng.integers(8, 24)))
        x[ij] = 1.0
        coeffs = grid_forward(x, 2, wav, level)
        finest = coeffs[-1]
        key = max(finest, key=lambda k: np.max(np.abs(finest[k])))
        p = np.unravel_index(np.argmax(np.abs(finest[key])), finest[key].shape)
        where = np.unravel_index(cells[-1][key][p], shape)
        assert max(abs(where[0] - ij[0]), abs(where[1] - ij[1])) <= 2


@pytest.mark.filterwarnings("ignore:Level value")
def test_grid_transform_is_pywt_wavedec2_and_orthonormal():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(64, 32))
    wav = pywt.Wavelet("sym3")
    ours = grid_forward(x, 2, wav, 3)
    theirs = pywt.wavedec2(x, "sym3", mode="periodization", level=3)
    np.testing.assert_array_equal(ours[0], theirs[0])
    for d, (h, v, dd) in zip(ours[1:], theirs[1:], strict=True):
        np.testing.assert_array_equal(d["da"], h)
        np.testing.assert_array_equal(d["ad"], v)
        np.testing.assert_array_equal(d["dd"], dd)
    energy = np.sum(ours[0] ** 2) + sum(np.sum(a**2) for d in ours[1:] for a in d.values())
    # to 1e-11: pywt tabulates sym3's filter with sum h^2 = 1 + 4.8e-12
    assert energy == pytest.approx(np.sum(x * x), rel=1e-10)
    np.testing.assert_allclose(grid_inverse(ours, 2, wav), x, atol=1e-12)
    # bior1.3 (the option) reconstructs exactly but is not orthonormal
    bi = grid_forward(x, 2, pywt.Wavelet("bior1.3"), 3)
    np.testing.assert_allclose(grid_inverse(bi, 2, pywt.Wavelet("bior1.3")), x, atol=1e-12)
    e_bi = np.sum(bi[0] ** 2) + sum(np.sum(a**2) for d in bi[1:] for a in d.values())
    assert abs(e_bi / np.sum(x * x) - 1.0) > 0.01


@pytest.fixture(scope="module")
def noisy_vortices():
    scene = SCENES["coherent-noise"](dp=0.0025, parts=1, seed=0, noise_sigma=0.5)
    frame, truth = scene.frames[0], scene.truth[0]
    fl = frame.fluid
    vol = frame.mass[fl] / frame.rho[fl]
    return frame.pos[fl], vol, frame.extra["Vor"][fl, 1], truth["vorticity_coherent"][fl]


@pytest.mark.parametrize("wavelet, c, min_corr", [("sym3", 2.0, 0.98), ("bior1.3", 2.0, 0.95)])
def test_grid_coherent_part_matches_the_vortices(noisy_vortices, wavelet, c, min_corr):
    pos, vol, vor, true = noisy_vortices
    res = coherent_vorticity(
        pos, vol, vor, 2, transform="grid", dp=0.0025, wavelet=wavelet, c=c, grid_details="all"
    )
    assert np.corrcoef(res.vorticity_coherent, true)[0, 1] >= min_corr
    assert res.noise_sigma == pytest.approx(0.5, rel=0.2)
    assert res.captured_fraction == 1.0  # a jittered lattice at rest
    assert res.options["grid_shape"] == (256, 128)
    # N counts every detail of the grid, the empty cells' included
    assert res.n_details == 256 * 128 - (256 >> 4) * (128 >> 4)
    np.testing.assert_allclose(res.vorticity_coherent + res.vorticity_incoherent, vor)
    detail = res.wavelet_level > 0
    np.testing.assert_array_equal(
        res.coherent[detail], np.abs(res.wavelet_coeff[detail]) > res.low_cut
    )


def test_grid_uncaptured_particles():
    rng = np.random.default_rng(5)
    n, dp = 5000, 0.01
    pos = rng.random((n, 2)) * [0.7, 0.7]  # disordered: about 1 - 1/e captured
    vor = np.exp(-np.sum((pos - 0.35) ** 2, axis=1) / 0.1**2) * 5.0 + rng.normal(0, 0.2, n)
    res = coherent_vorticity(pos, np.full(n, dp * dp), vor, 2, transform="grid", dp=dp)
    unc = ~res.captured
    assert 0.5 < res.captured_fraction < 0.8
    assert np.isnan(res.wavelet_coeff[unc]).all() and np.isfinite(res.wavelet_coeff[~unc]).all()
    assert (res.wavelet_level[unc] == -1).all() and not res.coherent[unc].any()
    assert not res.coherent_high[unc].any()
    # every particle reads the coherent field of the cell it lies in
    assert np.isfinite(res.vorticity_coherent).all()
    cells = bin_particles(pos, dp).cell
    same = cells[unc]
    owner = {int(c): i for i, c in enumerate(cells) if res.captured[i]}  # test-side lookup
    partner = np.array([owner[int(c)] for c in same])
    np.testing.assert_array_equal(res.vorticity_coherent[unc], res.vorticity_coherent[partner])


def test_grid_3d_and_settings():
    rng = np.random.default_rng(6)
    n, dp = 4000, 0.02
    pos = rng.random((n, 3)) * [0.3, 0.3, 0.3]
    vor = rng.normal(size=(n, 3))
    res = coherent_vorticity(pos, np.full(n, dp**3), vor, 3, transform="grid", dp=dp)
    assert res.vorticity_coherent.shape == (n, 3)
    np.testing.assert_allclose(res.vorticity_coherent + res.vorticity_incoherent, vor)
    with pytest.raises(SettingsError, match="dp"):
        coherent_vorticity(pos, np.ones(n), vor, 3, transform="grid")
    with pytest.raises(SettingsError, match="wavelet"):
        coherent_vorticity(pos, np.ones(n), vor, 3, transform="grid", dp=dp, wavelet="nope")
    with pytest.raises(SettingsError, match="level"):
        coherent_vorticity(pos, np.ones(n), vor, 3, transform="grid", dp=dp, level=9)


@pytest.mark.realdata
def test_real_sloshing_run_captured_fraction(dsph_data):
    from dsph_post.io import partvtk

    run = dsph_data / "v5.4-CaseSloshingMotion_dp0.004_out" / "particles"
    fractions = []
    for part in (0, 50, 100):
        raw = partvtk.read(run / f"PartFluid_{part:04d}.vtk")
        fractions.append(bin_particles(raw.arrays["pos"][:, [0, 2]], 0.004).captured_fraction)
    assert fractions[0] == 1.0  # GenCase's lattice
    # after a second of sloshing the particles have left the lattice (measured 0.89-0.93)
    assert all(0.8 < f < 0.97 for f in fractions[1:])


def test_empty_cells_drag_the_iteration_to_a_collapse():
    # a Lamb-Oseen vortex with 5% noise fills 4,661 of 8,192 cells: the empty cells' exact
    # zero details pull the subset variance to 0 (reported, not looped); thresholding only
    # the details of occupied blocks converges
    scene = SCENES["lamb-oseen"](dp=0.005, parts=1, seed=0)
    frame, truth = scene.frames[0], scene.truth[0]
    fl = frame.fluid
    true = truth["vorticity"][fl]
    sigma = 0.05 * np.max(true)
    vor = true + np.random.default_rng(0).normal(0.0, sigma, true.size)
    vol = frame.mass[fl] / frame.rho[fl]
    every = coherent_vorticity(
        frame.pos[fl], vol, vor, 2, transform="grid", dp=0.005, grid_details="all"
    )
    assert every.collapsed and not every.converged and every.low_cut == 0.0
    assert every.coherent[every.captured].all()
    occ = coherent_vorticity(frame.pos[fl], vol, vor, 2, transform="grid", dp=0.005)
    assert occ.converged and not occ.collapsed and occ.iterations <= 10
    assert occ.n_details < every.n_details
    assert np.corrcoef(occ.vorticity_coherent, true)[0, 1] > 0.98
    assert occ.noise_sigma == pytest.approx(sigma, rel=0.2)
    with pytest.raises(SettingsError, match="grid_details"):
        coherent_vorticity(frame.pos[fl], vol, vor, 2, transform="grid", dp=0.005, grid_details="x")


def test_block_occupancy():
    occ = np.zeros((8, 4), dtype=bool)
    occ[5, 1] = True
    np.testing.assert_array_equal(np.argwhere(block_occupied(occ, 1)), [[2, 0]])
    np.testing.assert_array_equal(np.argwhere(block_occupied(occ, 2)), [[1, 0]])
    assert block_occupied(occ, 2).shape == (2, 1)


def test_cell_multiple_of_dp_and_auto():
    from dsph_post.wavelets.grid import grid_cell_size

    dp = 0.01
    pos = _lattice(100, 40, dp, 0.1, seed=2)
    assert grid_cell_size(pos, dp, 1.3) == pytest.approx(0.013)
    auto = grid_cell_size(pos, dp, "auto")
    extent = float(np.max(np.ptp(pos, axis=0)))
    # the largest power of two of cells no smaller than dp, first and last centres on the
    # extreme particles along the longest axis
    assert dp <= auto < 2 * dp
    n = round(extent / auto) + 1
    assert n & (n - 1) == 0 and extent / auto == pytest.approx(n - 1)
    binning = bin_particles(pos, auto)
    assert binning.shape[0] == n  # the grid fits the domain: no cell column to spare
    for bad in (0.0, -1.0, "big", True):
        with pytest.raises(SettingsError, match="cell"):
            grid_cell_size(pos, dp, bad)


def test_cells_coarser_than_dp_capture_dp_over_cell_squared():
    # a jittered lattice keeps its order: cells of 1.3 dp capture about (1 / 1.3)^2 of it
    dp = 0.01
    pos = _lattice(200, 100, dp, 0.1, seed=4)
    vor = np.random.default_rng(4).normal(size=pos.shape[0])
    vol = np.full(pos.shape[0], dp * dp)
    one = coherent_vorticity(pos, vol, vor, 2, transform="grid", dp=dp)
    coarse = coherent_vorticity(pos, vol, vor, 2, transform="grid", dp=dp, cell=1.3)
    assert one.captured_fraction == 1.0
    assert coarse.captured_fraction == pytest.approx((1 / 1.3) ** 2, abs=0.03)
    assert coarse.options["grid_cell_size"] == pytest.approx(0.013)
