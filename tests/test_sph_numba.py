"""The compiled cell-linked-list search gives the kd-tree backend's lists bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from vtkref import vtk_module_arrays

from dsph_post.errors import SettingsError
from dsph_post.sph.neighbours import BACKENDS, find_neighbours

H_2D = 0.0282843  # Run.out of the real 2D run: KernelH
PERIOD_2D = 3.02


def bits(a: np.ndarray) -> np.ndarray:
    """The array's bytes as integers: equal bits, zeros' signs included."""
    a = np.ascontiguousarray(a)
    return a.view(np.int64) if a.dtype == np.float64 else a


def assert_bit_identical(a, b):
    for name in ("offsets", "indices", "distances", "centres", "displacements"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        assert x.dtype == y.dtype, name
        np.testing.assert_array_equal(bits(x), bits(y), err_msg=name)
    assert a.support == b.support


def both(*args, **kwargs):
    fast = BACKENDS["numba"](*args, **kwargs)
    slow = BACKENDS["kdtree"](*args, **kwargs)
    assert_bit_identical(fast, slow)
    return fast


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("period", [None, 1.0, 0.3])
def test_random_cloud_bit_identical(dim, period):
    rng = np.random.default_rng(11 + dim)
    pos = rng.uniform(0, 1, (700, 3))
    if dim == 2:
        pos[:, 1] = 0.25
    idp = rng.permutation(10_000)[:700]
    centres = np.nonzero(rng.random(700) < 0.7)[0]
    support = 0.1 if dim == 2 else 0.18
    periodic = () if period is None else ((period, 0, 0),) + (((0, 0, period),) if dim == 3 else ())
    nb = both(pos, support, centres, dim=dim, idp=idp, periodic=periodic)
    assert nb.counts.mean() > 5
    ref = BACKENDS["reference"](pos, support, centres, dim=dim, idp=idp, periodic=periodic)
    np.testing.assert_array_equal(nb.indices, ref.indices)
    np.testing.assert_array_equal(nb.distances, ref.distances)


def test_lattice_ties_at_exactly_the_support():
    # a binary-exact lattice with support = 2 dp: every (2, 0) pair sits at r = support
    dp = 0.25
    x, z = np.meshgrid(np.arange(40) * dp, np.arange(30) * dp, indexing="ij")
    pos = np.zeros((x.size, 3))
    pos[:, 0], pos[:, 2] = x.ravel() + 0.25, z.ravel() - 1.5
    idp = np.random.default_rng(2).permutation(x.size)
    nb = both(pos, 2 * dp, dim=2, idp=idp, periodic=((40 * dp, 0, 0),))
    assert np.count_nonzero(nb.distances == 2 * dp) > 4000
    assert np.median(nb.counts) == 12


@pytest.mark.parametrize("periodic", [(), ((3.5, 0, 0), (0, 0, 3.5))])
def test_3d_rows_of_150_with_ties_bit_identical(periodic):
    # rows longer than RANK_MAX take the buckets' order (_numba._order_row): a binary-exact
    # lattice gives many equal distances within a row (ties broken by Idp), and a period
    # of 14 dp within 2 supports of 3.5 dp reaches particles through several images
    dp = 0.25
    g = np.arange(14) * dp
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    idp = np.random.default_rng(5).permutation(pos.shape[0])
    centres = np.arange(0, pos.shape[0], 3)
    nb = both(pos, 3.5 * dp, centres, dim=3, idp=idp, periodic=periodic)
    assert np.max(nb.counts) > 150
    r = nb.distances[nb.offsets[centres.size // 2] : nb.offsets[centres.size // 2 + 1]]
    assert np.unique(r).size < r.size / 4  # ties: the order is decided by Idp
    # and a jittered cloud (distinct distances) of about 150 neighbours a row
    jit = pos + np.random.default_rng(6).uniform(-0.1, 0.1, pos.shape) * dp
    nb = both(jit, 3.5 * dp, centres, dim=3, idp=idp, periodic=periodic)
    assert np.median(nb.counts) > 100


def test_edge_cases():
    pos = np.array([[0.0, 0, 0], [0.05, 0, 0], [5.0, 0, 0]])
    nb = both(pos, 0.1, dim=2)
    np.testing.assert_array_equal(nb.counts, [1, 1, 0])
    nb = both(pos, 0.1, np.zeros(0, dtype=np.int64), dim=2)
    assert nb.n_centres == 0 and nb.indices.size == 0
    both(np.zeros((0, 3)), 0.1, dim=3)
    # a support far larger than the domain, and one far smaller (the cell count cap)
    rng = np.random.default_rng(3)
    cloud = rng.uniform(0, 1, (300, 3))
    assert np.all(both(cloud, 50.0, dim=3).counts == 299)
    cloud[0] = (1e4, 0, 0)  # one far particle makes the box huge
    both(cloud, 1e-3, dim=3)
    both(cloud, 0.2, dim=3)
    # the same point many times: all equal distances, order by Idp
    stack = np.zeros((50, 3))
    nb = both(stack, 0.1, dim=3, idp=np.arange(50)[::-1].copy())
    np.testing.assert_array_equal(nb.counts, 49)


def test_fast_is_numba_and_errors():
    pos = np.random.default_rng(1).uniform(0, 1, (50, 3))
    assert_bit_identical(find_neighbours(pos, 0.3), BACKENDS["numba"](pos, 0.3))
    with pytest.raises(SettingsError):
        BACKENDS["numba"](pos, 0.1, periodic=((0.05, 0, 0),))


@pytest.mark.realdata
def test_real_2d_part_bit_identical(allvars):
    raw = vtk_module_arrays(allvars / "vtkAll_0050.vtk")
    pos = raw["pos"].astype(np.float64)
    idp = raw["Idp"].astype(np.int64)
    fluid = np.nonzero(raw["Type"] == 3)[0]
    nb = both(pos, 2 * H_2D, fluid, dim=2, periodic=((PERIOD_2D, 0, 0),), idp=idp)
    assert 20 <= np.median(nb.counts) <= 24


def test_a_signal_inside_compiled_code_stays_a_signal():
    """numba wraps a KeyboardInterrupt raised in its call-backs in SystemError."""
    from dsph_post.batch import Terminated
    from dsph_post.sph._compiled import call

    def wrapped(exc):
        def fn():
            try:
                raise exc
            except BaseException as inner:
                raise SystemError("returned a result with an exception set") from inner

        return fn

    with pytest.raises(KeyboardInterrupt):
        call(wrapped(KeyboardInterrupt()))
    with pytest.raises(Terminated):
        call(wrapped(Terminated()))
    with pytest.raises(SystemError):
        call(wrapped(ValueError("a real error")))


def test_pairs_within_rounding_of_the_support_are_decided_exactly():
    # r^2 decides away from the support; pairs a few ulps either side of it go through
    # the exact sqrt(r^2) <= support in both passes, as in the kd-tree backend
    rng = np.random.default_rng(5)
    support = 0.1
    centres = rng.uniform(0, 1, (400, 3))
    angle = rng.uniform(0, 2 * np.pi, 400)
    r = support * (1 + rng.integers(-8, 9, 400) * 2.0**-52)
    partners = centres.copy()
    partners[:, 0] += r * np.cos(angle)
    partners[:, 2] += r * np.sin(angle)
    pos = np.concatenate([centres, partners])
    nb = both(pos, support, np.arange(400), dim=2)
    near = np.abs(nb.distances - support) <= 1e-9 * support
    assert near.sum() > 100 and np.any(nb.distances == support)


@pytest.mark.parametrize("backend", ["numba", "kdtree", "reference"])
def test_non_finite_positions_are_refused(backend):
    pos = np.random.default_rng(1).uniform(0, 1, (50, 3))
    pos[7, 2] = np.nan
    with pytest.raises(SettingsError, match="finite"):
        BACKENDS[backend](pos, 0.3, dim=2)


def test_help_does_not_import_numba():
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    code = (
        "import sys\nfrom dsph_post.cli import main\n"
        "try:\n    main(['--help'], standalone_mode=False)\nexcept SystemExit:\n    pass\n"
        "print('numba' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip().splitlines()[-1] == "False"


def _cases():
    """A 2D periodic cloud and a 3D one with a period shorter than 2 support (repeats)."""
    rng = np.random.default_rng(21)
    pos2 = rng.uniform(0, 1, (3000, 3))
    pos2[:, 1] = 0.5
    pos3 = rng.uniform(0, 1, (2500, 3))
    idp3 = rng.permutation(9000)[:2500]
    return [
        (pos2, 0.06, dict(dim=2, periodic=((1.0, 0, 0),), idp=rng.permutation(3000))),
        (pos3, 0.12, dict(dim=3, periodic=((1.0, 0, 0), (0, 0, 0.2)), idp=idp3)),
    ]


@pytest.fixture
def numba_threads():
    """Restores numba's thread count of the main thread after the test."""
    import numba

    before = numba.get_num_threads()
    yield numba
    numba.set_num_threads(before)


@pytest.mark.slow
def test_runs_of_rows_on_threads_give_the_same_bits(monkeypatch, numba_threads):
    """From PARALLEL_MIN_CENTRES centres the rows are cut into runs, one a thread, each
    searched by the one-pass kernel into its own region of the lists (the later runs
    moved down at the end): the same bits as one run, for any number of runs, with the
    lists grown from a small guess (a run then gets lists of its own) and with periods
    shorter than two supports (rows deduped in place); no count pass."""
    from dsph_post.sph import _compiled, _numba, neighbours

    monkeypatch.setattr(neighbours, "PARALLEL_MIN_CENTRES", 0)
    used, runs = [], []
    real_call, real_on = _compiled.call, neighbours._on_threads
    monkeypatch.setattr(_compiled, "call", lambda fn, *a: used.append(fn) or real_call(fn, *a))
    monkeypatch.setattr(neighbours, "_on_threads", lambda fn, n: runs.append(n) or real_on(fn, n))

    def search(pos, support, kw, threads):
        monkeypatch.setattr(_compiled, "threads", lambda: threads)
        used.clear()
        runs.clear()
        return BACKENDS["numba"](pos, support, **kw), set(used)

    numba = numba_threads
    numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
    for pos, support, kw in _cases():
        kernel = _numba.search_rows_3d if kw["dim"] == 3 else _numba.search_rows_2d
        one, kernels = search(pos, support, kw, 1)
        assert runs == [1] and kernel in kernels and _numba.count_pairs not in kernels
        assert_bit_identical(one, BACKENDS["kdtree"](pos, support, **kw))
        for threads in (2, 3, 7):  # more runs than cores, uneven
            lists, kernels = search(pos, support, kw, threads)
            assert runs == [threads] and _numba.count_pairs not in kernels
            assert_bit_identical(lists, one)
        monkeypatch.setattr(neighbours, "GUESS_MARGIN", 1e-3)  # every run outgrows its region
        lists, _ = search(pos, support, kw, 3)
        assert_bit_identical(lists, one)
        monkeypatch.setattr(neighbours, "GUESS_MARGIN", 1.15)
        counts = neighbours.count_neighbours(pos, support, dim=kw["dim"])  # on 3 threads
        monkeypatch.setattr(_compiled, "threads", lambda: 1)
        np.testing.assert_array_equal(
            counts, neighbours.count_neighbours(pos, support, dim=kw["dim"])
        )


def test_parts_below_the_parallel_size_search_in_one_run(monkeypatch):
    """A part of fewer centres than PARALLEL_MIN_CENTRES is searched in one run of rows
    on the calling thread whatever the thread count; from it, in one run a thread."""
    from dsph_post.sph import _compiled, neighbours

    runs, real_on = [], neighbours._on_threads
    monkeypatch.setattr(neighbours, "_on_threads", lambda fn, n: runs.append(n) or real_on(fn, n))
    monkeypatch.setattr(_compiled, "threads", lambda: 2)
    pos = np.random.default_rng(4).random((3000, 3))
    assert neighbours.PARALLEL_MIN_CENTRES >= 100_000
    lists = BACKENDS["numba"](pos, 0.08, dim=3)
    assert runs == [1]
    assert_bit_identical(lists, BACKENDS["kdtree"](pos, 0.08, dim=3))
    monkeypatch.setattr(neighbours, "PARALLEL_MIN_CENTRES", 100)  # the threads' path
    runs.clear()
    assert_bit_identical(BACKENDS["numba"](pos, 0.08, dim=3), lists)
    assert runs == [2]


def test_threads_only_on_the_main_thread(numba_threads):
    import threading

    from dsph_post.sph._compiled import threads

    numba = numba_threads
    numba.set_num_threads(1)
    assert threads() == 1
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    assert threads() == numba.config.NUMBA_NUM_THREADS
    seen = []
    worker = threading.Thread(target=lambda: seen.append(threads()))
    worker.start()
    worker.join()
    assert seen == [1]  # off the main thread: serial (workqueue is not thread-safe)


def test_serial_kernels_while_the_batch_writer_writes(numba_threads, tmp_path, monkeypatch):
    """While a serial batch's writer thread writes a part, the main thread's kernels take
    their serial paths (WRITER_BUSY); before and after, numba's threads."""
    from dsph_post.batch import part as batch_part
    from dsph_post.batch import run_pipeline
    from dsph_post.sph._compiled import WRITER_BUSY, threads
    from dsph_post.synth.rundir import write_run
    from dsph_post.synth.scenes import scene_sloshing

    numba = numba_threads
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    assert not WRITER_BUSY.is_set() and threads() == numba.config.NUMBA_NUM_THREADS
    WRITER_BUSY.set()
    try:
        assert threads() == 1
    finally:
        WRITER_BUSY.clear()
    run = write_run(scene_sloshing(dp=0.02, parts=3), tmp_path / "run", formats=("bi4",))
    seen = []
    real = batch_part.write_part

    def write_part(*args):
        seen.append(WRITER_BUSY.is_set())
        return real(*args)

    monkeypatch.setattr(batch_part, "write_part", write_part)
    assert run_pipeline(run, tmp_path / "out").counts()["done"] == 3
    assert seen == [True, True, True]
    assert not WRITER_BUSY.is_set() and threads() == numba.config.NUMBA_NUM_THREADS


def test_forked_workers_after_a_parallel_search():
    """A parallel search, then forked worker processes search (serial and parallel).

    In a fresh interpreter, so that this process's earlier numba calls do not choose the
    threading layer: GNU OpenMP (numba's default pick here) kills a forked child that
    enters parallel code; the fork-safe layer that ``_compiled.threads`` asks for does not.
    """
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    code = """
import multiprocessing, numba, numpy as np
from concurrent.futures import ProcessPoolExecutor
from dsph_post.sph import _numba, neighbours  # importing _numba asks for the layer
neighbours.PARALLEL_MIN_CENTRES = 0
pos = np.random.default_rng(3).uniform(0, 1, (3000, 3))
def search(threads):
    numba.set_num_threads(threads)
    nb = neighbours.find_neighbours_numba(pos, 0.05, dim=2, periodic=((1.0, 0, 0),))
    return [np.ascontiguousarray(a).view(np.int64) for a in
            (nb.offsets, nb.indices, nb.distances, nb.displacements)]
most = min(2, numba.config.NUMBA_NUM_THREADS)
first = search(most)
assert numba.threading_layer() in ("workqueue", "tbb"), numba.threading_layer()
ctx = multiprocessing.get_context("fork")
with ProcessPoolExecutor(2, mp_context=ctx) as pool:
    for out in pool.map(search, [1, most, 1, most]):
        assert all(np.array_equal(a, b) for a, b in zip(out, first))
print("ok", numba.threading_layer())
"""
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "ok"


def test_compiles_are_announced_and_cache_loads_are_not():
    from numba import njit

    from dsph_post.sph import _compiled

    lines: list[str] = []
    first = not _compiled._ANNOUNCE  # the CLI's run may have registered it already
    _compiled.announce_compiles(lines.append)

    @njit
    def doubled(x):
        return 2 * x

    assert doubled(3) == 6  # compiled now
    assert doubled(4) == 8  # already compiled: nothing said
    if first:
        assert lines[0] == "compiling kernels, first run only (cached for the next runs)"
    assert lines[-1].startswith("compiled kernel ") and "(doubled)" in lines[-1]
    said = [x for x in lines if "(doubled)" in x]
    assert len(said) == 2 and said[0].startswith("compiling kernel ")  # as it starts, then ends


@pytest.mark.parametrize("dim", [2, 3])
def test_one_pass_lists_grow_from_a_small_guess(monkeypatch, dim):
    """The serial search writes its rows in one pass into lists of a guessed size: a guess
    far too small grows them (several times, the rows written so far copied), the same
    bits; periods shorter than two supports included (rows deduped in place)."""
    from dsph_post.sph import _compiled, _numba, neighbours

    pos, support, kw = _cases()[dim - 2]
    whole = BACKENDS["numba"](pos, support, **kw)
    monkeypatch.setattr(neighbours, "GUESS_MARGIN", 1e-3)
    calls, real_call = [], _compiled.call
    monkeypatch.setattr(_compiled, "call", lambda fn, *a: calls.append(fn) or real_call(fn, *a))
    grown = BACKENDS["numba"](pos, support, **kw)
    kernel = _numba.search_rows_3d if dim == 3 else _numba.search_rows_2d
    assert calls.count(kernel) > 2  # resumed after each growth
    assert_bit_identical(grown, whole)
    assert_bit_identical(grown, BACKENDS["kdtree"](pos, support, **kw))


@pytest.mark.parametrize("threads", [1, 3])
def test_one_pass_over_the_budget_is_refused_with_the_exact_count(monkeypatch, threads):
    """Lists that outgrow a small guess up to the memory budget stop the one pass; the
    error then gives the count pass's exact entries (and each centre's count), as a
    guess near the budget does before anything is built; in runs of rows on threads
    too, where a run that outgrows its share of a budget the whole lists fit is resumed
    at its exact size (the same bits)."""
    from dsph_post.sph import _compiled, neighbours
    from dsph_post.sph.neighbours import NUMBA_BYTES_PER_ENTRY, BudgetError

    pos, support, kw = _cases()[1]
    kw = {k: v for k, v in kw.items() if k != "periodic"}
    whole = BACKENDS["numba"](pos, support, **kw)
    nnz = whole.indices.size
    monkeypatch.setattr(neighbours, "PARALLEL_MIN_CENTRES", 0)
    monkeypatch.setattr(_compiled, "threads", lambda: threads)
    limit = 0.5 * nnz * NUMBA_BYTES_PER_ENTRY
    for margin in (1e-3, 1.15):  # grown to the budget / counted first
        monkeypatch.setattr(neighbours, "GUESS_MARGIN", margin)
        with pytest.raises(BudgetError) as err:
            BACKENDS["numba"](pos, support, memory_limit=limit, **kw)
        assert err.value.entries == nnz
        np.testing.assert_array_equal(err.value.counts, whole.counts)
    # the rows of the first third with twice the neighbours: that run outgrows its share
    dense = np.concatenate([pos[: pos.shape[0] // 3] * 0.7, pos[pos.shape[0] // 3 :]])
    ref = BACKENDS["kdtree"](dense, support, **kw)
    monkeypatch.setattr(neighbours, "GUESS_MARGIN", 1e-3)
    limit = 1.01 * ref.indices.size * NUMBA_BYTES_PER_ENTRY
    assert_bit_identical(BACKENDS["numba"](dense, support, memory_limit=limit, **kw), ref)


def _candidates(pos, support, dim, box=None):
    """Candidate pairs the count pass visits (the particles of the cells scanned), summed."""
    from dsph_post.sph import _numba, neighbours

    p, _ = neighbours._coords(pos, dim)
    per = neighbours.CELLS_PER_SUPPORT[dim]
    box = neighbours.grid_box(p, support, per) if box is None else box
    centres = np.arange(p.shape[0], dtype=np.int64)
    lo, ext, cell, ncell, order, start, ps, csort, crow = _numba.cell_sort(
        p, float(support), centres, per, box
    )
    _, cand = _numba.count_pairs(
        ps, start, lo, ext, cell, ncell, np.zeros((1, p.shape[1])), float(support), csort, crow
    )
    return int(cand.sum())


@pytest.mark.parametrize("dim", [2, 3])
def test_far_particles_cost_nothing_and_keep_their_neighbours(dim):
    """Issue 27: one particle at 1e6 m made every cell 16.5 m (the box's cell cap) and the
    search six times slower. The grid now covers the bulk (grid_box) and a far particle
    lands in a clipped border cell: the same lists as the kd tree's, bit for bit, and
    about the candidate pairs of the cloud alone, where the whole box's grid visits
    hundreds of times more (the control)."""
    from dsph_post.sph import neighbours

    rng = np.random.default_rng(27)
    side = 40 if dim == 2 else 16
    g = np.arange(side) * 0.01
    if dim == 2:
        x, z = np.meshgrid(g, g, indexing="ij")
        cloud = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], 1)
    else:
        cloud = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    cloud = cloud + rng.normal(0, 0.001, cloud.shape) * ([1, dim == 3, 1])
    support = 0.025
    # two far particles within the support of each other, and one far on the other side
    far = np.array([[1e6, 0.0, 0.3], [1e6 + 0.01, 0.0, 0.3], [-0.2, 0.0, -5e5]])
    pos = np.concatenate([cloud, far])
    idp = rng.permutation(pos.shape[0])
    nb = both(pos, support, dim=dim, idp=idp)
    n = cloud.shape[0]
    np.testing.assert_array_equal(nb.counts[n:], [1, 1, 0])
    assert nb.indices[nb.offsets[n]] == n + 1
    sub = np.r_[np.arange(0, n, 37), n, n + 1, n + 2]
    ref = BACKENDS["reference"](pos, support, sub, dim=dim, idp=idp)
    fast = BACKENDS["numba"](pos, support, sub, dim=dim, idp=idp)
    for name in ("offsets", "indices", "distances"):  # (the reference's zeros have a sign)
        np.testing.assert_array_equal(bits(getattr(fast, name)), bits(getattr(ref, name)))
    alone = _candidates(cloud, support, dim)
    with_far = _candidates(pos, support, dim)
    assert with_far <= 1.1 * alone + 100, (with_far, alone)
    p, _ = neighbours._coords(pos, dim)
    whole = np.stack([p.min(axis=0), p.max(axis=0)])  # the grid over the whole box
    assert _candidates(pos, support, dim, whole) > 20 * alone


def _address(a: np.ndarray) -> int:
    return a.__array_interface__["data"][0]


def test_the_next_search_writes_into_the_last_lists_once_they_are_gone():
    """The lists' memory is reused by the next search (fresh pages cost their first
    write) only when nothing holds a view of them: a slice kept by a caller keeps its
    values, and the reused lists are the same bits."""
    from dsph_post.sph import neighbours

    rng = np.random.default_rng(8)
    a_pos, b_pos = rng.uniform(0, 1, (2000, 3)), rng.uniform(0, 1, (2000, 3))
    ref = BACKENDS["kdtree"](b_pos, 0.15, dim=3)
    first = BACKENDS["numba"](a_pos, 0.15, dim=3)
    where = _address(first.indices), _address(first.displacements)
    again = BACKENDS["numba"](b_pos, 0.15, dim=3)  # the first still held: fresh lists
    assert not np.shares_memory(again.indices, first.indices)
    kept = first.distances[5:50]
    values = kept.copy()
    del first
    other = BACKENDS["numba"](b_pos, 0.15, dim=3)  # a slice of the first kept: fresh
    assert not np.shares_memory(other.distances, kept)
    np.testing.assert_array_equal(kept, values)
    assert_bit_identical(other, ref)
    del kept, again, other
    neighbours.release_spare()
    first = BACKENDS["numba"](a_pos, 0.15, dim=3)
    where = _address(first.indices), _address(first.displacements)
    del first
    reused = BACKENDS["numba"](b_pos, 0.15, dim=3)
    assert (_address(reused.indices), _address(reused.displacements)) == where
    assert_bit_identical(reused, ref)


def test_blocks_write_into_the_same_memory_and_let_it_go_after(monkeypatch):
    """A part's lists in blocks (each_block): every block after the first is written
    into the block's before, and the last block's memory is let go at the end."""
    from dsph_post.sph import neighbours
    from dsph_post.stages.neighbours import NeighbourBlocks, each_block, split_blocks

    pos = np.random.default_rng(9).uniform(0, 1, (3000, 3))
    centres = np.arange(3000)
    counts = neighbours.count_neighbours(pos, 0.12, centres)
    blocks = NeighbourBlocks(
        centres, split_blocks(counts, counts.sum() / 4), counts, 0.12,
        lambda rows: BACKENDS["numba"](pos, 0.12, rows, dim=3), counts.sum() / 4,
    )  # fmt: skip
    seen = each_block(blocks, lambda nb, rows: (_address(nb.indices), nb.counts.copy()))
    assert blocks.n_blocks >= 4
    assert len({where for where, _ in seen}) == 1  # one memory for every block
    np.testing.assert_array_equal(np.concatenate([c for _, c in seen]), counts)
    assert neighbours._SPARE == []
