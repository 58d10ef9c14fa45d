"""The scattered unbalanced Haar lifting transform (METHOD.md section 5, ``scattered``)."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from scipy import stats

from dsph_post.errors import InputError
from dsph_post.synth.scenes import scene_sloshing
from dsph_post.wavelets import lifting
from dsph_post.wavelets.lifting import (
    HaarTree,
    build_tree,
    build_tree_reference,
    forward,
    forward_reference,
    inverse,
    inverse_reference,
    per_particle,
)
from dsph_post.wavelets.threshold import coherent_vorticity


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


def _tree_of_reference(pos, weights):
    """The :class:`HaarTree` read off :func:`build_tree_reference`, depth by depth."""
    pos = np.asarray(pos, dtype=np.float64)
    n, dim = pos.shape
    root = build_tree_reference(pos, weights)
    levels, det_particle, det_level, det_w = [], [], [], []
    nodes, depth = [root], 0
    while nodes:
        inner = [nd for nd in nodes if nd.a is not None]
        levels.append(
            lifting._Level(
                leaf=np.array([nd.a is None for nd in nodes]),
                leaf_particle=np.array([nd.rep for nd in nodes if nd.a is None], np.int64),
                w=np.array([nd.weight for nd in nodes]),
                w_a=np.array([nd.a.weight for nd in inner], np.float64),
                w_b=np.array([nd.b.weight for nd in inner], np.float64),
            )
        )
        det_particle += [nd.b.rep if nd.rep == nd.a.rep else nd.a.rep for nd in inner]
        det_level += [depth + 1] * len(inner)
        det_w += [nd.weight for nd in inner]
        nodes = [child for nd in inner for child in (nd.a, nd.b)]
        depth += 1
    return HaarTree(
        n=n,
        dim=dim,
        levels=levels,
        detail_particle=np.array(det_particle, np.int64),
        detail_level=np.array(det_level, np.int64),
        detail_scale=np.power(np.array(det_w, np.float64), 1.0 / dim),
        scaling_particle=root.rep,
        total_weight=root.weight,
    )


def _bits(a) -> np.ndarray:
    a = np.asarray(a)
    return a.view(np.int64) if a.dtype == np.float64 else a


def _assert_same_bits(x, y, what):
    x, y = np.asarray(x), np.asarray(y)
    assert x.dtype == y.dtype and x.shape == y.shape, what
    np.testing.assert_array_equal(_bits(x), _bits(y), err_msg=what)


def _assert_same_tree(tree, ref):
    assert (tree.n, tree.dim, tree.scaling_particle) == (ref.n, ref.dim, ref.scaling_particle)
    _assert_same_bits(tree.total_weight, ref.total_weight, "total_weight")
    for t, (lv, lr) in enumerate(zip(tree.levels, ref.levels, strict=True)):
        for name in ("leaf", "leaf_particle", "w", "w_a", "w_b"):
            _assert_same_bits(getattr(lv, name), getattr(lr, name), f"depth {t} {name}")
    for name in ("detail_particle", "detail_level", "detail_scale"):
        _assert_same_bits(getattr(tree, name), getattr(ref, name), name)


def _lattice(shape, spacing=0.01):
    axes = np.meshgrid(*[np.arange(k) * spacing for k in shape], indexing="ij")
    return np.column_stack([g.ravel() for g in axes])


@functools.cache
def _clouds():
    rng = np.random.default_rng(21)
    sc = scene_sloshing(dp=0.004, parts=1, seed=0)
    fr = sc.frames[0]
    grid = _lattice((40, 30))
    grid3 = _lattice((10, 8, 6), 1.0)
    return {
        "scene6 dp 0.004": (fr.pos[fr.fluid][:, [0, 2]], fr.mass[fr.fluid] / fr.rho[fr.fluid]),
        "3d": (rng.random((3000, 3)), rng.uniform(0.5, 1.5, 3000)),
        # an unjittered lattice with exact duplicates: ties on every coordinate
        "lattice ties": (np.concatenate([grid, grid[:300], grid[:50]]), np.ones(1550)),
        "lattice 3d ties": (np.concatenate([grid3, grid3[::3]]), rng.uniform(0.5, 1.5, 640)),
        "all in one place": (np.full((40, 2), 0.25), rng.uniform(0.5, 1.5, 40)),
        "1d": (rng.random((300, 1)), rng.uniform(0.5, 1.5, 300)),
        "n 1": (np.array([[0.3, 0.4]]), np.array([2.0])),
        "n 2": (np.array([[0.3, 0.4], [0.1, 0.9]]), np.array([2.0, 1.0])),
        "n 2 same place": (np.array([[0.3, 0.4, 0.1]] * 2), np.array([1.0, 3.0])),
        "n 3": (rng.random((3, 2)), rng.uniform(0.5, 1.5, 3)),
    }


@pytest.mark.parametrize("case", list(_clouds()))
def test_tree_is_the_reference_bit_for_bit(case):
    pos, vol = _clouds()[case]
    w = vol / np.mean(vol)
    tree = build_tree(pos, w)
    _assert_same_tree(tree, _tree_of_reference(pos, w))
    # and the transform on it is the recursive one's, bit for bit
    f = np.random.default_rng(3).normal(size=(pos.shape[0], 3))
    s, d = forward(tree, f)
    root = build_tree_reference(pos, w)
    ref = forward_reference(root, f)
    _assert_same_bits(per_particle(tree, s, d), np.array([ref[i][0] for i in range(len(ref))]), "c")
    _assert_same_bits(inverse(tree, s, d), inverse_reference(root, ref, pos.shape[0], (3,)), "f")


@pytest.mark.parametrize("dim", [2, 3])
def test_coherent_outputs_are_those_of_the_reference_tree(monkeypatch, dim):
    """Every output of the scattered computation, on the compiled tree and the reference's."""
    if dim == 2:
        sc = scene_sloshing(dp=0.004, parts=1, seed=0)
        fr = sc.frames[0]
        pos, vol = fr.pos[fr.fluid], fr.mass[fr.fluid] / fr.rho[fr.fluid]
        vort = sc.truth[0]["vorticity"][fr.fluid].astype(np.float64)
        vort = vort + np.random.default_rng(0).normal(0.0, 0.5, vort.size)
    else:
        rng = np.random.default_rng(7)
        pos, vol = rng.random((2000, 3)), rng.uniform(0.5, 1.5, 2000)
        vort = rng.normal(size=(2000, 3)) + 5.0 * (pos[:, [0]] < 0.2)
    fast = coherent_vorticity(pos, vol, vort, dim)
    monkeypatch.setattr(lifting, "build_tree", _tree_of_reference)
    ref = coherent_vorticity(pos, vol, vort, dim)
    assert 0 < fast.n_coherent < vort.shape[0]
    for name, value in vars(ref).items():
        if isinstance(value, np.ndarray):
            _assert_same_bits(getattr(fast, name), value, name)
        else:
            assert getattr(fast, name) == value, name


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
