"""The iterative threshold (paper eqn 5) and the coherent / incoherent split (METHOD.md 5)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dsph_post.errors import InputError, SettingsError
from dsph_post.synth.scenes import SCENES
from dsph_post.wavelets.threshold import (
    coherent_vorticity,
    iterative_threshold,
    iterative_threshold_reference,
)


def _noise_plus_signal(n=20000, sigma=1.0, n_big=40, big=30.0, seed=0, k=None):
    rng = np.random.default_rng(seed)
    shape = (n,) if k is None else (n, k)
    d = rng.normal(0.0, sigma, size=shape)
    d[:n_big] += big * rng.choice([-1.0, 1.0], size=(n_big,) + shape[1:])
    return d


@pytest.mark.parametrize("c", [2.0 / 3.0, 2.0])
@pytest.mark.parametrize("variance", ["subset", "all"])
@pytest.mark.parametrize("k", [None, 3])
def test_fast_matches_reference(c, variance, k):
    d = _noise_plus_signal(n=3000, seed=1, k=k)
    fast = iterative_threshold(d, c=c, variance=variance)
    ref = iterative_threshold_reference(d, c=c, variance=variance)
    assert fast.iterations == ref.iterations
    assert (fast.converged, fast.collapsed) == (ref.converged, ref.collapsed)
    np.testing.assert_allclose(fast.sigma2, ref.sigma2, rtol=1e-12)
    assert math.isclose(fast.high_cut, ref.high_cut, rel_tol=1e-12)
    assert math.isclose(fast.low_cut, ref.low_cut, rel_tol=1e-12)
    np.testing.assert_array_equal(fast.coherent, ref.coherent)
    np.testing.assert_array_equal(fast.coherent_high, ref.coherent_high)


@pytest.mark.parametrize("variance", ["subset", "all"])
def test_iteration_follows_eqn5(variance):
    d = _noise_plus_signal(n=5000, seed=2)
    res = iterative_threshold(d, variance=variance)
    n, c, d2 = d.size, 2.0 / 3.0, d * d
    assert res.sigma2[0] == pytest.approx(np.mean(d2), rel=1e-14)
    assert res.high_cut == pytest.approx(math.sqrt(c * np.mean(d2) * math.log(n)), rel=1e-14)
    for k in range(res.iterations):
        eps = math.sqrt(c * res.sigma2[k] * math.log(n))
        below = d2[d2 < eps * eps]
        m = n if variance == "all" else below.size
        assert res.sigma2[k + 1] == pytest.approx(below.sum() / m, rel=1e-12)
    assert res.low_cut == pytest.approx(math.sqrt(c * res.sigma2[-1] * math.log(n)), rel=1e-14)
    assert res.converged and not res.collapsed
    np.testing.assert_array_equal(res.coherent, np.abs(d) > res.low_cut)
    np.testing.assert_array_equal(res.coherent_high, np.abs(d) > res.high_cut)
    assert res.low_cut < res.high_cut


def test_recovers_noise_and_signal():
    sigma = 1.7
    d = _noise_plus_signal(n=20000, sigma=sigma, n_big=40, big=40.0, seed=3)
    res = iterative_threshold(d, c=2.0)
    assert res.converged and res.iterations <= 7
    assert math.sqrt(res.noise_variance) == pytest.approx(sigma, rel=0.05)
    # c = 2 keeps the 40 big ones and almost no pure-noise coefficient
    assert res.coherent[:40].all()
    assert np.count_nonzero(res.coherent[40:]) < 10
    # the paper's c = 2/3 cuts lower: about P(|Z| > sqrt(2/3 ln N)) of the noise leaks
    low = iterative_threshold(d)
    assert low.coherent[:40].all()
    assert 50 < np.count_nonzero(low.coherent[40:]) < 400
    assert math.sqrt(low.noise_variance) == pytest.approx(sigma, rel=0.1)


def test_vector_coefficients_use_the_magnitude():
    d = _noise_plus_signal(n=4000, seed=4, k=3)
    vec = iterative_threshold(d)
    mag = iterative_threshold(np.linalg.norm(d, axis=1))
    assert vec.iterations == mag.iterations
    np.testing.assert_allclose(vec.sigma2, mag.sigma2, rtol=1e-12)
    np.testing.assert_array_equal(vec.coherent, mag.coherent)


def test_divide_by_n_gives_a_lower_variance():
    d = _noise_plus_signal(n=5000, seed=5)
    sub, all_ = iterative_threshold(d), iterative_threshold(d, variance="all")
    assert all_.sigma2[-1] < sub.sigma2[-1]
    assert all_.low_cut < sub.low_cut
    assert all_.high_cut == sub.high_cut


def test_iteration_cap():
    d = _noise_plus_signal(n=5000, seed=6)
    res = iterative_threshold(d, max_iter=1, tol=1e-12)
    assert res.iterations == 1 and not res.converged and not res.collapsed
    assert res.sigma2.size == 2


def test_collapse_is_reported():
    # a field zero everywhere (a fluid at rest): nothing to separate, nothing coherent
    zero = iterative_threshold(np.zeros(100))
    assert zero.collapsed and not zero.converged and zero.iterations == 0
    assert zero.low_cut == 0.0 and not zero.coherent.any()
    # no detail energy but a non-zero field (a constant): all of it is coherent
    flat = iterative_threshold(np.zeros(100), energy=1.0)
    assert flat.collapsed and flat.coherent.all()
    # round-off details of a smooth field, measured against the field's energy
    tiny = iterative_threshold(np.full(100, 1e-17), energy=1.0)
    assert tiny.collapsed and tiny.coherent.all()
    # a few non-zero coefficients among zeros: the subset below eps_0 has no energy
    sparse = np.zeros(1000)
    sparse[:5] = [3.0, -2.0, 1.0, 4.0, 2.5]
    res = iterative_threshold(sparse)
    assert res.collapsed and res.iterations == 1 and res.low_cut == 0.0
    assert res.high_cut > 0.0
    np.testing.assert_array_equal(res.coherent, sparse != 0.0)
    # one coefficient: ln N = 0
    assert iterative_threshold(np.array([1.0])).collapsed
    assert iterative_threshold(np.zeros(0)).collapsed


def test_bad_settings_raise():
    d = np.ones(10)
    with pytest.raises(SettingsError, match="variance"):
        iterative_threshold(d, variance="median")
    with pytest.raises(SettingsError, match="positive"):
        iterative_threshold(d, c=0.0)
    with pytest.raises(SettingsError, match="max_iter"):
        iterative_threshold(d, max_iter=0)
    with pytest.raises(InputError, match="NaN"):
        iterative_threshold(np.array([1.0, np.nan]))


# --------------------------------------------------------------------------------------
# coherent_vorticity on scenes with known vortices
# --------------------------------------------------------------------------------------


def _scene_inputs(name, **kw):
    scene = SCENES[name](parts=1, seed=0, **kw)
    frame, truth = scene.frames[0], scene.truth[0]
    fl = frame.fluid
    return frame, truth, fl, frame.mass[fl] / frame.rho[fl]


@pytest.fixture(scope="module")
def noisy_vortices():
    """Scene coherent-noise at dp 0.0025 (28,441 fluid particles)."""
    out = {}
    for sigma in (0.5, 0.25):
        frame, truth, fl, vol = _scene_inputs("coherent-noise", dp=0.0025, noise_sigma=sigma)
        out[sigma] = (frame.pos[fl], vol, frame.extra["Vor"][fl, 1], truth, fl)
    return out


@pytest.mark.parametrize(
    "sigma, c, min_corr", [(0.25, 2.0 / 3.0, 0.95), (0.5, 2.0, 0.95), (0.5, 2.0 / 3.0, 0.85)]
)
def test_coherent_part_matches_the_vortices(noisy_vortices, sigma, c, min_corr):
    pos, vol, vor, truth, fl = noisy_vortices[sigma]
    true = truth["vorticity_coherent"][fl]
    res = coherent_vorticity(pos, vol, vor, 2, c=c)
    corr = np.corrcoef(res.vorticity_coherent, true)[0, 1]
    assert corr >= min_corr
    # the recovered noise level, within 20% of the scene's
    assert res.noise_sigma == pytest.approx(sigma, rel=0.2)
    assert res.converged and 2 <= res.iterations <= 10
    # the split is exact and orthogonal (Parseval in the weighted inner product)
    np.testing.assert_allclose(res.vorticity_coherent + res.vorticity_incoherent, vor, atol=1e-12)
    z_all = np.sum(vol * vor**2)
    z_c = np.sum(vol * res.vorticity_coherent**2)
    z_i = np.sum(vol * res.vorticity_incoherent**2)
    assert z_c + z_i == pytest.approx(z_all, rel=1e-10)
    # the incoherent part is nearly all noise: its variance is close to sigma^2
    assert np.std(res.vorticity_incoherent) == pytest.approx(sigma, rel=0.2)
    assert res.n_coherent == np.count_nonzero(res.coherent) < fl.sum() // 10
    assert res.n_coherent_high <= res.n_coherent
    assert res.captured.all() and res.captured_fraction == 1.0


def test_noise_free_vorticity_collapses_cleanly():
    frame, truth, fl, vol = _scene_inputs("rotation", dp=0.01)
    vor = truth["vorticity"][fl]
    res = coherent_vorticity(frame.pos[fl], vol, vor, 2)
    assert res.collapsed and res.coherent.all()
    np.testing.assert_allclose(res.vorticity_coherent, vor, rtol=1e-12)
    np.testing.assert_allclose(res.vorticity_incoherent, 0.0, atol=1e-12)


def test_three_components_in_3d():
    rng = np.random.default_rng(7)
    n = 6000
    pos = rng.random((n, 3)) * [0.2, 0.2, 0.1]
    vol = np.full(n, 0.2 * 0.2 * 0.1 / n)
    # a columnar Gaussian vortex along y, plus noise in every component
    r2 = (pos[:, 0] - 0.1) ** 2 + (pos[:, 2] - 0.05) ** 2
    true = np.zeros((n, 3))
    true[:, 1] = 8.0 * np.exp(-r2 / 0.02**2)
    sigma = 0.3
    vor = true + rng.normal(0.0, sigma, size=(n, 3))
    res = coherent_vorticity(pos, vol, vor, 3)  # c = 2/3 on |d|: Farge's 3D cut
    assert res.vorticity_coherent.shape == (n, 3) and res.wavelet_coeff.shape == (n, 3)
    assert np.corrcoef(res.vorticity_coherent[:, 1], true[:, 1])[0, 1] > 0.95
    assert res.noise_sigma == pytest.approx(sigma, rel=0.2)
    coeff = np.linalg.norm(res.wavelet_coeff, axis=1)
    detail = res.wavelet_level > 0
    np.testing.assert_array_equal(res.coherent[detail], coeff[detail] > res.low_cut)


def test_particle_order_does_not_matter(noisy_vortices):
    pos, vol, vor, _, _ = noisy_vortices[0.5]
    perm = np.random.default_rng(0).permutation(vor.size)
    a = coherent_vorticity(pos, vol, vor, 2)
    b = coherent_vorticity(pos[perm], vol[perm], vor[perm], 2)
    np.testing.assert_array_equal(b.coherent, a.coherent[perm])
    np.testing.assert_allclose(b.vorticity_coherent, a.vorticity_coherent[perm], atol=1e-12)
    assert (a.iterations, a.low_cut) == (b.iterations, pytest.approx(b.low_cut, rel=1e-12))


def test_positions_from_a_frame_and_bad_input():
    frame, truth, fl, vol = _scene_inputs("lamb-oseen", dp=0.02)
    vor = truth["vorticity"][fl]
    res = coherent_vorticity(frame.pos[fl], vol, vor, 2)  # (n, 3) positions: x and z used
    assert res.n == fl.sum()
    with pytest.raises(SettingsError, match="transform"):
        coherent_vorticity(frame.pos[fl], vol, vor, 2, transform="fourier")
    with pytest.raises(SettingsError, match="Haar"):
        coherent_vorticity(frame.pos[fl], vol, vor, 2, wavelet="sym3")
    with pytest.raises(InputError, match="vorticity"):
        coherent_vorticity(frame.pos[fl], vol, vor[:-1], 2)
    with pytest.raises(InputError, match="NaN"):
        coherent_vorticity(frame.pos[fl], vol, np.full(vor.size, np.nan), 2)
    with pytest.raises(InputError, match="volumes"):
        coherent_vorticity(frame.pos[fl], -vol, vor, 2)
    with pytest.raises(SettingsError, match="dim"):
        coherent_vorticity(frame.pos[fl], vol, vor, 4)
    empty = coherent_vorticity(np.zeros((0, 3)), np.zeros(0), np.zeros(0), 2)
    assert empty.n == 0 and empty.collapsed


@pytest.mark.parametrize("transform", ["scattered", "grid"])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_tiny_frames(transform, n):
    rng = np.random.default_rng(n)
    vor = rng.normal(size=n)
    res = coherent_vorticity(rng.random((n, 2)), np.ones(n), vor, 2, transform=transform, dp=0.1)
    np.testing.assert_allclose(res.vorticity_coherent + res.vorticity_incoherent, vor)
    assert res.n == n and np.isfinite(res.vorticity_coherent).all()


@pytest.mark.realdata
def test_real_partvtk_vorticity(allvars):
    from dsph_post.io import partvtk

    arr = partvtk.read(allvars / "vtkAll_0050.vtk").arrays
    fl = arr["type"] == 3
    vol = arr["mass"][fl] / arr["rho"][fl]
    vor = arr["Vor"][fl]  # (n, 3): the 2D scalar is its y column
    strict = coherent_vorticity(arr["pos"][fl], vol, vor, 2, c=2.0)
    # measured: 9 iterations, 393 of 7,368 particles coherent, 93.5% of the enstrophy
    assert strict.converged and strict.iterations <= 15
    assert 0.02 < strict.n_coherent / fl.sum() < 0.1
    z = np.sum(vol * vor[:, 1] ** 2)
    assert 0.85 < np.sum(vol * strict.vorticity_coherent**2) / z < 0.99
    # the paper's c = 2/3 on this heavy-tailed field: 43 iterations to a low cut 50x below
    # the high cut, half the particles coherent
    paper = coherent_vorticity(arr["pos"][fl], vol, vor, 2)
    assert paper.converged and paper.iterations > 20
    assert paper.low_cut < paper.high_cut / 20
    np.testing.assert_allclose(
        paper.vorticity_coherent + paper.vorticity_incoherent, vor[:, 1], atol=1e-12
    )


def test_a_fluid_at_rest_has_no_coherent_particle():
    rng = np.random.default_rng(0)
    pos = rng.random((500, 2))
    for transform in ("scattered", "grid"):
        res = coherent_vorticity(pos, np.full(500, 1e-4), np.zeros(500), 2, transform=transform,
                                 dp=0.05)  # fmt: skip
        assert res.collapsed and res.n_coherent == 0 and not res.coherent.any(), transform
        np.testing.assert_array_equal(res.vorticity_coherent, 0.0)


def test_pairwise_sum_is_numpys_sum_bit_for_bit():
    """The compiled threshold's sum is ``np.sum``'s, on every length and block boundary."""
    from dsph_post.wavelets._numba_threshold import pairwise_sum

    rng = np.random.default_rng(7)
    lengths = [*range(0, 300), 1000, 8191, 8192, 8193, 20653, 65537, 300_001]
    for n in lengths:
        a = rng.random(n) * rng.choice([1e-8, 1.0, 1e8], size=n)
        got, want = np.float64(pairwise_sum(a, n)), np.float64(np.sum(a))
        assert got.view(np.int64) == want.view(np.int64), n
    # the first m of a longer buffer, as the threshold sums its gathered coefficients
    a = rng.random(5000)
    for m in (0, 7, 129, 4321):
        assert np.float64(pairwise_sum(a, m)).view(np.int64) == np.sum(a[:m]).view(np.int64)


def _numpy_threshold(details, c=2.0 / 3.0, variance="subset", tol=1e-3, max_iter=50, energy=None):
    """The numpy loop the compiled iterations replaced (sigma^2 history, low cut, outcome)."""
    d = np.asarray(details, dtype=np.float64)
    d2 = d * d if d.ndim == 1 else np.sum(d * d, axis=1)
    n = d2.size
    s2 = float(np.mean(d2))
    scale = s2 if energy is None else float(energy)
    lnn = math.log(n)
    hist = [s2]
    eps = math.sqrt(c * s2 * lnn)
    inc = d2 < eps * eps
    for it in range(1, max_iter + 1):
        m = n if variance == "all" else int(np.count_nonzero(inc))
        s2_new = float(np.sum(d2[inc])) / m if m else 0.0
        hist.append(s2_new)
        if s2_new <= 1e-24 * scale:
            return hist, 0.0, it, "collapsed"
        eps = math.sqrt(c * s2_new * lnn)
        new_inc = d2 < eps * eps
        if abs(s2_new - s2) < tol * s2 or np.array_equal(new_inc, inc):
            return hist, eps, it, "converged"
        s2, inc = s2_new, new_inc
    return hist, eps, max_iter, "capped"


@pytest.mark.parametrize("variance", ["subset", "all"])
@pytest.mark.parametrize("k", [None, 3])
@pytest.mark.parametrize(
    "n, tol, max_iter", [(20653, 1e-3, 50), (9599, 1e-3, 50), (3000, 1e-12, 7), (150, 0.05, 50)]
)
def test_compiled_iterations_are_the_numpy_loops_bit_for_bit(variance, k, n, tol, max_iter):
    d = _noise_plus_signal(n=n, seed=n, k=k, n_big=n // 10)
    d *= np.random.default_rng(n).lognormal(0.0, 1.0, size=n if k is None else (n, 1))
    hist, eps, it, outcome = _numpy_threshold(d, variance=variance, tol=tol, max_iter=max_iter)
    res = iterative_threshold(d, variance=variance, tol=tol, max_iter=max_iter)
    assert np.asarray(hist).view(np.int64).tolist() == res.sigma2.view(np.int64).tolist()
    assert np.float64(res.low_cut).view(np.int64) == np.float64(eps).view(np.int64)
    assert res.iterations == it
    assert (res.converged, res.collapsed) == (outcome == "converged", outcome == "collapsed")


def test_compiled_iterations_collapse_as_the_numpy_loop():
    d = np.zeros(1000)
    d[:3] = 1.0  # every coefficient below the first cut is zero: sigma_1^2 = 0
    hist, eps, it, outcome = _numpy_threshold(d, energy=1.0)
    res = iterative_threshold(d, energy=1.0)
    assert outcome == "collapsed" and res.collapsed and not res.converged
    assert res.sigma2.tolist() == hist and res.low_cut == eps == 0.0 and res.iterations == it
