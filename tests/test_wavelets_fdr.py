from __future__ import annotations

import numpy as np
import pytest
import pywt
from test_sph_neighbours import H_2D, PERIOD_2D, read_vtk

from dsph_post.errors import InputError, SettingsError
from dsph_post.sph.neighbours import find_neighbours
from dsph_post.sph.sequences import sequences
from dsph_post.synth.signals import irregular_cosine, segmentwise_cosine, sod_solution
from dsph_post.wavelets import fdr

FIELDS = (
    "seq_len",
    "disc_count",
    "disc_first",
    "disc_sigma",
    "disc_threshold",
    "disc_status",
    "n_coeffs",
    "break_offsets",
    "breaks",
)
OPTIONS = [
    {},
    {"sigma": "pooled"},
    {"fdr_quantile": "t"},
    {"coefficients": "all"},
    {"coefficients": "all", "sigma": "pooled", "fdr_quantile": "t", "q": 0.1},
]


def assert_identical(a, b):
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def csr(seqs):
    lengths = [len(s) for s in seqs]
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    values = np.concatenate([np.asarray(s, float) for s in seqs]) if seqs else np.zeros(0)
    return values, offsets


@pytest.mark.parametrize("n", [8, 16, 32, 64])
def test_impulse_pins_support_alignment(n):
    """d_k depends on exactly the samples support_start(k) .. +F-1 (mod n)."""
    flen = pywt.Wavelet(fdr.WAVELET).dec_len
    assert flen == 6
    reach = np.zeros((n // 2, n), dtype=bool)
    for i in range(n):
        x = np.zeros(n)
        x[i] = 1.0
        _, d = pywt.dwt(x, fdr.WAVELET, mode="periodization")
        reach[:, i] = np.abs(d) > 1e-14
    for k in range(n // 2):
        window = (fdr.support_start(k, flen) + np.arange(flen)) % n
        np.testing.assert_array_equal(np.nonzero(reach[k])[0], np.sort(window))
    # inside range: exactly the k whose support lies in [0, L-1] without wrapping
    for length in range(n // 2 + 1, n + 1):
        if length < fdr.MIN_LENGTH:
            continue
        k_lo, k_hi = fdr.inside_range(length, flen)
        inside = [
            k
            for k in range(n // 2)
            if np.all(np.nonzero(reach[k])[0] <= length - 1)
            and not (reach[k, 0] and reach[k, n - 1])
        ]
        assert list(range(k_lo, int(k_hi))) == inside, length


@pytest.mark.parametrize("opts", OPTIONS)
def test_fast_equals_reference_random(opts):
    rng = np.random.default_rng(11)
    seqs = []
    for length in list(range(0, 81)) * 6:
        kind = rng.integers(5)
        if opts.get("sigma") == "pooled" and kind in (2, 3) and rng.random() < 0.9:
            kind = 0  # a pooled median over many constants would be 0: all degenerate
        t = np.arange(length)
        x = np.cos(3 * t / max(length, 1)) + rng.normal(0, 0.05, length)
        if kind == 1 and length > 2:
            x[rng.integers(1, length) :] += rng.choice([-1, 1]) * rng.uniform(0, 2)
        elif kind == 2:
            x = np.full(length, rng.normal())  # constant: degenerate
        elif kind == 3:
            x = np.zeros(length)
        elif kind == 4:
            x = np.round(x, 1)  # many tied |d|
        seqs.append(x)
    values, offsets = csr(seqs)
    fast = fdr.detect(values, offsets, **opts)
    ref = fdr.detect_reference(values, offsets, **opts)
    assert_identical(fast, ref)
    counts = fast.status_counts()
    assert all(counts[name] > 0 for name in ("ok", "too_short", "isolated"))
    assert fast.disc_count.sum() > 0


def test_statuses_and_outputs():
    rng = np.random.default_rng(12)
    step = np.r_[np.zeros(10), np.ones(12) * 5.0] + rng.normal(0, 0.01, 22)
    seqs = [[], np.arange(7.0), np.full(20, 3.0), np.zeros(9), step, rng.normal(0, 1, 22)]
    res = fdr.detect(*csr(seqs))
    s = fdr.STATUS
    assert list(res.disc_status) == [
        s["isolated"],
        s["too_short"],
        s["degenerate"],
        s["degenerate"],
        s["ok"],
        s["ok"],
    ]
    assert fdr.STATUS_NAMES[res.disc_status[0]] == "isolated"
    np.testing.assert_array_equal(res.seq_len, [0, 7, 20, 9, 22, 22])
    # the step between neighbours 10 and 11: one break, 10 neighbours in segment 1
    np.testing.assert_array_equal(res.breaks_of(4), [10])
    assert res.disc_first[4] == 10 and res.disc_count[4] == 1
    assert np.isfinite(res.disc_threshold[4]) and res.disc_threshold[4] > 0
    # no flags and NaN sigma where nothing was tested
    assert np.all(res.disc_count[:4] == 0) and np.all(res.disc_first[:4] == 0)
    assert np.isnan(res.disc_sigma[:2]).all() and np.isnan(res.disc_threshold[:4]).all()
    # coif1 inside coefficients: m = floor((L - 4) / 2)
    np.testing.assert_array_equal(res.n_coeffs, [0, 0, 8, 2, 9, 9])


def test_bad_options():
    values, offsets = csr([np.arange(10.0)])
    for bad in (
        {"sigma": "global"},
        {"fdr_quantile": "chi2"},
        {"coefficients": "some"},
        {"q": 0.0},
        {"q": 1.5},
        {"q": "x"},
    ):
        with pytest.raises(SettingsError):
            fdr.detect(values, offsets, **bad)
        with pytest.raises(SettingsError):
            fdr.detect_reference(values, offsets, **bad)
    with pytest.raises(SettingsError):
        fdr.detect(values, np.array([0, 5]))
    with pytest.raises(InputError):
        fdr.detect(np.r_[values[:-1], np.nan], offsets)


def run_trials(length, jump, trials, seed, opts, lo=3):
    """Recall (break found within one neighbour) or, for jump 0, the false-alarm rate."""
    rng = np.random.default_rng(seed)
    amp, cycles = (3.0, 1.0) if length < 100 else (10.0, 2.0)
    seqs, truth = [], []
    for _ in range(trials):
        b = [int(rng.integers(lo, length - 1))] if jump else []
        x, _ = segmentwise_cosine(
            length, b, [jump] * len(b), 1.0, rng, amplitude=amp, cycles=cycles,
            phase=rng.uniform(0, 2 * np.pi),
        )  # fmt: skip
        seqs.append(x)
        truth.append(b)
    res = fdr.detect(*csr(seqs), **opts)
    if not jump:
        return res.fraction_flagged()
    return np.mean([np.any(np.abs(res.breaks_of(c) - truth[c][0]) <= 1) for c in range(trials)])


# The one-level coif1 detail answers a jump J with at most 0.44 J (the largest partial sum
# of its high-pass filter) for one parity of the break and 0.41 J for the other; with m = 254
# coefficients (512 samples) the first FDR threshold is z(q/2m) = 3.9 sigma, so a 12-sigma
# jump is found with probability Phi(0.41*12 - 3.9) .. Phi(0.44*12 - 3.9) = 0.85 .. 0.92.
# 16 sigma gives > 0.99. The tests pin those levels.
@pytest.mark.parametrize("length", [22, 512])
@pytest.mark.parametrize("opts", [{}, {"sigma": "pooled"}, {"coefficients": "all"}])
def test_recall_large_jumps(length, opts):
    trials = 1500 if length < 100 else 600
    assert run_trials(length, 16.0, trials, 1, opts) >= 0.9
    if length == 512 or opts:
        assert run_trials(length, 12.0, trials, 2, opts) >= 0.84


def test_blind_spot_after_second_neighbour():
    # a jump between neighbours 2 and 3 lies only in the support of d_1, which answers it
    # with 0.057 J: even a 24-sigma jump there is not seen with the inside coefficients
    rng = np.random.default_rng(3)
    seqs = [segmentwise_cosine(22, [2], [24.0], 1.0, rng)[0] for _ in range(200)]
    res = fdr.detect(*csr(seqs))
    assert np.mean([2 in res.breaks_of(c) for c in range(res.n)]) < 0.15
    seqs = [segmentwise_cosine(22, [4], [24.0], 1.0, rng)[0] for _ in range(200)]
    res = fdr.detect(*csr(seqs))
    assert np.mean([4 in res.breaks_of(c) for c in range(res.n)]) > 0.9


@pytest.mark.parametrize("length", [22, 512])
def test_false_alarms(length):
    trials = 3000 if length < 100 else 1000
    pooled = run_trials(length, 0.0, trials, 4, {"sigma": "pooled"})
    particle = run_trials(length, 0.0, trials, 4, {})
    assert pooled <= 0.05
    # the per-particle median of m = 9 coefficients is a noisy sigma: more false alarms
    assert particle <= (0.15 if length < 100 else 0.05)
    if length < 100:
        # the paper's literal "all" reading: padding copies collapse sigma
        assert run_trials(length, 0.0, trials, 4, {"coefficients": "all"}) > 3 * particle


@pytest.mark.parametrize("drop", [0.3, 0.55])
def test_irregular_sampling(drop):
    rng = np.random.default_rng(5)
    seqs, truth = [], []
    for _ in range(400):
        b = int(rng.integers(60, 450))
        _, x, kept = irregular_cosine(drop, [b], [16.0], 1.0, rng)
        seqs.append(x)
        truth.append(kept[0])
    res = fdr.detect(*csr(seqs))
    found = [np.any(np.abs(res.breaks_of(c) - truth[c]) <= 1) for c in range(len(seqs))]
    assert np.mean(found) >= 0.9


def test_sod_shock_flagged_fan_not():
    x = (np.arange(512) + 0.5) / 512
    sod = sod_solution(x, 0.2)
    rng = np.random.default_rng(6)
    for _ in range(5):
        p = sod["p"] + rng.normal(0, 0.002, x.size)
        res = fdr.detect(p, np.array([0, x.size]))
        brk = res.breaks_of(0)
        shock = int(np.searchsorted(x, sod["x_shock"]))  # samples before the shock
        assert np.any(np.abs(brk - shock) <= 1)
        fan = (x[brk - 1] > sod["x_head"] - 0.01) & (x[brk - 1] < sod["x_tail"] + 0.01)
        assert not np.any(fan)


@pytest.mark.realdata
def test_real_part_fast_equals_reference(allvars):
    part = read_vtk(allvars / "vtkAll_0050.vtk")
    fluid = np.nonzero(part["Type"] == 3)[0]
    nb = find_neighbours(
        part["pos"], 2 * H_2D, fluid, dim=2, periodic=((PERIOD_2D, 0, 0),), idp=part["Idp"]
    )
    s = sequences(nb, part["Mass"], part["Press"], part["Rhop"])
    flagged = {}
    for coeffs in ("inside", "all"):
        fast = fdr.detect(s, nb.offsets, coefficients=coeffs)
        ref = fdr.detect_reference(s, nb.offsets, coefficients=coeffs)
        assert_identical(fast, ref)
        flagged[coeffs] = fast.fraction_flagged()
    # METHOD.md 3.3: the literal reading flags many more particles than the inside one
    assert flagged["all"] > 1.5 * flagged["inside"]
    assert 0.0 < flagged["inside"] < 0.6


def test_operating_point_for_the_accuracy_targets():
    """512-sample scene-1 signals: recall >= 0.9 at 12 sigma with false alarms <= 5% holds at
    q = 0.04 with pooled sigma (docs/detector.md); METHOD.md's default q = 0.025 stays below
    0.9 at 12 sigma (the coif1 response bound above), which this pins too."""
    point = {"q": 0.04, "sigma": "pooled"}
    assert run_trials(512, 12.0, 4000, 11, point, lo=2) >= 0.9
    assert run_trials(512, 0.0, 4000, 12, point) <= 0.05
    assert run_trials(512, 12.0, 4000, 11, {}, lo=2) < 0.9


def test_sequence_scale_equals_the_median_of_each_row_bit_for_bit():
    """The block-wise partition gives np.median's value of every row (ties, zeros, empties)."""
    from dsph_post.wavelets.fdr import sequence_scale, sequence_scale_reference

    rng = np.random.default_rng(12)
    lengths = rng.integers(0, 70, size=3000)
    lengths[:4] = [0, 1, 2, 3]
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    values = rng.standard_normal(offsets[-1]) * 10.0 ** rng.integers(-30, 30, offsets[-1])
    values[::5] = 0.0
    values[::7] = np.round(values[::7])  # ties
    fast = sequence_scale(values, offsets)
    slow = sequence_scale_reference(values, offsets)
    np.testing.assert_array_equal(fast.view(np.int64), slow.view(np.int64))
    assert fast[0] == 0.0 and fast[1] == abs(values[offsets[1]])


def test_quantiles_from_scipy_special_equal_scipy_stats_bit_for_bit():
    """fdr.norm_isf / t_isf (scipy.special, cheap to import) give scipy.stats' isf exactly,
    over the p of every FDR table (q k / 2m) and the degrees of freedom the detector uses."""
    from scipy import stats

    ps = [np.array([0.25, 0.5, 0.005, 1e-300, 0.999999])]
    for m in (1, 2, 3, 7, 16, 33, 100, 1000):
        for q in (0.01, 0.05, 0.1, 0.5):
            ps.append(q * np.arange(1, m + 1) / (2 * m))
    p = np.concatenate(ps)
    want = stats.norm.isf(p)
    got = fdr.norm_isf(p)
    assert want.tobytes() == got.tobytes()
    assert np.signbit(fdr.norm_isf(0.5)) == np.signbit(stats.norm.isf(0.5))
    for df in (1.0, 2.0, 6.0, 99.0, 1e6, 1.0 / 0.3):
        assert stats.t.isf(p, df).tobytes() == fdr.t_isf(p, df).tobytes()
    assert float(fdr.t_isf(0.25, 5.0)) == float(stats.t.isf(0.25, 5.0))
