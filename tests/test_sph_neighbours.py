from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from vtkref import vtk_module_arrays

from dsph_post.errors import SettingsError
from dsph_post.sph.neighbours import find_neighbours, reference_neighbours

H_2D = 0.0282843  # Run.out of the real 2D run: KernelH
PERIOD_2D = 3.02  # Run.out: PeriodicXinc=(-3.02,0,0), the x extent of the map


def read_vtk(path: Path) -> dict[str, np.ndarray]:
    """A real PartVTK file read with vtk's own reader, sorted by Idp, positions as float64."""
    out = vtk_module_arrays(path)
    out["pos"] = out["pos"].astype(np.float64)
    order = np.argsort(out["Idp"], kind="stable")
    return {k: v[order] for k, v in out.items()}


@pytest.fixture(scope="module")
def part50(allvars):
    return read_vtk(allvars / "vtkAll_0050.vtk")


def assert_same(a, b):
    np.testing.assert_array_equal(a.offsets, b.offsets)
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_array_equal(a.distances, b.distances)
    np.testing.assert_array_equal(a.centres, b.centres)


def check_invariants(nb, pos2, support, idp):
    """Every entry within support, j != i, ordered by (r, Idp) in every row."""
    rows = nb.rows()
    assert np.all(nb.distances <= support)
    assert np.all(nb.indices != nb.centres[rows])
    same = rows[1:] == rows[:-1]
    d0, d1 = nb.distances[:-1][same], nb.distances[1:][same]
    i0, i1 = idp[nb.indices[:-1][same]], idp[nb.indices[1:][same]]
    assert np.all((d0 < d1) | ((d0 == d1) & (i0 < i1)))


@pytest.mark.parametrize("dim", [2, 3])
def test_random_cloud_matches_brute_force(dim):
    rng = np.random.default_rng(3)
    pos = rng.uniform(0, 1, (600, 3))
    if dim == 2:
        pos[:, 1] = 0.25  # constant y, as in DualSPHysics 2D
    idp = rng.permutation(10_000)[:600]
    centres = np.nonzero(rng.random(600) < 0.7)[0]
    support = 0.12 if dim == 2 else 0.2
    fast = find_neighbours(pos, support, centres, dim=dim, idp=idp)
    ref = reference_neighbours(pos, support, centres, dim=dim, idp=idp)
    assert_same(fast, ref)
    assert fast.counts.mean() > 5  # the test really exercises neighbourhoods


def test_2d_ignores_y():
    rng = np.random.default_rng(4)
    pos = rng.uniform(0, 1, (300, 3))
    a = find_neighbours(pos, 0.1, dim=2)
    flat = pos.copy()
    flat[:, 1] = 0.0
    b = find_neighbours(flat, 0.1, dim=3)
    assert_same(a, b)


def test_never_truncated_dense_cluster():
    # 400 particles inside a disc of radius 0.01: every one sees all 399 others
    rng = np.random.default_rng(5)
    pos = np.zeros((400, 3))
    pos[:, 0] = rng.uniform(0, 0.007, 400)
    pos[:, 2] = rng.uniform(0, 0.007, 400)
    nb = find_neighbours(pos, 0.01, dim=2)
    np.testing.assert_array_equal(nb.counts, 399)


def test_ties_broken_by_idp():
    # a lattice: many exactly equal distances, the order must follow Idp
    x, z = np.meshgrid(np.arange(7) * 0.5, np.arange(7) * 0.5, indexing="ij")
    pos = np.zeros((49, 3))
    pos[:, 0], pos[:, 2] = x.ravel(), z.ravel()
    idp = np.arange(49)[::-1].copy()
    nb = find_neighbours(pos, 1.0, dim=2, idp=idp)
    check_invariants(nb, pos, 1.0, idp)
    centre = 24  # the middle of the lattice: 4 at 0.5, 4 at 0.707, 4 at 1.0
    j, d = nb.of(centre)
    assert j.size == 12
    np.testing.assert_allclose(d[:4], 0.5)
    assert list(idp[j[:4]]) == sorted(idp[j[:4]])


def test_isolated_particle():
    pos = np.array([[0.0, 0, 0], [0.05, 0, 0], [5.0, 0, 0]])
    nb = find_neighbours(pos, 0.1, dim=2)
    np.testing.assert_array_equal(nb.counts, [1, 1, 0])
    np.testing.assert_array_equal(nb.isolated, [False, False, True])


def test_periodic_pair_across_boundary_uses_image_distance():
    pos = np.array([[0.01, 0, 0.5], [2.99, 0, 0.5], [1.5, 0, 0.5]])
    nb = find_neighbours(pos, 0.05, dim=2, periodic=((3.0, 0, 0),))
    j, d = nb.of(0)
    np.testing.assert_array_equal(j, [1])
    np.testing.assert_allclose(d, [0.02])
    assert nb.counts[2] == 0
    # without the period they are far apart
    assert find_neighbours(pos, 0.05, dim=2).counts[0] == 0


@pytest.mark.parametrize("dim", [2, 3])
def test_periodic_matches_minimum_image_brute_force(dim):
    rng = np.random.default_rng(6)
    pos = rng.uniform(0, 1, (500, 3))
    periodic = ((1.0, 0, 0),) if dim == 2 else ((1.0, 0, 0), (0, 1.0, 0))
    fast = find_neighbours(pos, 0.11, dim=dim, periodic=periodic)
    ref = reference_neighbours(pos, 0.11, dim=dim, periodic=periodic)
    assert_same(fast, ref)
    # and the period matters: some pair is only found across it
    plain = find_neighbours(pos, 0.11, dim=dim)
    assert fast.counts.sum() > plain.counts.sum()


def test_short_period_keeps_minimum_image_once():
    # period 0.15 < 2 * support: a particle is reachable directly and through an image
    rng = np.random.default_rng(7)
    pos = rng.uniform(0, 0.15, (60, 3))
    periodic = ((0.15, 0, 0),)
    fast = find_neighbours(pos, 0.1, dim=2, periodic=periodic)
    ref = reference_neighbours(pos, 0.1, dim=2, periodic=periodic)
    assert_same(fast, ref)
    rows = fast.rows()
    assert np.unique(rows * 1000 + fast.indices).size == rows.size


def test_bad_settings():
    pos = np.zeros((3, 3))
    with pytest.raises(SettingsError):
        find_neighbours(pos, 0.1, dim=1)
    with pytest.raises(SettingsError):
        find_neighbours(pos, -1.0)
    with pytest.raises(SettingsError):
        find_neighbours(pos, 0.1, periodic=((0.05, 0, 0),))
    with pytest.raises(SettingsError):
        find_neighbours(pos, 0.1, idp=np.array([1, 1, 2]))
    with pytest.raises(SettingsError):
        find_neighbours(
            pos, 0.1, periodic=((1.0, 0, 0),), domain_min=(0, 0, 0), domain_max=(2, 1, 1)
        )


@pytest.mark.realdata
def test_real_2d_part_matches_reference_with_period(part50):
    pos, idp = part50["pos"], part50["Idp"].astype(np.int64)
    fluid = np.nonzero(part50["Type"] == 3)[0]
    periodic = ((PERIOD_2D, 0, 0),)
    fast = find_neighbours(pos, 2 * H_2D, fluid, dim=2, periodic=periodic, idp=idp)
    sub = fluid[::7]  # the brute force on a subset keeps the test fast
    ref = reference_neighbours(pos, 2 * H_2D, sub, dim=2, periodic=periodic, idp=idp)
    rows = np.searchsorted(fluid, sub)
    for r_ref, r in enumerate(rows):
        j, d = fast.of(r)
        jr, dr = ref.of(r_ref)
        np.testing.assert_array_equal(j, jr)
        np.testing.assert_array_equal(d, dr)
    check_invariants(fast, pos, 2 * H_2D, idp)
    # h/dp = 1.414 with support 2h: about 22 neighbours inside the fluid
    assert 20 <= np.median(fast.counts) <= 24
    # the period adds neighbours to the particles near x = 0 and x = 3
    plain = find_neighbours(pos, 2 * H_2D, fluid, dim=2, idp=idp)
    near = (pos[fluid, 0] < 2 * H_2D) | (pos[fluid, 0] > 3.0 - 2 * H_2D)
    assert np.all(fast.counts[~near] == plain.counts[~near])
    assert fast.counts[near].sum() > plain.counts[near].sum()


@pytest.mark.realdata
def test_real_3d_part_matches_reference(run3d):
    from dsph_post.io import bi4  # the lead's reader

    raw = bi4.read(run3d / "data" / "Part_0000.bi4")
    pos = np.asarray(raw.arrays["pos"], dtype=np.float64)
    sub = np.arange(0, pos.shape[0], max(1, pos.shape[0] // 300))
    span = pos.max(axis=0) - pos.min(axis=0)
    support = float(np.cbrt(np.prod(span) / pos.shape[0]) * 3)
    fast = find_neighbours(pos, support, sub, dim=3)
    ref = reference_neighbours(pos, support, sub, dim=3)
    assert_same(fast, ref)
    assert fast.counts.mean() > 5
