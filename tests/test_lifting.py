"""The scattered unbalanced Haar lifting transform (METHOD.md section 5, ``scattered``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from dsph_post.errors import InputError
from dsph_post.wavelets.lifting import (
    build_tree,
    build_tree_reference,
    forward,
    forward_reference,
    inverse,
    inverse_reference,
    per_particle,
)


def _cloud(n, dim, seed=0, vmin=0.5, vmax=1.5):
    rng = np.random.default_rng(seed)
    pos = rng.random((n, dim)) * np.array([2.0, 1.0, 0.5][:dim])
    vol = rng.uniform(vmin, vmax, n)
    return rng, pos, vol


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("n", [1, 2, 3, 7, 100, 257])
def test_fast_matches_reference(n, dim):
    rng, pos, vol = _cloud(n, dim, seed=n)
    f = rng.normal(size=(n, 3))
    tree = build_tree(pos, vol)
    s, d = forward(tree, f)
    fast = per_particle(tree, s, d)
    root = build_tree_reference(pos, vol)
    ref = forward_reference(root, f)
    assert sorted(ref) == list(range(n))
    ref_coeff = np.array([ref[i][0] for i in range(n)])
    ref_level = np.array([ref[i][1] for i in range(n)])
    np.testing.assert_allclose(fast, ref_coeff, rtol=1e-12, atol=1e-12)
    level = np.zeros(n, dtype=np.int64)
    level[tree.detail_particle] = tree.detail_level
    np.testing.assert_array_equal(level, ref_level)
    assert tree.scaling_particle == root.rep
    back = inverse_reference(root, ref, n, (3,))
    np.testing.assert_allclose(back, f, rtol=0, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_exact_reconstruction_and_parseval(dim):
    n = 5000
    rng, pos, vol = _cloud(n, dim, seed=dim, vmin=0.1, vmax=3.0)
    f = rng.normal(size=(n, 3)) * 10.0 + 3.0
    tree = build_tree(pos, vol)
    s, d = forward(tree, f)
    assert d.shape == (n - 1, 3) and s.shape == (3,)
    back = inverse(tree, s, d)
    assert np.max(np.abs(back - f)) <= 1e-12 * np.max(np.abs(f))
    energy = np.sum(vol[:, None] * f * f, axis=0)
    coeffs = s * s + np.sum(d * d, axis=0)
    np.testing.assert_allclose(coeffs, energy, rtol=1e-12)
    # scalar values take the same path
    s1, d1 = forward(tree, f[:, 0])
    np.testing.assert_allclose(d1, d[:, 0], rtol=0, atol=0)
    np.testing.assert_allclose(inverse(tree, s1, d1), f[:, 0], atol=1e-12 * 40)


def _matrices(tree, n):
    """Analysis matrix A (coefficients = A f) and synthesis matrix S (f = S c)."""
    eye = np.eye(n)
    s, d = forward(tree, eye)  # columns: the coefficients of each unit vector
    analysis = np.vstack([s[None, :], d])
    synth = np.empty((n, n))
    for j in range(n):  # test helper: n = 40
        c = np.zeros(n)
        c[j] = 1.0
        synth[:, j] = inverse(tree, c[0], c[1:])
    return analysis, synth


@pytest.mark.parametrize("dim", [2, 3])
def test_orthonormal_in_weighted_inner_product(dim):
    n = 40
    _, pos, vol = _cloud(n, dim, seed=11, vmin=0.2, vmax=5.0)
    tree = build_tree(pos, vol)
    analysis, synth = _matrices(tree, n)
    # the wavelets (columns of S) are orthonormal in <f, g> = sum V f g ...
    np.testing.assert_allclose(synth.T @ np.diag(vol) @ synth, np.eye(n), atol=1e-12)
    # ... the analysis is their weighted inner product, and the two are inverses
    np.testing.assert_allclose(analysis, synth.T @ np.diag(vol), atol=1e-12)
    np.testing.assert_allclose(analysis @ synth, np.eye(n), atol=1e-12)
    # the scaling function is the constant 1/sqrt(sum V); every detail has zero mean
    np.testing.assert_allclose(synth[:, 0], 1.0 / math.sqrt(vol.sum()), rtol=1e-12)
    np.testing.assert_allclose(vol @ synth[:, 1:], 0.0, atol=1e-12)


def _equal_variance_rejects(coeffs: np.ndarray, sigma2: float, alpha: float = 1e-4) -> bool:
    """Chi-square check that every coefficient has variance sigma2 (Bonferroni over them)."""
    m, n = coeffs.shape
    stat = np.sum(coeffs * coeffs, axis=0) / sigma2  # ~ chi2(m) under the hypothesis
    lo = stats.chi2.ppf(alpha / (2 * n), m)
    hi = stats.chi2.isf(alpha / (2 * n), m)
    return bool(np.any(stat < lo) or np.any(stat > hi))


def test_weighted_white_noise_gives_equal_variance():
    n, m, sigma = 128, 2000, 0.7
    rng, pos, vol = _cloud(n, 2, seed=5, vmin=0.1, vmax=4.0)  # volumes vary 40 times
    tree = build_tree(pos, vol)
    noise = rng.normal(size=(n, m)) * (sigma / np.sqrt(vol))[:, None]  # white in sum V f g
    s, d = forward(tree, noise)
    coeffs = np.vstack([s[None, :], d]).T  # (m realisations, n coefficients)
    assert not _equal_variance_rejects(coeffs, sigma**2)
    # the check has power: a detail left unnormalised (m_a - m_b) fails it ...
    norm = np.concatenate([np.sqrt(lv.w_a * lv.w_b / (lv.w_a + lv.w_b)) for lv in tree.levels])
    unnormalised = coeffs[:, 1:] / norm[None, :]
    unnormalised *= math.sqrt(sigma**2 / np.mean(unnormalised**2))  # even at the right mean
    assert _equal_variance_rejects(unnormalised, sigma**2)
    # ... and so does i.i.d. noise that ignores the volumes
    s2, d2 = forward(tree, rng.normal(size=(n, m)) * sigma)
    assert _equal_variance_rejects(np.vstack([s2[None, :], d2]).T, sigma**2)


def test_iid_noise_on_equal_volumes_gives_sigma2_v():
    n, m, sigma, v = 200, 1500, 0.5, 4e-6
    rng, pos, _ = _cloud(n, 2, seed=9)
    tree = build_tree(pos, np.full(n, v))
    _, d = forward(tree, rng.normal(size=(n, m)) * sigma)
    assert not _equal_variance_rejects(d.T, sigma**2 * v)


@pytest.mark.parametrize("lattice", [False, True])
def test_invariant_to_particle_order(lattice):
    rng = np.random.default_rng(3)
    if lattice:  # an unjittered lattice: many equal coordinates, ties broken by position
        gx, gz = np.meshgrid(np.arange(23) * 0.01, np.arange(17) * 0.01)
        pos = np.column_stack([gx.ravel(), gz.ravel()])
    else:
        pos = rng.random((500, 2))
    n = pos.shape[0]
    vol = rng.uniform(0.5, 1.5, n)
    f = rng.normal(size=n)
    perm = rng.permutation(n)
    t1, t2 = build_tree(pos, vol), build_tree(pos[perm], vol[perm])
    c1 = per_particle(t1, *forward(t1, f))
    c2 = per_particle(t2, *forward(t2, f[perm]))
    np.testing.assert_allclose(c2, c1[perm], rtol=1e-13, atol=1e-14)
    l1, l2 = np.zeros(n, np.int64), np.zeros(n, np.int64)
    l1[t1.detail_particle], l2[t2.detail_particle] = t1.detail_level, t2.detail_level
    np.testing.assert_array_equal(l2, l1[perm])


def test_tree_layout():
    n = 1000
    _, pos, vol = _cloud(n, 2, seed=2)
    tree = build_tree(pos, vol)
    assert len(tree.levels) == math.ceil(math.log2(n)) + 1  # depths 0 .. ceil(log2 n)
    # one detail per particle but one, which holds the scaling coefficient
    owners = np.sort(np.append(tree.detail_particle, tree.scaling_particle))
    np.testing.assert_array_equal(owners, np.arange(n))
    assert tree.detail_level.min() == 1 and tree.detail_level.max() == math.ceil(math.log2(n))
    # 2^(t) merges at depth t (a full tree above the last level); scale halves per 2 depths
    counts = np.bincount(tree.detail_level)
    np.testing.assert_array_equal(counts[1:9], 2 ** np.arange(8))
    med = [np.median(tree.detail_scale[tree.detail_level == lv]) for lv in (1, 3, 5)]
    np.testing.assert_allclose(med[1] / med[0], 0.5, rtol=0.1)
    np.testing.assert_allclose(med[2] / med[1], 0.5, rtol=0.1)


def test_merges_are_spatially_local():
    n = 4096
    _, pos, vol = _cloud(n, 2, seed=4, vmin=1.0, vmax=1.0)
    tree = build_tree(pos, vol)
    # a finest-level detail (a merge of 2 particles) is carried by a particle whose partner
    # is among its nearest few: the detail of a constant-plus-linear field is the local slope
    f = 3.0 * pos[:, 0] - 2.0 * pos[:, 1]
    _, d = forward(tree, f)
    finest = tree.detail_level == tree.detail_level.max()
    spacing = 1.0 / math.sqrt(n / 2.0)  # area 2 x 1
    assert np.max(np.abs(d[finest])) < 4 * 3.6 * spacing


def test_constant_field_has_zero_details():
    _, pos, vol = _cloud(300, 3, seed=8, vmin=0.01, vmax=10.0)
    tree = build_tree(pos, vol)
    s, d = forward(tree, np.full(300, 2.5))
    assert np.max(np.abs(d)) < 1e-13
    np.testing.assert_allclose(s, 2.5 * math.sqrt(vol.sum()), rtol=1e-14)


def test_bad_input_raises():
    pos = np.zeros((3, 2))
    with pytest.raises(InputError, match="positive"):
        build_tree(pos, np.array([1.0, 0.0, 1.0]))
    with pytest.raises(InputError, match="NaN"):
        build_tree(np.array([[0.0, np.nan]] * 3), np.ones(3))
    with pytest.raises(InputError, match="at least one"):
        build_tree(np.zeros((0, 2)), np.ones(0))
    tree = build_tree(np.random.default_rng(0).random((3, 2)), np.ones(3))
    with pytest.raises(InputError, match="shape"):
        forward(tree, np.ones(4))
    with pytest.raises(InputError, match="NaN"):
        forward(tree, np.array([1.0, np.inf, 0.0]))
