"""Pair displacements r_ij = pos_i - pos_j of the neighbour lists, period images included."""

from __future__ import annotations

import numpy as np
import pytest
from test_sph_neighbours import H_2D, PERIOD_2D, read_vtk

from dsph_post.sph.neighbours import find_neighbours, reference_neighbours


def assert_displacements_consistent(nb, pos, dim):
    """|r_ij| equals the stored distance; r_ij is pos_i - pos_j up to a period shift."""
    disp = nb.displacements
    assert disp.shape == (nb.indices.size, 3) and disp.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(disp, axis=1), nb.distances, rtol=1e-14, atol=0)
    if dim == 2:
        assert np.all(disp[:, 1] == 0.0)
    return pos[nb.centres[nb.rows()]] - pos[nb.indices] - disp


@pytest.mark.parametrize("dim", [2, 3])
def test_displacements_without_period_are_position_differences(dim):
    rng = np.random.default_rng(11)
    pos = rng.uniform(0, 1, (500, 3))
    centres = np.nonzero(rng.random(500) < 0.6)[0]
    fast = find_neighbours(pos, 0.12, centres, dim=dim)
    ref = reference_neighbours(pos, 0.12, centres, dim=dim)
    np.testing.assert_array_equal(fast.displacements, ref.displacements)
    shift = assert_displacements_consistent(fast, pos, dim)
    cols = [0, 2] if dim == 2 else [0, 1, 2]
    np.testing.assert_array_equal(shift[:, cols], 0.0)


def test_pair_across_the_period_gets_the_image_displacement():
    pos = np.array([[0.01, 0, 0.5], [3.01, 0, 0.5]])
    nb = find_neighbours(pos, 0.05, dim=2, periodic=((3.02, 0, 0),))
    np.testing.assert_allclose(nb.distances, [0.02, 0.02])
    # particle 0 sees 1 through its image at 3.01 - 3.02 = -0.01: r_01 = +0.02 in x
    np.testing.assert_allclose(nb.displacements_of(0), [[0.02, 0, 0]], atol=1e-15)
    np.testing.assert_allclose(nb.displacements_of(1), [[-0.02, 0, 0]], atol=1e-15)
    assert abs(pos[0, 0] - pos[1, 0]) == pytest.approx(3.0)


@pytest.mark.parametrize("dim", [2, 3])
def test_periodic_displacements_match_reference_bit_for_bit(dim):
    rng = np.random.default_rng(12)
    pos = rng.uniform(0, 1, (500, 3))
    periodic = ((1.0, 0, 0),) if dim == 2 else ((1.0, 0, 0), (0, 1.0, 0))
    fast = find_neighbours(pos, 0.11, dim=dim, periodic=periodic)
    ref = reference_neighbours(pos, 0.11, dim=dim, periodic=periodic)
    np.testing.assert_array_equal(fast.indices, ref.indices)
    np.testing.assert_array_equal(fast.displacements, ref.displacements)
    shift = assert_displacements_consistent(fast, pos, dim)
    # the leftover is a whole number of periods along x (and y in 3D), zero along z
    np.testing.assert_allclose(shift[:, 0], np.round(shift[:, 0]), atol=1e-12)
    np.testing.assert_allclose(shift[:, 2], 0.0, atol=0)
    assert np.count_nonzero(np.abs(shift[:, 0]) > 0.5) > 10  # pairs across the period exist


def test_short_period_keeps_the_minimum_image_displacement():
    rng = np.random.default_rng(13)
    pos = rng.uniform(0, 0.15, (60, 3))
    periodic = ((0.15, 0, 0),)
    fast = find_neighbours(pos, 0.1, dim=2, periodic=periodic)
    ref = reference_neighbours(pos, 0.1, dim=2, periodic=periodic)
    np.testing.assert_array_equal(fast.displacements, ref.displacements)
    assert_displacements_consistent(fast, pos, 2)


@pytest.mark.realdata
def test_real_2d_part_displacements_across_the_period(allvars):
    part = read_vtk(allvars / "vtkAll_0050.vtk")
    pos, idp = part["pos"], part["Idp"].astype(np.int64)
    fluid = np.nonzero(part["Type"] == 3)[0]
    periodic = ((PERIOD_2D, 0, 0),)
    fast = find_neighbours(pos, 2 * H_2D, fluid, dim=2, periodic=periodic, idp=idp)
    shift = assert_displacements_consistent(fast, pos, 2)
    across = np.abs(shift[:, 0]) > 1.0
    assert across.sum() > 100
    np.testing.assert_allclose(np.abs(shift[across, 0]), PERIOD_2D, rtol=1e-12)
    sub = fluid[np.abs(pos[fluid, 0] - 1.5) > 1.5 - 2 * H_2D]  # the ones near the period
    ref = reference_neighbours(pos, 2 * H_2D, sub, dim=2, periodic=periodic, idp=idp)
    rows = np.searchsorted(fluid, sub)
    for r_ref, r in enumerate(rows):
        np.testing.assert_array_equal(fast.displacements_of(r), ref.displacements_of(r_ref))
