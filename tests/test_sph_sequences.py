from __future__ import annotations

import numpy as np
import pytest
from test_sph_neighbours import H_2D, PERIOD_2D, read_vtk

from dsph_post.errors import SettingsError
from dsph_post.sph.neighbours import find_neighbours
from dsph_post.sph.sequences import padded, sequences


def test_sequences_eqn3_and_padding():
    pos = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.25, 0, 0]])
    mass = np.array([1.0, 2.0, 3.0])
    press = np.array([10.0, 20.0, 30.0])
    rho = np.array([1000.0, 1010.0, 990.0])
    nb = find_neighbours(pos, 0.3, centres=[0], dim=2)
    s = sequences(nb, mass, press, rho)
    # neighbours of 0 ordered by distance: 1 then 2
    np.testing.assert_array_equal(nb.indices, [1, 2])
    expected = [2.0 * (20 + 10) / (1010 * 1000), 3.0 * (30 + 10) / (990 * 1000)]
    np.testing.assert_allclose(s, expected, rtol=1e-15)
    block, lengths = padded(np.arange(5.0), np.array([0, 2, 2, 5]))
    np.testing.assert_array_equal(lengths, [2, 0, 3])
    np.testing.assert_array_equal(block[0], [0, 1, np.nan])
    np.testing.assert_array_equal(block[2], [2, 3, 4])
    assert np.isnan(block[1]).all()


def test_padded_rejects_narrow_width():
    with pytest.raises(SettingsError):
        padded(np.arange(5.0), np.array([0, 2, 5]), width=2)


@pytest.mark.realdata
def test_real_part_sequences_by_hand(allvars):
    part = read_vtk(allvars / "vtkAll_0050.vtk")
    fluid = np.nonzero(part["Type"] == 3)[0]
    nb = find_neighbours(
        part["pos"], 2 * H_2D, fluid, dim=2, periodic=((PERIOD_2D, 0, 0),), idp=part["Idp"]
    )
    m = part["Mass"].astype(float)
    p = part["Press"].astype(float)
    rho = part["Rhop"].astype(float)
    s = sequences(nb, m, p, rho)
    assert s.shape == nb.distances.shape
    for c in range(0, fluid.size, 500):  # eqn 3 written out for a sample of particles
        i = fluid[c]
        j, _ = nb.of(c)
        expect = [m[jj] * (p[jj] + p[i]) / (rho[jj] * rho[i]) for jj in j]
        np.testing.assert_allclose(s[nb.offsets[c] : nb.offsets[c + 1]], expect, rtol=1e-14)
    # hydrostatic pressure near 1e4 Pa, mass 0.4, rho 1000: s of order 1e-2
    assert 1e-4 < np.median(np.abs(s)) < 1.0


@pytest.mark.realdata
def test_compiled_sequences_equal_numpy_bit_for_bit(allvars):
    """The compiled pass evaluates eqn 3 as the numpy reference does: the same bits, on
    the real periodic part and on an empty list (a particle with no neighbour)."""
    part = read_vtk(allvars / "vtkAll_0050.vtk")
    fluid = np.nonzero(part["Type"] == 3)[0]
    nb = find_neighbours(
        part["pos"], 2 * H_2D, fluid, dim=2, periodic=((PERIOD_2D, 0, 0),), idp=part["Idp"]
    )
    fields = [part[k].astype(float) for k in ("Mass", "Press", "Rhop")]
    fast = sequences(nb, *fields)
    ref = sequences(nb, *fields, backend="numpy")
    np.testing.assert_array_equal(fast.view(np.int64), ref.view(np.int64))
    lone = find_neighbours(np.array([[0.0, 0, 0], [5.0, 0, 0]]), 0.3, centres=[0, 1], dim=2)
    ones = np.ones(2)
    assert sequences(lone, ones, ones, ones).size == 0
    with pytest.raises(SettingsError):
        sequences(lone, ones, ones, ones, backend="numba")
