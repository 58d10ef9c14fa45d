"""Independent review of the neighbours / sequences / discontinuities stages (METHOD.md 1-3).

Nothing here reuses the detector's own alignment helpers (``support_start``, ``inside_range``):
the coefficient supports are measured from pywt by impulses, and a second, independent
per-sequence detector is written from METHOD.md section 3 and compared with ``detect``.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import pywt
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import stats
from test_wavelets_fdr import FIELDS

from dsph_post.frame import CaseConstants, Frame
from dsph_post.settings import Settings
from dsph_post.sph.neighbours import find_neighbours, reference_neighbours
from dsph_post.sph.sequences import sequences
from dsph_post.stages import PartContext, plan, run_stages
from dsph_post.wavelets import fdr


def csr(seqs):
    offsets = np.concatenate([[0], np.cumsum([len(s) for s in seqs])]).astype(np.int64)
    values = np.concatenate([np.asarray(s, float) for s in seqs]) if seqs else np.zeros(0)
    return values, offsets


def assert_identical(a, b):
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


# --------------------------------------------------------------------------------------
# An independent detector, written from METHOD.md section 3 with supports measured by impulses


@functools.cache
def supports(n: int) -> tuple[tuple[int, ...], ...]:
    """For each detail d_k of length-n periodization coif1: its samples in cyclic order."""
    jac = np.array([pywt.dwt(np.eye(n)[i], "coif1", mode="periodization")[1] for i in range(n)])
    out = []
    for k in range(n // 2):
        s = set(np.nonzero(np.abs(jac[:, k]) > 1e-12)[0].tolist())
        # the cyclic start: the one sample whose predecessor is not in the set
        start = [i for i in s if (i - 1) % n not in s]
        assert len(start) == 1 and len(s) == 6
        out.append(tuple((start[0] + j) % n for j in range(6)))
    return tuple(out)


def my_detect_one(seq, q=0.025, coefficients="inside", quantile="normal", sig=None):
    """(status, sigma, threshold, breaks) of one sequence, straight from METHOD.md."""
    seq = np.asarray(seq, float)
    L = seq.size
    if L == 0:
        return "isolated", np.nan, np.nan, []
    if L < 8:
        return "too_short", np.nan, np.nan, []
    n = 1
    while n < L:
        n *= 2
    x = np.r_[seq, np.repeat(seq[-1], n - L)]
    d = pywt.dwt(x, "coif1", mode="periodization")[1]
    sup = supports(n)
    if coefficients == "inside":
        # support inside the L real samples, without wrapping around
        ks = [k for k in range(n // 2) if list(sup[k]) == list(range(sup[k][0], sup[k][0] + 6))
              and sup[k][-1] <= L - 1]  # fmt: skip
    else:
        ks = list(range(n // 2))
    absd = np.abs(d[ks])
    m = len(ks)
    sigma = np.median(absd) / 0.6745 if sig is None else sig
    if sigma <= 1e-12 * np.median(np.abs(seq)):
        return "degenerate", sigma, np.nan, []
    order = sorted(range(m), key=lambda i: (-absd[i], i))
    k_f = 0
    for k in range(1, m + 1):
        p = q * k / (2 * m)
        z = stats.norm.isf(p) if quantile == "normal" else stats.t.isf(p, m - 1)
        if absd[order[k - 1]] >= sigma * z:
            k_f = k  # the LARGEST such k (step-up): keep going
            thr = sigma * z
    if k_f == 0:
        return "ok", sigma, np.nan, []
    breaks = set()
    for i in order[:k_f]:
        window = sup[ks[i]]
        jumps = [abs(x[(b + 1) % n] - x[b]) for b in window[:-1]]
        b0 = window[int(np.argmax(jumps))]
        if b0 <= L - 2:  # between two real samples
            breaks.add(b0 + 1)
    return "ok", sigma, thr, sorted(breaks)


@pytest.mark.parametrize("n", [8, 16, 32, 64, 128])
def test_independent_alignment_inside_range(n):
    """My impulse-measured 'inside' set agrees with fdr.inside_range for every L in (n/2, n]."""
    sup = supports(n)
    for length in range(max(8, n // 2 + 1), n + 1):
        inside = [k for k in range(n // 2) if sup[k] == tuple(range(sup[k][0], sup[k][0] + 6))
                  and sup[k][-1] <= length - 1]  # fmt: skip
        k_lo, k_hi = fdr.inside_range(length, 6)
        assert inside == list(range(k_lo, int(k_hi))), length
        assert len(inside) == (length - 4) // 2  # m = floor((L-4)/2), as documented


def test_inside_coefficients_ignore_the_padding_and_the_wrap():
    """Inside details are the same whatever the padding holds, and shift with the sequence."""
    rng = np.random.default_rng(0)
    for length in (8, 9, 13, 16, 22, 31, 32, 33, 100):
        n = 1 << int(np.ceil(np.log2(length)))
        k_lo, k_hi = fdr.inside_range(length, 6)
        seq = rng.normal(size=length)
        ref = pywt.dwt(np.r_[seq, np.repeat(seq[-1], n - length)], "coif1", "periodization")[1]
        # the same samples at an even offset inside a longer, garbage-filled array
        big = rng.normal(size=4 * n) * 100
        big[2 : 2 + length] = seq
        d = pywt.dwt(big, "coif1", mode="periodization")[1]
        np.testing.assert_allclose(d[k_lo + 1 : k_hi + 1], ref[k_lo:k_hi], rtol=0, atol=1e-12)
        # and the range is maximal: the next coefficient on each side does feel the garbage
        for k in (k_lo - 1, int(k_hi)):
            if 0 <= k < n // 2:
                assert abs(d[k + 1] - ref[k]) > 1e-6


SEQ = st.integers(0, 12).flatmap(
    lambda kind: st.tuples(
        st.just(kind),
        st.sampled_from([0, 3, 7, 8, 9, 12, 15, 16, 17, 22, 31, 32, 33, 63, 64, 65, 130]),
        st.integers(0, 2**31 - 1),
    )
)


def make_seq(kind, length, seed):
    rng = np.random.default_rng(seed)
    x = 1e-2 + 1e-4 * rng.normal(size=length)
    if length == 0:
        return x
    if kind == 1:
        x[rng.integers(0, length) :] += rng.uniform(-1e-2, 1e-2)
    elif kind == 2:
        x = np.round(x * 1e4) / 1e4  # many ties in |d| and in the jumps
    elif kind == 3:
        x = np.full(length, 0.02)
    elif kind == 4:
        x = np.zeros(length)
        x[rng.integers(0, length)] = 1.0
    elif kind == 5:
        x = x.astype(np.float32).astype(float)  # float32 quantisation
    elif kind == 6:
        x = np.sign(rng.normal(size=length))
    elif kind == 7:
        x = x * 2.0 ** rng.integers(-300, 300)
    elif kind == 8:
        for b in rng.integers(0, length, 3):
            x[b:] += rng.normal() * 1e-2
    elif kind == 9:
        x[-1] += 1.0  # a jump onto the last value, which the padding repeats
    return x


OPTS = st.sampled_from(
    [
        {},
        {"sigma": "pooled"},
        {"fdr_quantile": "t"},
        {"coefficients": "all"},
        {"coefficients": "all", "sigma": "pooled", "fdr_quantile": "t"},
        {"q": 0.3},
        {"q": 0.9, "coefficients": "all"},
    ]
)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(SEQ, min_size=1, max_size=25), OPTS)
@pytest.mark.slow
def test_fast_reference_and_independent_detector_agree(specs, opts):
    seqs = [make_seq(*s) for s in specs]
    values, offsets = csr(seqs)
    fast = fdr.detect(values, offsets, **opts)
    ref = fdr.detect_reference(values, offsets, **opts)
    assert_identical(fast, ref)
    coeffs = opts.get("coefficients", "inside")
    pooled = None
    if opts.get("sigma") == "pooled":
        tested = [s for s in seqs if s.size >= 8]
        if not tested:
            return
        parts = []
        for s in tested:
            n = 1 << int(np.ceil(np.log2(s.size)))
            d = pywt.dwt(np.r_[s, np.repeat(s[-1], n - s.size)], "coif1", "periodization")[1]
            k_lo, k_hi = fdr.inside_range(s.size, 6) if coeffs == "inside" else (0, n // 2)
            parts.append(np.abs(d[k_lo:k_hi]))
        pooled = np.median(np.concatenate(parts)) / 0.6745
    for c, s in enumerate(seqs):
        status, sigma, thr, brk = my_detect_one(
            s, opts.get("q", 0.025), coeffs, opts.get("fdr_quantile", "normal"), pooled
        )
        assert fdr.STATUS_NAMES[fast.disc_status[c]] == status
        np.testing.assert_allclose(fast.disc_sigma[c], sigma, rtol=1e-12, equal_nan=True)
        np.testing.assert_allclose(fast.disc_threshold[c], thr, rtol=1e-12, equal_nan=True)
        assert list(fast.breaks_of(c)) == brk
        assert fast.disc_count[c] == len(brk)
        assert fast.disc_first[c] == (brk[0] if brk else 0)


@settings(max_examples=40, deadline=None)
@given(st.lists(SEQ, min_size=1, max_size=15), st.integers(-200, 200))
def test_exact_scale_invariance(specs, e):
    """Multiplying every sequence by 2**e changes nothing but sigma and the threshold."""
    seqs = [make_seq(*s) for s in specs]
    values, offsets = csr(seqs)
    values = values * 2.0**-300  # keep 2**e times them clear of overflow and subnormals
    a = fdr.detect(values, offsets)
    b = fdr.detect(values * 2.0**e, offsets)
    for name in ("disc_status", "disc_count", "disc_first", "breaks", "n_coeffs"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(a.disc_sigma * 2.0**e, b.disc_sigma)


# --------------------------------------------------------------------------------------
# FDR exactly as written: step-up (LARGEST k), t_k = sigma z(q k / 2m), Student-t m-1 dof


def synth_from_details(top, noise_n=28, seed=1):
    """A length-64 sequence (no padding) whose 30 inside details are ``top`` + noise, sigma 1."""
    noise = np.linspace(0.1, 1.2, noise_n)
    noise = noise * 0.6745 / ((noise[14] + noise[15]) / 2)  # median of the 30 = 0.6745
    vals = np.r_[top, noise]
    assert vals.size == 30
    rng = np.random.default_rng(seed)
    d = np.zeros(32)
    d[1 + rng.permutation(30)] = vals * rng.choice([-1.0, 1.0], 30)
    return pywt.idwt(np.full(32, 5.0), d, "coif1", mode="periodization")


def test_fdr_is_step_up_the_largest_k():
    # |d|_(1) = |d|_(2) = 3.25: below t_1 = z(q/2m) = 3.34 but above t_2 = 3.14, so the
    # LARGEST k with |d|_(k) >= t_k is 2 (a step-down rule would stop at k = 1 with none)
    x = synth_from_details([3.25, 3.25])
    res = fdr.detect(x, np.array([0, 64]))
    assert res.n_coeffs[0] == 30
    np.testing.assert_allclose(res.disc_sigma[0], 1.0, rtol=1e-12)
    np.testing.assert_allclose(res.disc_threshold[0], stats.norm.isf(0.025 * 2 / 60), rtol=1e-12)
    assert res.disc_count[0] >= 1
    # below t_2 as well: nothing
    res = fdr.detect(synth_from_details([3.1, 3.1]), np.array([0, 64]))
    assert res.disc_count[0] == 0 and np.isnan(res.disc_threshold[0])


def test_fdr_student_t_uses_m_minus_1_dof():
    x = synth_from_details([8.0, 3.0])
    res = fdr.detect(x, np.array([0, 64]), fdr_quantile="t")
    t1 = stats.t.isf(0.025 / 60, 29)
    assert 3.0 < stats.t.isf(0.025 * 2 / 60, 29)  # the second is not significant
    np.testing.assert_allclose(res.disc_threshold[0], t1, rtol=1e-12)


def test_length_8_and_9_can_never_be_flagged_with_per_particle_sigma():
    """m = 2 inside details: sigma = mean|d| / 0.6745, so |d|_(1) / sigma <= 1.349 < z(q/4).

    Not a deviation from METHOD.md, but a consequence users should know: with the default
    options every L = 8, 9 sequence is 'ok' and unflagged whatever it holds.
    """
    rng = np.random.default_rng(4)
    seqs = []
    for length in (8, 9):
        for b in range(1, length):
            x = rng.normal(0, 0.01, length)
            x[b:] += 100.0
            seqs.append(x)
    values, offsets = csr(seqs)
    res = fdr.detect(values, offsets)
    assert np.all(res.n_coeffs == 2) and np.all(res.disc_status == fdr.OK)
    assert res.disc_count.sum() == 0
    # the literal reading (4 details) or a pooled sigma can see them
    assert fdr.detect(values, offsets, coefficients="all").disc_count.sum() > 0


def test_power_of_two_length_is_not_padded_and_l8_edge():
    rng = np.random.default_rng(5)
    for length in (8, 16, 32):
        x = rng.normal(size=length)
        res = fdr.detect(x, np.array([0, length]), coefficients="all")
        assert res.n_coeffs[0] == length // 2  # n = L: all n/2 details, no padding
        res = fdr.detect(x, np.array([0, length]))
        assert res.n_coeffs[0] == (length - 4) // 2
    res = fdr.detect(np.arange(7.0), np.array([0, 7]))
    assert fdr.STATUS_NAMES[res.disc_status[0]] == "too_short"


# --------------------------------------------------------------------------------------
# Neighbours


COORD = st.integers(0, 40).map(lambda i: i * 0.025)  # a lattice: exact ties, r == support


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(COORD, COORD, COORD), min_size=1, max_size=60),
    st.sampled_from([2, 3]),
    st.sampled_from([0.05, 0.075, 0.1, np.hypot(0.05, 0.025), 0.2, 0.45]),
    st.sampled_from([(), ((1.025, 0, 0),), ((1.025, 0, 0), (0, 1.025, 0), (0, 0, -1.025))]),
    st.integers(0, 2**31 - 1),
)
def test_neighbours_fast_equals_reference_lattice(pts, dim, support, periodic, seed):
    pos = np.array(pts, dtype=float)  # duplicates (r = 0) included
    if dim == 2:
        pos[:, 1] = 0.3
        periodic = tuple(v for v in periodic if v[1] == 0)
    rng = np.random.default_rng(seed)
    n = pos.shape[0]
    idp = rng.permutation(5 * n)[:n]
    centres = np.nonzero(rng.random(n) < 0.7)[0]
    fast = find_neighbours(pos, support, centres, dim=dim, periodic=periodic, idp=idp)
    ref = reference_neighbours(pos, support, centres, dim=dim, periodic=periodic, idp=idp)
    for name in ("offsets", "indices", "distances", "centres"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=name)
    assert np.all(fast.distances <= support)


def test_duplicate_positions_are_neighbours_ordered_by_idp():
    pos = np.zeros((4, 3))
    pos[3, 0] = 0.05
    idp = np.array([7, 3, 5, 1])
    nb = find_neighbours(pos, 0.1, dim=3, idp=idp)
    j, d = nb.of(0)
    np.testing.assert_array_equal(idp[j], [3, 5, 1])  # r = 0 first (by Idp), then 0.05
    np.testing.assert_array_equal(d, [0.0, 0.0, 0.05])


def test_period_between_2h_and_4h_in_3d_counts_each_particle_once():
    rng = np.random.default_rng(8)
    pos = rng.uniform(0, 0.15, (80, 3))
    periodic = ((0.15, 0, 0), (0, 0, 0.15))
    fast = find_neighbours(pos, 0.1, dim=3, periodic=periodic)
    ref = reference_neighbours(pos, 0.1, dim=3, periodic=periodic)
    np.testing.assert_array_equal(fast.indices, ref.indices)
    np.testing.assert_array_equal(fast.distances, ref.distances)
    key = fast.rows() * 1000 + fast.indices
    assert np.unique(key).size == key.size


def test_periodic_pair_at_exactly_support_is_kept():
    # r_ij == support exactly (in float64, through the image); METHOD.md: r_ij <= 2h inclusive
    sup, period = 0.07055103220053213, 2.851930605204402
    b, a = 0.05179054885361154, 2.8331701218574814
    pos = np.array([[b, 0, 0.5], [a, 0, 0.5]])
    ref = reference_neighbours(pos, sup, dim=2, periodic=((period, 0, 0),))
    np.testing.assert_array_equal(ref.counts, [1, 1])  # the reference sees the pair
    assert ref.distances[0] <= sup
    fast = find_neighbours(pos, sup, dim=2, periodic=((period, 0, 0),))
    np.testing.assert_array_equal(fast.counts, [1, 1])  # fast: [0, 1], asymmetric


def test_sequences_float32_inputs_in_float64():
    pos = np.array([[0.0, 0, 0], [0.01, 0, 0], [0.02, 0, 0]])
    nb = find_neighbours(pos, 0.05, centres=[0], dim=2)
    m = np.array([0.4, 0.4, 0.3], np.float32)
    p = np.array([3e8, 3.1e8, 2.9e8], np.float32)  # very large pressures
    rho = np.array([1000.1, 1002.3, 999.7], np.float32)
    s = sequences(nb, m, p, rho)
    m, p, rho = m.astype(float), p.astype(float), rho.astype(float)
    expect = [m[j] * (p[j] + p[0]) / (rho[j] * rho[0]) for j in (1, 2)]
    np.testing.assert_array_equal(s, expect)
    assert s.dtype == np.float64


# --------------------------------------------------------------------------------------
# The stages on a frame: boundary particles as neighbours, per-particle arrays aligned


def test_stages_on_a_mixed_frame():
    rng = np.random.default_rng(9)
    dp, h = 0.01, 0.01 * 1.414
    x, z = np.meshgrid(np.arange(30) * dp, np.arange(12) * dp, indexing="ij")
    pos = np.zeros((x.size, 3))
    pos[:, 0], pos[:, 2] = x.ravel(), z.ravel()
    pos[:, [0, 2]] += rng.uniform(-0.1, 0.1, (x.size, 2)) * dp
    n = x.size
    wall = pos[:, 2] < 2.5 * dp  # the bottom rows are fixed boundary
    order = np.argsort(~wall, kind="stable")  # boundary first, as Idp ranges have it
    pos = pos[order]
    ptype = np.where(wall[order], 0, 3).astype(np.uint8)
    rho = 1000 + rng.normal(0, 0.5, n)
    press = 1000 * 9.81 * (0.12 - pos[:, 2]) + rng.normal(0, 1, n)
    mass = np.full(n, 0.1)
    frame = Frame(
        idp=np.arange(n, dtype=np.uint32), pos=pos, vel=np.zeros((n, 3)), rho=rho,
        press=press, mass=mass, ptype=ptype, mk=None, time=0.0, part=0, source=None,
    )  # fmt: skip
    const = CaseConstants(
        case_name="t", h=h, dp=dp, b=1e5, gamma=7.0, rho0=1000.0, massfluid=0.1,
        massbound=0.1, data2d=True, casenfixed=int(wall.sum()), casenfluid=int((~wall).sum()),
    )  # fmt: skip
    paper = Settings().update({"discontinuities": {"method": "paper"}})  # compared with fdr
    ctx = run_stages(PartContext(frame, const, paper), plan(["discontinuities"]))
    neigh = ctx.results["neighbours"]
    fluid = np.flatnonzero(ptype == 3)
    np.testing.assert_array_equal(neigh.centres, fluid)
    ref = reference_neighbours(pos, 2 * h, fluid, dim=2, idp=frame.idp)
    np.testing.assert_array_equal(neigh.indices, ref.indices)
    # boundary particles take part as neighbours of the fluid near the wall
    assert np.any(ptype[neigh.indices] == 0)
    res = fdr.detect_reference(sequences(ref, mass, press, rho), ref.offsets)
    arr = ctx.arrays
    for name in ("seq_len", "disc_count", "disc_first", "disc_status"):
        np.testing.assert_array_equal(arr[name][fluid], getattr(res, name), err_msg=name)
        assert np.all(arr[name][ptype != 3] == -1), name
    np.testing.assert_array_equal(arr["disc_sigma"][fluid], res.disc_sigma)
    assert np.isnan(arr["disc_sigma"][ptype != 3]).all()


def test_one_very_long_sequence_needs_memory_in_proportion():
    """The FDR table is one row per distinct m, not (n/2)^2: L = 17,000 stays small and fast."""
    import tracemalloc

    rng = np.random.default_rng(5)
    x = rng.normal(size=17_000)
    x[9_000:] += 40.0
    tracemalloc.start()
    res = fdr.detect(x, np.array([0, x.size]))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 100e6, peak
    assert 9_000 in res.breaks_of(0)
