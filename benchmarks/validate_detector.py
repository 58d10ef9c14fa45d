"""Validation harness of the discontinuity detectors against METHOD.md 3.0 (issue 22).

For every part of a run, for ``method = "step"`` (the default, the Huber-clipped CUSUM with
``huber = 6``; the quadratic fit; floor factors 0 and 1 instead of 0.01; the plain CUSUM of
the residuals, ``huber = 0``) and ``"paper"``:

1. **order null**: each sequence's (s_ij, r_ij, fluid) entries permuted at random along the
   ranks (a random key per entry, sorted within rows), the full detector run on that; the
   flag rate per region (wall / surface / interior, METHOD.md 3.0) with its 95% binomial
   (Clopper-Pearson) interval;
2. **real**: the flag rate per region of the sequences as they are (part 0: at rest);
3. **power**: real interior sequences (up to ``--inject`` of them), a step of ``m`` residual
   scales added beyond rank ``k`` (``k`` uniform in 3 .. L - 3; the scale ``1.4826 MAD`` of
   the residuals of a least-squares fit ``s ~ a + b.r`` over the fluid neighbours), ``m`` in
   1, 2, 3, 5, 8, 10, 20: recall = flagged with the first break within 2 ranks of ``k``;
   also the rate flagged anywhere;
4. the detector's time on the part (median of 3, with the paper's in the same run).

Writes ``OUT/validate_<run>.csv`` (one row per part, method, measure, region) and PNGs
(``OUT/validate_<run>_recall.png``, ``..._where.png``: where the flags sit).
Usage: ``python -m benchmarks validate_detector RUN [--parts 0,10] [--out docs/img]``
(RUN a folder or a name under ``$DSPH_DATA``).
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path

import numpy as np

from dsph_post.batch import process_part
from dsph_post.detector import step
from dsph_post.frame import FLUID
from dsph_post.io.discover import discover
from dsph_post.settings import Settings
from dsph_post.stages import plan
from dsph_post.stages.discontinuities import near_boundary, surface_mask
from dsph_post.wavelets import fdr

ROOT = Path(__file__).resolve().parents[1]
STEPS = (1, 2, 3, 5, 8, 10, 20)
REGIONS = ("wall", "surface", "interior")
Q = 0.025
SEED = 22
#: The detectors compared: label -> (method, options).
METHODS = {
    "step": ("step", {"fit": "linear"}),
    "step-quadratic": ("step", {"fit": "quadratic"}),
    "step-nofloor": ("step", {"fit": "linear", "floor_factor": 0.0}),
    "step-floor1": ("step", {"fit": "linear", "floor_factor": 1.0}),
    "step-nohuber": ("step", {"fit": "linear", "huber": 0.0}),
    "paper": ("paper", {}),
}


def data_dir() -> Path:
    return Path(os.environ.get("DSPH_DATA", ROOT.parent / "shared" / "dualsphysics"))


def clopper_pearson(k: int, n: int, conf: float = 0.95) -> tuple[float, float]:
    """Exact binomial interval of ``k`` successes in ``n``."""
    from scipy.stats import beta

    if n == 0:
        return float("nan"), float("nan")
    a = (1 - conf) / 2
    lo = beta.ppf(a, k, n - k + 1) if k > 0 else 0.0
    hi = beta.ppf(1 - a, k + 1, n - k) if k < n else 1.0
    return float(lo), float(hi)


def run_method(label, values, offsets, disp, fluid, floor):
    """Flags (disc_count >= 1) and disc_first of one detector."""
    method, opts = METHODS[label]
    if method == "paper":
        res = fdr.detect(values, offsets)
    else:
        opts = dict(opts)
        factor = opts.pop("floor_factor", step.FLOOR_FACTOR)
        res = step.detect(values, offsets, disp, fluid, **{"floor": factor * floor, **opts})
    return res.disc_count >= 1, res.disc_first


def permute_rows(offsets, rng):
    """An order of the entries that permutes each row at random (vectorised)."""
    rows = np.repeat(np.arange(offsets.size - 1), np.diff(offsets))
    key = rng.random(rows.size)
    return np.lexsort((key, rows))


def residual_scale(values, offsets, disp, fluid, rows):
    """1.4826 MAD of the residuals of s ~ a + b.r over the fluid neighbours, per row."""
    out = np.full(rows.size, np.nan)
    lengths = np.diff(offsets)[rows]
    for L in np.unique(lengths):  # a loop over lengths, not particles
        sel = rows[lengths == L]
        idx = offsets[sel][:, None] + np.arange(L)[None, :]
        s = values[idx]
        w = fluid[idx].astype(float)
        x = np.concatenate([np.ones((sel.size, L, 1)), disp[idx]], axis=2)
        xw = x * w[..., None]
        a = np.einsum("nli,nlj->nij", xw, x)
        b = np.einsum("nli,nl->ni", xw, s)
        coef = np.einsum("nij,nj->ni", np.linalg.pinv(a), b)  # pinv: y is constant in 2D
        e = s - np.einsum("nli,ni->nl", x, coef)
        med = np.median(e, axis=1, keepdims=True)
        out[lengths == L] = 1.4826 * np.median(np.abs(e - med), axis=1)
    return out


def inject(values, offsets, rows, m, scale, rng):
    """Copy of values with ``m x scale`` added beyond rank k in each of ``rows``; k."""
    lengths = np.diff(offsets)[rows]
    k = rng.integers(3, lengths - 2)  # 3 .. L-3 inclusive
    out = values.copy()
    idx = np.repeat(offsets[rows] + k, lengths - k) + (
        np.arange((lengths - k).sum())
        - np.repeat(np.cumsum(lengths - k) - (lengths - k), lengths - k)
    )
    out[idx] += np.repeat(m * scale, lengths - k)
    return out, k


def sub_csr(values, offsets, disp, fluid, rows):
    """The rows ``rows`` as their own CSR block."""
    lengths = np.diff(offsets)[rows]
    new_off = np.concatenate([[0], np.cumsum(lengths)])
    idx = np.repeat(offsets[rows], lengths) + (
        np.arange(new_off[-1]) - np.repeat(new_off[:-1], lengths)
    )
    return values[idx], new_off, disp[idx], fluid[idx]


def validate_part(run, entry, n_inject, rng, timing=True):
    logging.disable(logging.WARNING)
    ctx = process_part(run, entry, Settings(), plan(["sequences"]))
    logging.disable(logging.NOTSET)
    nb = ctx.results["neighbours"]
    values = ctx.results["sequences"]
    offsets = nb.offsets
    disp = nb.displacements
    fluid = ctx.frame.ptype[nb.indices] == FLUID
    lengths = np.diff(offsets)
    wall = near_boundary(nb, ctx.frame.ptype)
    surface = surface_mask(lengths, wall)
    interior = ~wall & ~surface
    regions = {"wall": wall, "surface": surface, "interior": interior}
    floor = step.physical_floor(ctx.constants)
    base = dict(
        part=entry.number,
        time=round(float(ctx.frame.time), 4),
        n=int(lengths.size),
        L_median=float(np.median(lengths)),
    )
    rows_out = []
    where = {}
    # the order null: one permutation, the same for every method
    perm = permute_rows(offsets, rng)
    nvals, ndisp, nfluid = values[perm], disp[perm], fluid[perm]
    # power: interior rows with L >= 8
    cand = np.flatnonzero(interior & (lengths >= 8))
    pick = np.sort(rng.choice(cand, size=min(n_inject, cand.size), replace=False))
    sv, so, sd, sf = sub_csr(values, offsets, disp, fluid, pick)
    scale = residual_scale(sv, so, sd, sf, np.arange(pick.size))
    injected = []
    for m in STEPS:
        vals, k = inject(sv, so, np.arange(pick.size), m, scale, rng)
        injected.append((m, vals, k))
    for label in METHODS:
        times = []
        for _ in range(3 if timing else 1):
            t0 = time.perf_counter()
            flag, first = run_method(label, values, offsets, disp, fluid, floor)
            times.append(time.perf_counter() - t0)
        where[label] = flag
        nflag, _ = run_method(label, nvals, offsets, ndisp, nfluid, floor)
        for measure, fl in (("real", flag), ("order_null", nflag)):
            for region, mask in regions.items():
                n = int(mask.sum())
                k = int(fl[mask].sum())
                lo, hi = clopper_pearson(k, n)
                rows_out.append(
                    dict(
                        base,
                        method=label,
                        measure=measure,
                        region=region,
                        n_region=n,
                        flagged=k,
                        rate=k / n if n else np.nan,
                        ci_lo=lo,
                        ci_hi=hi,
                    )
                )
            k = int(fl.sum())
            rows_out.append(
                dict(
                    base,
                    method=label,
                    measure=measure,
                    region="all",
                    n_region=int(fl.size),
                    flagged=k,
                    rate=k / fl.size,
                    ci_lo=np.nan,
                    ci_hi=np.nan,
                    seconds=float(np.median(times)) if measure == "real" else np.nan,
                )
            )
        for m, vals, k in injected:
            fl, first = run_method(label, vals, so, sd, sf, floor)
            hit = fl & (np.abs(first - k) <= 2)
            rows_out.append(
                dict(
                    base,
                    method=label,
                    measure=f"inject{m}",
                    region="interior",
                    n_region=int(pick.size),
                    flagged=int(fl.sum()),
                    rate=float(fl.mean()),
                    recall=float(hit.mean()),
                    ci_lo=clopper_pearson(int(hit.sum()), pick.size)[0],
                    ci_hi=clopper_pearson(int(hit.sum()), pick.size)[1],
                )
            )
    scale_pa = np.median(scale) * ctx.constants.rho0**2 / ctx.constants.massfluid
    for r in rows_out:
        r["residual_scale_pa"] = float(scale_pa)
    pos = ctx.frame.pos[nb.centres]
    return rows_out, dict(
        pos=pos,
        where=where,
        time=float(ctx.frame.time),
        part=entry.number,
        dim=2 if ctx.constants.data2d else 3,
    )


def plot(name, frames, table, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    df = pd.DataFrame(table)
    inj = df[df.measure.str.startswith("inject")].copy()
    inj["m"] = inj.measure.str[6:].astype(int)
    fig, ax = plt.subplots(figsize=(6, 4))
    for label in METHODS:
        g = inj[inj.method == label].groupby("m").recall.median()
        ax.plot(g.index, g.values, marker="o", label=label)
    ax.set_xscale("log")
    ax.set_xlabel("injected step [residual scales]")
    ax.set_ylabel("recall (first break within 2 ranks), median over parts")
    ax.set_title(name)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / f"validate_{name}_recall.png", dpi=110)
    plt.close(fig)
    show = [frames[0], *frames[-2:]] if len(frames) > 3 else frames  # at rest, the last two
    fig, axes = plt.subplots(
        len(METHODS), len(show), figsize=(4 * len(show), 3 * len(METHODS)), squeeze=False
    )
    for j, f in enumerate(show):
        pos = f["pos"]
        for i, label in enumerate(METHODS):
            ax = axes[i, j]
            fl = f["where"][label]
            ax.scatter(pos[~fl, 0], pos[~fl, 2], s=0.3, c="0.8", rasterized=True)
            ax.scatter(pos[fl, 0], pos[fl, 2], s=1.5, c="C3", rasterized=True)
            ax.set_title(f"{label}, t = {f['time']:.2f} s: {100 * fl.mean():.1f}%", fontsize=9)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=7)
    fig.suptitle(
        f"{name}: flagged particles (red), x-z" + (" (all y)" if show[0]["dim"] == 3 else "")
    )
    fig.tight_layout()
    fig.savefig(out / f"validate_{name}_where.png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    import pandas as pd

    ap = argparse.ArgumentParser(prog="python -m benchmarks validate_detector")
    ap.add_argument("run", help="run folder, or its name under $DSPH_DATA")
    ap.add_argument("--parts", default=None, help="parts (default: all)")
    ap.add_argument("--inject", type=int, default=3000, help="interior rows per part for power")
    ap.add_argument("--out", default=str(ROOT / "docs" / "img"), help="folder of the CSV/PNGs")
    ap.add_argument("--no-timing", action="store_true", help="time each detector once")
    args = ap.parse_args(argv)
    path = Path(args.run)
    if not path.exists():
        path = data_dir() / args.run
    run = discover(path)
    entries = run.select(args.parts) if args.parts else run.select(None)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(SEED)
    table, frames = [], []
    name = path.name
    for entry in entries:
        rows, frame = validate_part(run, entry, args.inject, rng, timing=not args.no_timing)
        table.extend(rows)
        frames.append(frame)
        print(f"part {entry.number} t={frame['time']:.3f}: done", flush=True)
    df = pd.DataFrame(table)
    df.insert(0, "run", name)
    df.to_csv(out / f"validate_{name}.csv", index=False)
    plot(name, frames, table, out)
    summarise(df)


def markdown(df, index=True) -> str:
    """A DataFrame as a Markdown table (no tabulate dependency)."""
    d = df.reset_index() if index else df
    cols = [str(c) for c in d.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in d.itertuples(index=False):
        cells = [f"{v:.4g}" if isinstance(v, float) else str(v) for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summarise(df) -> None:
    """The tables of docs/detector.md (Markdown) from the CSV's rows."""
    for measure in ("order_null", "real"):
        sub = df[(df.measure == measure) & (df.region != "all")]
        piv = sub.pivot_table(index="method", columns="region", values="rate", aggfunc="max")
        print(f"\n{measure}: flag rate per region, max over parts (%)")
        print(markdown((100 * piv[list(REGIONS)]).round(2)))
    first = df.part.min()
    part0 = df[(df.part == first) & (df.measure == "real") & (df.region == "interior")]
    print(f"\npart {first}: interior rate (%)")
    print(
        markdown(
            part0[["method", "n_region", "flagged"]].assign(rate=100 * part0.rate.values),
            index=False,
        )
    )
    inj = df[df.measure.str.startswith("inject")]
    piv = inj.pivot_table(index="method", columns="measure", values="recall", aggfunc="median")
    print("\nrecall within 2 ranks, median over parts")
    print(markdown(piv[[f"inject{m}" for m in STEPS]].round(3)))
    tm = df[(df.measure == "real") & (df.region == "all")]
    print("\ndetector seconds, median over parts")
    print(markdown(tm.pivot_table(index="method", values="seconds", aggfunc="median")))


if __name__ == "__main__":
    main()
