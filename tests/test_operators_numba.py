"""The compiled SPH sums (backend ``fast``) against the vectorised numpy ones (``numpy``)."""

from __future__ import annotations

import numpy as np
import pytest
from test_sph_operators import cloud

from dsph_post.errors import SettingsError
from dsph_post.sph.kernels import get_kernel
from dsph_post.sph.operators import acceleration, vorticity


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
    close(fast, ref)
    if dim == 2:
        assert np.all(fast[:, [0, 2]] == 0)
    # the corrected form has no compiled path: the same numbers either way
    np.testing.assert_array_equal(
        vorticity(*args, corrected=True), vorticity(*args, corrected=True, backend="numpy")
    )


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
