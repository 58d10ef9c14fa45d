"""Calibration study of the discontinuity detector (docs/detector.md, issue 15).

1. Synthetic sweep: the false-alarm rate on sequences without a discontinuity and the recall
   of 12- and 16-sigma steps, against the sequence length L (8 to 256), the noise of the
   inside detail coefficients (Gaussian, Student-t with 3, 5 and 10 degrees of freedom, and
   noise resampled from the inside coefficients of real frames) and the options (sigma per
   particle or pooled; FDR quantile normal, Student-t or calibrated).
2. The real runs: flag rates per region (near a wall or body, free surface, interior) and
   per neighbour-count band, the tail of |d| / sigma against the Gaussian, whether breaks
   line up with the walls, for the 3D dam break and the 2D runs side by side.

Writes ``docs/img/detector_*.png`` and prints the Markdown tables of docs/detector.md.
Usage: ``python -m benchmarks.calibrate_detector [--quick]`` (``$DSPH_DATA``, default
``../shared/dualsphysics``); about 3 minutes on 2 cores (``--quick``: fewer trials).
"""

from __future__ import annotations

import logging
import os
import sys
import time
from pathlib import Path

import numpy as np
import pywt

from dsph_post.batch import process_part
from dsph_post.frame import FLUID
from dsph_post.io.discover import discover
from dsph_post.settings import Settings
from dsph_post.stages import plan
from dsph_post.stages.discontinuities import BANDS, near_boundary, region_band_stats
from dsph_post.wavelets import fdr

ROOT = Path(__file__).resolve().parents[1]
IMG = ROOT / "docs" / "img"
Q = 0.025
LENGTHS = (8, 12, 16, 20, 24, 32, 48, 64, 96, 128, 192, 256)
NOISES = ("gauss", "t3", "t5", "t10", "real2d", "real3d")
STEPS = (12.0, 16.0)
#: Options compared: (label, keyword arguments of fdr.detect).
OPTIONS = {
    "particle/normal": {},
    "particle/t": {"fdr_quantile": "t"},
    "particle/calibrated": {"fdr_quantile": "calibrated"},
    "pooled/normal": {"sigma": "pooled"},
    "pooled/calibrated": {"sigma": "pooled", "fdr_quantile": "calibrated"},
}
#: Real runs and parts: (label, folder, parts).
RUNS = (
    ("3D dam break", "v5.4-CaseDambreak3D_dp0.02_out", "0,10,20,30"),
    ("2D OpenFtMove", "v5.0-CaseOpenFtMove_out", "0,5,10,15,20"),
    ("2D sloshing", "v5.4-CaseSloshingMotion_dp0.004_out", "0,50,100"),
)
#: Frames whose interior coefficients are the resampled "real" noises (developed flow).
NOISE_FRAMES = {"real3d": (0, 20), "real2d": (1, 10)}  # (index into RUNS, part)
#: A fluid particle is on the free surface when L < SURFACE_FRACTION x the frame's median L.
SURFACE_FRACTION = 0.75


def data_dir() -> Path:
    return Path(os.environ.get("DSPH_DATA", ROOT.parent / "shared" / "dualsphysics"))


def inside_details(values: np.ndarray, offsets: np.ndarray):
    """Inside coif1 details of every sequence with L >= 8: (row, k / m, d / sigma_particle).

    Vectorised per padded length as in :func:`dsph_post.wavelets.fdr.detect`.
    """
    lengths = np.diff(offsets)
    rows_out, pos_out, z_out = [], [], []
    ok = np.flatnonzero(lengths >= fdr.MIN_LENGTH)
    npad = 1 << np.ceil(np.log2(np.maximum(lengths[ok], 1))).astype(np.int64)
    for n in np.unique(npad):
        rows = ok[npad == n]
        length = lengths[rows]
        col = np.minimum(np.arange(n)[None, :], length[:, None] - 1)
        _, d = pywt.dwt(values[offsets[rows][:, None] + col], fdr.WAVELET, "periodization")
        k_lo, k_hi = fdr.inside_range(length, 6)
        k = np.arange(n // 2)[None, :]
        use = (k >= k_lo) & (k < k_hi[:, None])
        m = use.sum(axis=1)
        sig = np.nanmedian(np.where(use, np.abs(d), np.nan), axis=1) / fdr.MAD_NORMAL
        good = sig > 0
        use &= good[:, None]
        r, c = np.nonzero(use)
        rows_out.append(rows[r])
        pos_out.append((c - k_lo) / np.maximum(m[r] - 1, 1))
        z_out.append(d[r, c] / sig[r])
    return np.concatenate(rows_out), np.concatenate(pos_out), np.concatenate(z_out)


def load_frames():
    """Every real frame of RUNS: sequences, regions, coefficients (read once)."""
    logging.disable(logging.WARNING)
    frames = []
    for ri, (label, folder, parts) in enumerate(RUNS):
        run = discover(data_dir() / folder)
        for entry in run.select(parts):
            ctx = process_part(run, entry, Settings(), plan(["sequences"]))
            neigh = ctx.results["neighbours"]
            lengths = np.diff(neigh.offsets)
            wall = near_boundary(neigh, ctx.frame.ptype)
            surface = ~wall & (lengths < SURFACE_FRACTION * np.median(lengths))
            rows, pos, z = inside_details(ctx.results["sequences"], neigh.offsets)
            frames.append(
                dict(
                    run=ri,
                    label=label,
                    part=entry.number,
                    time=ctx.frame.time,
                    values=ctx.results["sequences"],
                    neigh=neigh,
                    ptype=ctx.frame.ptype,
                    pos=ctx.frame.pos[neigh.centres],
                    lengths=lengths,
                    wall=wall,
                    surface=surface,
                    rows=rows,
                    kpos=pos,
                    z=z,
                )
            )
    logging.disable(logging.NOTSET)
    return frames


def noise_pool(frames, name):
    """Signed interior inside coefficients d / sigma of one real frame, MAD scaled to 1."""
    ri, part = NOISE_FRAMES[name]
    f = next(f for f in frames if f["run"] == ri and f["part"] == part)
    interior = ~f["wall"][f["rows"]] & ~f["surface"][f["rows"]]
    z = f["z"][interior]
    return z / (np.median(np.abs(z)) / fdr.MAD_NORMAL)


def draw_noise(name, shape, rng, pools):
    """iid detail coefficients with MAD sigma 1."""
    if name == "gauss":
        return rng.standard_normal(shape)
    if name.startswith("t"):
        dof = int(name[1:])
        scale = float(np.median(np.abs(rng.standard_t(dof, 200_000)))) / fdr.MAD_NORMAL
        return rng.standard_t(dof, shape) / scale
    return rng.choice(pools[name], size=shape)


def batch(length, n_seq, noise, rng, pools, share=0.0):
    """Cosine (amplitude 3, one cycle, random phase) + noise given in the detail domain
    (inverse one-level coif1 of iid details), a fraction ``share`` per step size with a
    step; returns values, offsets, true break (0: none), step of each sequence."""
    n = 1 << int(np.ceil(np.log2(length)))
    d = draw_noise(noise, (n_seq, n // 2), rng, pools)
    e = pywt.idwt(np.zeros_like(d), d, fdr.WAVELET, mode="periodization", axis=-1)
    t = np.arange(length)
    x = 3.0 * np.cos(2 * np.pi * t / length + rng.uniform(0, 2 * np.pi, (n_seq, 1)))
    x = x + e[:, :length]
    truth = np.zeros(n_seq, dtype=np.int64)
    step = np.zeros(n_seq)
    if share:
        kind = rng.random(n_seq)
        for i, size in enumerate(STEPS):
            pick = (kind >= i * share) & (kind < (i + 1) * share)
            truth[pick] = rng.integers(3, length - 2, pick.sum())  # past the blind spot
            step[pick] = size
        x += step[:, None] * (t[None, :] >= truth[:, None])
    return x.reshape(-1), np.arange(n_seq + 1, dtype=np.int64) * length, truth, step


def recall_of(res, truth, step, size):
    rows = np.flatnonzero(step == size)
    off, brk = res.break_offsets, res.breaks
    hit = np.zeros(rows.size, dtype=bool)
    counts = off[rows + 1] - off[rows]
    rep = np.repeat(np.arange(rows.size), counts)
    idx = np.concatenate([np.arange(off[r], off[r + 1]) for r in rows]) if rows.size else []
    if len(idx):
        near = np.abs(brk[idx] - truth[rows][rep]) <= 1
        hit[np.unique(rep[near])] = True
    return float(hit.mean()) if rows.size else float("nan")


def sweep(pools, n_null, n_step, seed=1):
    """False alarms and recall for every (L, noise, option)."""
    rng = np.random.default_rng(seed)
    out = {}
    for noise in NOISES:
        for length in LENGTHS:
            v0, o0, _, _ = batch(length, n_null, noise, rng, pools)
            v1, o1, tr, st = batch(length, n_step, noise, rng, pools, share=0.05)
            for label, opts in OPTIONS.items():
                fa = fdr.detect(v0, o0, q=Q, **opts).fraction_flagged()
                res = fdr.detect(v1, o1, q=Q, **opts)
                rec = [recall_of(res, tr, st, s) for s in STEPS]
                out[noise, length, label] = (fa, *rec)
    return out


def sweep_tables(out):
    lines = []
    for noise in NOISES:
        lines.append(f"\n**{noise}**: false alarms / recall at 12 sigma / recall at 16 sigma\n")
        lines.append("| L | " + " | ".join(OPTIONS) + " |")
        lines.append("|---:|" + "---|" * len(OPTIONS))
        for length in LENGTHS:
            cells = [
                "{:.3f} / {:.2f} / {:.2f}".format(*out[noise, length, label]) for label in OPTIONS
            ]
            lines.append(f"| {length} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_sweep(out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = dict(zip(NOISES, plt.cm.viridis(np.linspace(0, 0.9, len(NOISES))), strict=True))
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    for ax, sig in zip(axes, ("particle", "pooled"), strict=True):
        for noise in NOISES:
            for null, style in (("normal", "-"), ("calibrated", "--")):
                fa = [max(out[noise, L, f"{sig}/{null}"][0], 1e-4) for L in LENGTHS]
                lab = f"{noise} {null}" if sig == "particle" else None
                ax.plot(LENGTHS, fa, style, color=colours[noise], label=lab, lw=1.3)
        ax.axhline(Q, color="k", lw=0.8)
        ax.axhspan(Q / 2, 2 * Q, color="0.85", zorder=0)
        ax.set(xscale="log", yscale="log", xlabel="sequence length L", title=f"sigma {sig}")
        ax.set_xticks(LENGTHS[::2], [str(v) for v in LENGTHS[::2]])
    axes[0].set_ylabel("false-alarm rate (any flag)")
    axes[0].legend(fontsize=6, ncol=2)
    fig.suptitle(f"Null sequences, q = {Q}: normal null (solid) vs calibrated (dashed)", fontsize=9)
    fig.tight_layout()
    fig.savefig(IMG / "detector_false_alarms.png", dpi=80)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    for ax, (i, size) in zip(axes, enumerate(STEPS, start=1), strict=True):
        for noise in NOISES:
            for null, style in (("normal", "-"), ("calibrated", "--")):
                rec = [out[noise, L, f"particle/{null}"][i] for L in LENGTHS]
                lab = f"{noise} {null}" if i == 1 else None
                ax.plot(LENGTHS, rec, style, color=colours[noise], label=lab, lw=1.3)
        ax.set(xscale="log", xlabel="sequence length L", title=f"{size:.0f}-sigma step")
        ax.set_xticks(LENGTHS[::2], [str(v) for v in LENGTHS[::2]])
    axes[0].set_ylabel("recall (per-particle sigma)")
    axes[0].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(IMG / "detector_recall.png", dpi=80)
    plt.close(fig)


def real_runs(frames):
    """Flag rates per option, region and band; tails; breaks at wall transitions."""
    rows = []
    for f in frames:
        neigh, lengths = f["neigh"], f["lengths"]
        rec = dict(label=f["label"], part=f["part"], time=f["time"], n=lengths.size)
        rec["L"] = float(np.median(lengths))
        rec["wall_share"] = float(f["wall"].mean())
        for label, opts in OPTIONS.items():
            res = fdr.detect(f["values"], neigh.offsets, q=Q, **opts)
            fl = res.flagged
            rec[label] = 100 * fl.mean()
            st = region_band_stats(fl, lengths, f["wall"])
            surf = f["surface"]
            inter = ~f["wall"] & ~surf
            rec[label + ":wall"] = st["pct_disc_wall"]
            rec[label + ":surface"] = 100 * fl[surf].mean() if surf.any() else np.nan
            rec[label + ":interior"] = 100 * fl[inter].mean() if inter.any() else np.nan
            rec[label + ":bands"] = {b: st[f"pct_disc_{b}"] for b in BANDS if st[f"n_{b}"]}
            if res.null is not None:
                rec[label + ":dof"] = res.null.dof
            if label == "particle/normal":
                rec["flag_default"] = fl
                rec["at_wall"] = breaks_at_type_change(res, f)
            if label == "particle/calibrated":
                rec["flag_cal"] = fl
        zr = f["rows"]
        absz = np.abs(f["z"])
        inter = ~f["wall"][zr] & ~f["surface"][zr]
        for t in (3, 4, 6):
            rec[f"tail{t}:interior"] = float(np.mean(absz[inter] > t))
            rec[f"tail{t}:wall"] = float(np.mean(absz[f["wall"][zr]] > t))
        # where in the sequence the tail sits (interior): first and last third of the k's
        early, late = f["kpos"] < 1 / 3, f["kpos"] > 2 / 3
        rec["tail4:early"] = float(np.mean(absz[inter & early] > 4))
        rec["tail4:late"] = float(np.mean(absz[inter & late] > 4))
        rows.append(rec)
    return rows


def breaks_at_type_change(res, f):
    """Share of the breaks of wall particles that fall where the neighbour type changes
    (fluid <-> boundary between neighbours b and b + 1), against the share of such places."""
    neigh = f["neigh"]
    nonfluid = f["ptype"][neigh.indices] != FLUID
    change = np.zeros(nonfluid.size, dtype=bool)  # change[offset + b - 1]: between b, b+1
    change[:-1] = nonfluid[1:] != nonfluid[:-1]
    last = neigh.offsets[1:] - 1
    change[last[last >= 0]] = False
    wall_rows = np.flatnonzero(f["wall"] & res.flagged)
    if wall_rows.size == 0:
        return (np.nan, np.nan)
    counts = np.diff(res.break_offsets)
    rr = np.repeat(np.arange(res.n), counts)
    sel = f["wall"][rr]
    at = change[neigh.offsets[rr[sel]] + res.breaks[sel] - 1]
    in_wall = np.repeat(f["wall"], f["lengths"])
    base = change[in_wall].mean()
    return (float(at.mean()), float(base))


def real_tables(rows):
    lines = ["| run | part | t [s] | median L | near wall | " + " | ".join(OPTIONS) + " |"]
    lines.append("|---|---:|---:|---:|---:|" + "---:|" * len(OPTIONS))
    for r in rows:
        cells = [f"{r[k]:.1f}" for k in OPTIONS]
        lines.append(
            f"| {r['label']} | {r['part']} | {r['time']:.2f} | {r['L']:.0f} | "
            f"{100 * r['wall_share']:.0f}% | " + " | ".join(cells) + " |"
        )
    lines.append("\nPer region, percent flagged: default (particle/normal) -> calibrated\n")
    lines.append("| run | part | wall | free surface | interior | fitted nu | bands (default) |")
    lines.append("|---|---:|---:|---:|---:|---:|---|")
    for r in rows:
        reg = [
            f"{r['particle/normal:' + g]:.1f} -> {r['particle/calibrated:' + g]:.1f}"
            for g in ("wall", "surface", "interior")
        ]
        bands = ", ".join(f"{b} {v:.1f}" for b, v in r["particle/normal:bands"].items())
        dof = r.get("particle/calibrated:dof", np.nan)
        lines.append(
            f"| {r['label']} | {r['part']} | " + " | ".join(reg) + f" | {dof:.1f} | {bands} |"
        )
    lines.append("\nTail of |d| / sigma (per-particle sigma, inside coefficients); Gaussian: ")
    lines.append("P(>3) = 2.7e-3, P(>4) = 6.3e-5, P(>6) = 2.0e-9\n")
    lines.append(
        "| run | part | P(>3) int | P(>4) int | P(>6) int | P(>4) wall | "
        "P(>4) int, first third of k | last third | breaks of wall particles at a type "
        "change (chance) |"
    )
    lines.append("|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        at, base = r["at_wall"]
        lines.append(
            f"| {r['label']} | {r['part']} | {r['tail3:interior']:.1e} | "
            f"{r['tail4:interior']:.1e} | {r['tail6:interior']:.1e} | {r['tail4:wall']:.1e} | "
            f"{r['tail4:early']:.1e} | {r['tail4:late']:.1e} | {at:.2f} ({base:.2f}) |"
        )
    return "\n".join(lines)


def plot_real(frames, rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # survival of |d| / sigma, interior, one line per frame, against the Gaussian
    from scipy import stats

    fig, axes = plt.subplots(1, len(RUNS), figsize=(10, 3.2), sharey=True)
    grid = np.linspace(0, 12, 121)
    for ax, (ri, (label, _, _)) in zip(axes, enumerate(RUNS), strict=True):
        for f in (f for f in frames if f["run"] == ri):
            zr = f["rows"]
            inter = ~f["wall"][zr] & ~f["surface"][zr]
            a = np.sort(np.abs(f["z"][inter]))
            sf = 1 - np.searchsorted(a, grid, side="right") / a.size
            ax.plot(grid, np.where(sf > 0, sf, np.nan), lw=1.2, label=f"t = {f['time']:.2f} s")
        ax.plot(grid, 2 * stats.norm.sf(grid), "k--", lw=1, label="Gaussian")
        ax.set(yscale="log", ylim=(1e-6, 1), xlabel="|d| / sigma", title=label)
        ax.legend(fontsize=6)
    axes[0].set_ylabel("P(|d| / sigma > x), interior")
    fig.tight_layout()
    fig.savefig(IMG / "detector_tails.png", dpi=80)
    plt.close(fig)

    # where the flags are: 3D (x-z projection) and 2D, default and calibrated
    picks = [(0, 20), (1, 10), (2, 50)]
    fig, axes = plt.subplots(2, 3, figsize=(12, 3.6))
    for col, (ri, part) in enumerate(picks):
        i = next(i for i, f in enumerate(frames) if f["run"] == ri and f["part"] == part)
        f, r = frames[i], rows[i]
        for row, (key, name) in enumerate((("flag_default", "default"), ("flag_cal", "calib."))):
            ax = axes[row, col]
            fl = r[key]
            p = f["pos"]
            ax.scatter(p[~fl, 0], p[~fl, 2], s=0.3, c="0.75", lw=0)
            ax.scatter(p[fl & f["wall"], 0], p[fl & f["wall"], 2], s=1.2, c="tab:blue", lw=0)
            ax.scatter(p[fl & ~f["wall"], 0], p[fl & ~f["wall"], 2], s=1.2, c="tab:red", lw=0)
            ax.set_aspect("equal")
            ax.set_title(
                f"{f['label']} t = {f['time']:.2f} s, {name}: {100 * fl.mean():.1f}%", fontsize=8
            )
            ax.tick_params(labelsize=6)
    fig.text(0.01, 0.01, "blue: flagged near a wall/body, red: flagged elsewhere", fontsize=7)
    fig.tight_layout()
    fig.savefig(IMG / "detector_where.png", dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    IMG.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    frames = load_frames()
    print(f"read {len(frames)} real frames in {time.perf_counter() - start:.1f} s")
    pools = {name: noise_pool(frames, name) for name in NOISE_FRAMES}
    for name, pool in pools.items():
        tail = np.mean(np.abs(pool) > 4)
        print(f"{name} pool: {pool.size} coefficients, P(|d|/sigma > 4) = {tail:.2e}")
    t0 = time.perf_counter()
    rows = real_runs(frames)
    print(f"\n## Real runs ({time.perf_counter() - t0:.1f} s)\n")
    print(real_tables(rows))
    plot_real(frames, rows)
    t0 = time.perf_counter()
    out = sweep(pools, 600 if quick else 2000, 2000 if quick else 4000)
    print(f"\n## Synthetic sweep ({time.perf_counter() - t0:.1f} s)")
    print(sweep_tables(out))
    plot_sweep(out)
    print(f"\ntotal {time.perf_counter() - start:.1f} s; figures in {IMG}")


if __name__ == "__main__":
    main()
