"""The compiled SPH sums (backend ``fast``) against the vectorised numpy ones (``numpy``)."""

from __future__ import annotations

import numpy as np
import pytest
from test_sph_operators import cloud

from dsph_post.errors import SettingsError
from dsph_post.sph import _numba_sums
from dsph_post.sph.kernels import CONSTANTS, KERNELS, get_kernel
from dsph_post.sph.operators import acceleration, segment_acceleration, vorticity


def close(a, b):
    """Equal to round-off: the two backends sum the same terms in another order."""
    scale = np.abs(b).max()
    assert scale > 0
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("volume", ["centre", "neighbour"])
def test_vorticity_fast_equals_numpy(dim, volume):
    pos, h, nb, f = cloud(dim, n=900 if dim == 2 else 1000, periodic=((1.0, 0, 0),))
    k = get_kernel("wendland", dim)
    args = (nb, f["vel"], f["mass"], f["rho"], k, h)
    fast = vorticity(*args, volume=volume)
    ref = vorticity(*args, volume=volume, backend="numpy")
    # the same terms in the same order (bincount sums each row in list order too)
    np.testing.assert_array_equal(fast.view(np.int64), ref.view(np.int64))
    if dim == 2:
        assert np.all(fast[:, [0, 2]] == 0)
    # the corrected form has no compiled path: the same numbers either way
    np.testing.assert_array_equal(
        vorticity(*args, corrected=True), vorticity(*args, corrected=True, backend="numpy")
    )


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("kernel", ["cubic", "quadratic"])
def test_vorticity_fast_equals_numpy_with_one_h_a_row(dim, kernel):
    pos, h, nb, f = cloud(dim, n=900 if dim == 2 else 1000, seed=8)
    k = get_kernel(kernel, dim)
    hs = h * np.random.default_rng(9).uniform(0.7, 1.0, nb.n_centres)
    for volume in ("centre", "neighbour"):
        args = (nb, f["vel"], f["mass"], f["rho"], k, hs)
        close(vorticity(*args, volume=volume), vorticity(*args, volume=volume, backend="numpy"))


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("kernel", ["wendland", "cubic"])
def test_acceleration_fast_equals_numpy(dim, kernel):
    pos, h, nb, f = cloud(dim, n=900 if dim == 2 else 1000)
    k = get_kernel(kernel, dim)
    args = (nb, f["vel"], f["press"], f["mass"], f["rho"], f["boundary"], k)
    rest = (20.0, 0.1, 0.5, (0.0, 0.0, -9.81))
    close(acceleration(*args, h, *rest), acceleration(*args, h, *rest, backend="numpy"))
    # a subset of the rows, in a shuffled order, with one h a row
    rng = np.random.default_rng(1)
    rows = rng.permutation(nb.n_centres)[: nb.n_centres // 3]
    hs = h * rng.uniform(0.8, 1.0, nb.n_centres)
    fast = acceleration(*args, hs, *rest, rows=rows)
    ref = acceleration(*args, hs, *rest, rows=rows, backend="numpy")
    close(fast, ref)
    assert fast.shape == (rows.size, 3)
    if dim == 2:
        assert np.all(fast[:, 1] == 0)


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("constants", CONSTANTS)
def test_compiled_grad_factor_is_kernel_grad_factor_bit_for_bit(name, dim, constants):
    """The compiled sums' F_ij (``_numba_sums.grad_factor``) is ``Kernel.grad_factor``, the
    one definition of each kernel, to the last bit: int64 views, signs of zeros included."""
    k = get_kernel(name, dim, constants)
    rng = np.random.default_rng(3)
    edges = np.array([0.0, 1e-9, 0.5, 1.0, np.nextafter(1.0, 2), 2.0, np.nextafter(2.0, 3)])
    q = np.concatenate([edges, rng.uniform(0, 2.2, 20_000), np.linspace(0, 2, 4001)])
    for h in (np.float64(0.0013), 1.7, rng.uniform(0.5e-3, 2e-3, q.size)):
        r = q * h  # q = r / h is not q again: the division is the one both evaluate
        hs = np.broadcast_to(h, q.shape).astype(np.float64)
        scale = np.broadcast_to(k.grad_scale(h), q.shape).astype(np.float64)
        got = _numba_sums.grad_factors(_numba_sums.KERNEL_CODES[name], r, hs, k.a, scale)
        want = k.grad_factor(r, h)
        np.testing.assert_array_equal(got.view(np.int64), want.view(np.int64))
    assert set(_numba_sums.KERNEL_CODES) == set(KERNELS)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("norm", ["analytic", "shepard"])
def test_segment_acceleration_fast_equals_numpy(dim, norm):
    pos, h, nb, f = cloud(dim, n=900 if dim == 2 else 1000, seed=4)
    rng = np.random.default_rng(2)
    disc_first = np.where(rng.random(nb.n_centres) < 0.4, rng.integers(3, 12, nb.n_centres), 0)
    disc_first = np.minimum(disc_first, nb.counts - 1)
    k = get_kernel("cubic" if dim == 3 else "wendland", dim)
    args = (nb, disc_first, f["vel"], f["press"], f["mass"], f["rho"], f["boundary"], k, 30.0)
    a1, h1 = segment_acceleration(*args, 0.05, 0.5, segment_norm=norm)
    r1, rh = segment_acceleration(*args, 0.05, 0.5, segment_norm=norm, backend="numpy")
    np.testing.assert_array_equal(h1, rh)
    assert np.count_nonzero(np.isfinite(a1[:, 0])) > 100
    np.testing.assert_array_equal(np.isnan(a1), np.isnan(r1))
    close(a1[np.isfinite(r1[:, 0])], r1[np.isfinite(r1[:, 0])])
    with pytest.raises(SettingsError, match="backend"):
        segment_acceleration(*args, 0.05, backend="gpu")


def test_bad_backend():
    pos, h, nb, f = cloud(2, n=100)
    k = get_kernel("wendland", 2)
    with pytest.raises(SettingsError, match="backend"):
        vorticity(nb, f["vel"], f["mass"], f["rho"], k, h, backend="gpu")
    with pytest.raises(SettingsError, match="backend"):
        acceleration(
            nb, f["vel"], f["press"], f["mass"], f["rho"], f["boundary"], k, h, 20.0, 0.1,
            backend="gpu",
        )  # fmt: skip
