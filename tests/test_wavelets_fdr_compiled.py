"""The compiled detector (``fdr.detect_compiled``) against the vectorised numpy one, bit for bit.

Every array of the result is compared as int64 views (floats) or exactly (integers): the
kernel reproduces pywt's summation order of the periodization DWT and the numpy path's
expressions (dsph_post/wavelets/_numba_fdr.py), so no tolerance is needed.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numba
import numpy as np
import pytest
import pywt
from test_wavelets_fdr import FIELDS, csr

from dsph_post.batch import process_part
from dsph_post.errors import SettingsError
from dsph_post.io.discover import discover
from dsph_post.settings import Settings
from dsph_post.stages import plan
from dsph_post.wavelets import _numba_fdr, fdr

#: Every option the kernel covers, and another q.
COVERED = [
    {},
    {"coefficients": "all"},
    {"fdr_quantile": "t"},
    {"fdr_quantile": "t", "coefficients": "all", "q": 0.1},
    {"q": 0.2},
]


def assert_bits(a, b):
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        if x.dtype.kind == "f":
            np.testing.assert_array_equal(x.view(np.int64), y.view(np.int64), err_msg=name)
        else:
            np.testing.assert_array_equal(x, y, err_msg=name)
    assert a.options == b.options


def random_sequences(seed: int):
    """Lengths 0..200 (past the insertion sorts' limits) and a few long ones, every kind."""
    rng = np.random.default_rng(seed)
    lengths = list(range(0, 201)) * 3 + [255, 256, 257, 600]
    seqs = []
    for length in lengths:
        kind = rng.integers(7)
        t = np.arange(length)
        x = np.cos(3 * t / max(length, 1)) + rng.normal(0, 0.05, length)
        if kind == 1 and length > 2:
            x[rng.integers(1, length) :] += rng.choice([-1, 1]) * rng.uniform(0, 3)
        elif kind == 2:
            x = np.full(length, rng.normal())  # constant: degenerate
        elif kind == 3:
            x = np.zeros(length)
        elif kind == 4:
            x = np.round(x, 1)  # many tied |d| and tied jumps
        elif kind == 5:
            x = x * 10.0 ** rng.integers(-30, 30)  # magnitudes far from 1
        elif kind == 6 and length > 0:
            x[rng.integers(length)] = 1e26  # one extreme neighbour
        seqs.append(x)
    return csr(seqs)


@pytest.mark.parametrize("opts", COVERED)
def test_compiled_equals_numpy_bit_for_bit(opts):
    values, offsets = random_sequences(21)
    ref = fdr.detect_numpy(values, offsets, **opts)
    for parallel in (False, True):
        assert_bits(fdr.detect_compiled(values, offsets, parallel=parallel, **opts), ref)
    counts = ref.status_counts()
    assert all(counts[name] > 0 for name in ("ok", "too_short", "isolated", "degenerate"))
    assert ref.disc_count.sum() > 0
    assert ref.n_coeffs.max() > _numba_fdr.SELECT_MIN  # the medians by selection ran


def test_many_candidates_take_the_merge_sort_and_medians_the_selection():
    """Cauchy noise on long sequences: more than INSERTION_MAX coefficients reach the
    smallest threshold sigma min(z), so the candidates take the merge sort, and m is far
    above SELECT_MIN, so both medians take the selection; ties from rounding included."""
    rng = np.random.default_rng(26)
    seqs = [np.cumsum(rng.standard_cauchy(length)) for length in range(500, 620, 3)]
    seqs += [np.round(s, 0) for s in seqs[:10]]
    values, offsets = csr(seqs)
    wav = pywt.Wavelet(fdr.WAVELET)
    most = 0
    for s in seqs:
        k_lo, k_hi = fdr.inside_range(len(s), wav.dec_len)
        absd = np.abs(pywt.dwt(s, wav, mode="periodization")[1][k_lo:k_hi])
        sig = np.median(absd) / fdr.MAD_NORMAL
        z = fdr.fdr_quantiles(absd.size, 0.025, "normal")
        most = max(most, int(np.sum(absd >= sig * z.min())))
    assert most > _numba_fdr.INSERTION_MAX
    assert np.diff(offsets).min() // 2 > _numba_fdr.SELECT_MIN
    ref = fdr.detect_numpy(values, offsets)
    assert_bits(fdr.detect_compiled(values, offsets, parallel=False), ref)
    assert ref.disc_count.sum() > 0


def test_compiled_equals_reference():
    values, offsets = random_sequences(22)
    assert_bits(fdr.detect_compiled(values, offsets), fdr.detect_reference(values, offsets))


def test_result_is_the_same_for_any_thread_count():
    parts = [random_sequences(seed) for seed in range(30, 34)]
    values = np.concatenate([v for v, _ in parts])
    lengths = np.concatenate([np.diff(o) for _, o in parts])
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    n_rows = offsets.size - 1
    assert n_rows > 2 * _numba_fdr.BLOCK  # several blocks over the threads
    serial = fdr.detect_compiled(values, offsets, parallel=False)
    before = numba.get_num_threads()
    try:
        for threads in range(1, numba.config.NUMBA_NUM_THREADS + 1):
            numba.set_num_threads(threads)
            assert_bits(fdr.detect_compiled(values, offsets, parallel=True), serial)
            assert_bits(fdr.detect(values, offsets), serial)  # serial path at 1 thread
    finally:
        numba.set_num_threads(before)


def _detect_in_worker(values, offsets):
    return fdr.detect_compiled(values, offsets, parallel=True)


def test_a_forked_worker_runs_the_threaded_kernel_with_the_same_result():
    """After the parent ran the threaded kernel, a forked worker (the pipeline's --jobs
    forks) runs it too: numba's fork-safe layer (GNU OpenMP would kill the child)."""
    values, offsets = random_sequences(25)
    parent = fdr.detect_compiled(values, offsets, parallel=True)
    context = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(max_workers=1, mp_context=context) as pool:
        child = pool.submit(_detect_in_worker, values, offsets).result(timeout=120)
    assert_bits(child, parent)


def test_detect_uses_numpy_for_frame_wide_options_and_compiled_refuses_them():
    values, offsets = random_sequences(24)
    for opts in ({"sigma": "pooled"}, {"fdr_quantile": "calibrated"}):
        # the numpy path's threshold table of an m held by degenerate rows only is inf,
        # times their sigma 0: NaN, never compared (its warning is not this test's)
        with np.errstate(invalid="ignore"):
            fast = fdr.detect(values, offsets, **opts)
            assert_bits(fast, fdr.detect_numpy(values, offsets, **opts))
        with pytest.raises(SettingsError, match="compiled detector covers"):
            fdr.detect_compiled(values, offsets, **opts)
    with pytest.raises(SettingsError, match="sigma must be one of"):
        fdr.detect_compiled(values, offsets, sigma="median")


def test_empty_and_all_short_inputs():
    for seqs in ([], [[]], [[1.0, 2.0, 3.0]], [[], [1.0] * 7]):
        values, offsets = csr(seqs)
        assert_bits(fdr.detect_compiled(values, offsets), fdr.detect_numpy(values, offsets))


@pytest.mark.realdata
@pytest.mark.parametrize(
    "run_name, part",
    [
        ("v5.0-partvtk-allvars", 0),  # 2D, L = 12..28
        ("v5.4-CaseSloshingMotion_dp0.004_out", 9),  # 2D, L from 7
        ("v5.4-CaseDambreak3D_dp0.02_out", 1),  # 3D, L = 59..187: medians by selection
    ],
)
def test_real_runs_compiled_equals_numpy(dsph_data, run_name, part):
    run = discover(dsph_data / run_name)
    ctx = process_part(run, run.parts[part], Settings(), plan(["sequences"]))
    values, offsets = ctx.results["sequences"], ctx.results["neighbours"].offsets
    for opts in COVERED[:4]:
        ref = fdr.detect_numpy(values, offsets, **opts)
        for parallel in (False, True):
            assert_bits(fdr.detect_compiled(values, offsets, parallel=parallel, **opts), ref)
        assert ref.disc_count.sum() > 0
