"""The neighbour-list memory budget (issue 13 item 5a): checked before the lists are built."""

from __future__ import annotations

import numpy as np
import pytest

from dsph_post.errors import SettingsError
from dsph_post.settings import Settings
from dsph_post.sph.neighbours import (
    BACKENDS,
    default_memory_limit,
    estimate_entries,
    find_neighbours,
)


def lattice(n_side: int, dp: float) -> np.ndarray:
    x, z = np.meshgrid(np.arange(n_side) * dp, np.arange(n_side) * dp, indexing="ij")
    pos = np.zeros((x.size, 3))
    pos[:, 0], pos[:, 2] = x.ravel(), z.ravel()
    return pos


@pytest.mark.parametrize("dim", [2, 3])
def test_estimate_within_a_factor_of_the_true_count(dim):
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 1, (4000, 3))
    if dim == 2:
        pos[:, 1] = 0.0
    support = 0.05 if dim == 2 else 0.15
    p = pos[:, [0, 2]] if dim == 2 else pos
    true = find_neighbours(pos, support, dim=dim).indices.size
    est = estimate_entries(p, support, pos.shape[0])
    assert 0.7 < est / true < 1.5, (est, true)


def test_collapsed_cluster_is_refused_before_building():
    # the case in small: 4,000 of 10,000 particles on one point
    pos = lattice(100, 0.01)
    pos[:4000] = pos[5000]
    for backend in ("numba", "kdtree"):
        with pytest.raises(SettingsError, match="GiB.*collapsed onto a point"):
            BACKENDS[backend](pos, 0.03, dim=2, memory_limit=200e6)
    # with room, the same part runs and every collapsed particle sees the others
    nb = find_neighbours(pos, 0.03, dim=2, memory_limit=float("inf"))
    assert nb.counts[:4000].min() >= 3999


def test_huge_h_is_refused_with_the_default_limit_scaled_down():
    pos = lattice(80, 0.01)  # 6,400 particles, h 100 times too large: all see all
    with pytest.raises(SettingsError, match="smoothing length h far too large"):
        find_neighbours(pos, 2.0, dim=2, memory_limit=1e8)
    assert default_memory_limit() > 2**28


def test_stage_option():
    s = Settings()
    assert not hasattr(s.neighbours, "backend")
    assert s.neighbours.memory_limit_gib == 0.0
    # an old settings file's backend gets its own message, not "unknown key"
    with pytest.raises(SettingsError, match="neighbours.backend was removed: the search is"):
        Settings().update({"neighbours": {"backend": "kdtree"}}, origin="old.toml")
    with pytest.raises(SettingsError, match="memory_limit_gib"):
        type(s.neighbours)(memory_limit_gib=-1.0).validate()
