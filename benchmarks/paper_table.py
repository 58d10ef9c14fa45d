"""The paper's four numbers on its own tank (docs/results.md, "Against the paper").

The paper (METHOD.md section 8) reports on its sloshing tank: 24-27% of the fluid with a
discontinuity, nearly constant in time; 4 to 7 iterations of the threshold; about 60% of the
fluid captured by the grid transform; a movement change of typically about 50% or less of the
step's movement, more in the lower tank. This script measures each on the real v5.4 tank at
dp 0.002 (bi4 parts 0-70, 0.1 s apart) and dp 0.004 (bi4 parts 0-100, 0.2 s apart; the
movement's dt is the 0.02 s to the next PartVTK part), and prints one table per tank with the
measurement that explains each difference from the paper, or "unexplained".

- Detector: ``[discontinuities] method = "paper"`` and ``"step"`` when the stage has the
  option (read from its options class), today's detector otherwise; with the paper's detector
  also its literal reading ``coefficients = "all"`` when that option exists.
- Transforms: ``scattered`` and ``grid`` with cells of dp, 1.3 dp and ``"auto"``
  (``[coherent] cell``), each at the tolerances 1e-3 (the default), 1e-2, 0.05, 0.1.
- Movement (``select = "coherent"``, the default): per region the medians of the relative
  change for the selected particles and for the control (unflagged, same region and
  sequence-length band, cut at the same relative rank: METHOD.md section 6), and the ratio,
  for the scattered transform and the grid with cells of 1.3 dp.

Every median over parts is over parts of one dt (the table names it). Part 0 (t = 0, at rest:
no vorticity, the threshold collapses) is left out of the coherent columns.

Usage: ``python -m benchmarks paper_table`` (or ``python -m benchmarks.paper_table [TANK]``,
TANK ``0.002`` or ``0.004``). About 2-4 minutes a tank and detector on a shared 2-core box.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from dsph_post.batch import process_part
from dsph_post.io.discover import discover
from dsph_post.settings import Settings
from dsph_post.stages import PartContext, plan, registry, run_stages
from dsph_post.stages.movement import dt_groups
from dsph_post.wavelets.threshold import coherent_vorticity

TANKS = {
    "0.002": "v5.4-CaseSloshingMotion_dp0.002_out",
    "0.004": "v5.4-CaseSloshingMotion_dp0.004_out",
}
#: (label, coherent_vorticity keywords) of the transforms compared.
TRANSFORMS = (
    ("scattered", {"transform": "scattered"}),
    ("grid, cells of dp", {"transform": "grid", "cell": 1.0}),
    ("grid, cells of 1.3 dp", {"transform": "grid", "cell": 1.3}),
    ("grid, cell auto", {"transform": "grid", "cell": "auto"}),
)
TOLS = (1e-3, 1e-2, 0.05, 0.1)
#: The transforms the movement is measured with (their coherent label selects).
MOVEMENT_CELLS = (
    ("scattered", {"transform": "scattered"}),
    ("grid 1.3 dp", {"transform": "grid", "cell": 1.3}),
)
PAPER = {
    "disc": "24-27%, nearly constant in time",
    "iterations": "4-7",
    "captured": "~60% at every step",
    "movement": "typically ~50% or less, over 100% in extreme cases; more in the lower tank",
}


def detector_variants() -> list[tuple[str, dict]]:
    """``(label, [discontinuities] options)``: "paper" and "step" when the stage has them."""
    fields = {f.name for f in dataclasses.fields(registry()["discontinuities"].options)}
    if "method" in fields:
        return [("paper", {"method": "paper"}), ("step", {"method": "step"})]
    return [("today's (coif1 + FDR)", {})]


def literal_options(base: dict) -> dict | None:
    """The paper's literal reading (``coefficients = "all"``) of detector ``base``, if any."""
    fields = {f.name for f in dataclasses.fields(registry()["discontinuities"].options)}
    if "coefficients" not in fields or base.get("method") == "step":
        return None
    return {**base, "coefficients": "all"}


def _settings(disc: dict, coherent: dict | None = None) -> Settings:
    values = {"input": {"source": "bi4"}, "discontinuities": dict(disc)}
    if coherent:
        values["coherent"] = dict(coherent)
    return Settings().update(values).validate()


def _again(ctx: PartContext, settings: Settings, names: list[str]) -> PartContext:
    """Re-run the stages ``names`` of ``ctx`` with ``settings`` (the others' results kept)."""
    keep = {k: v for k, v in ctx.results.items() if k not in names}
    again = PartContext(
        frame=ctx.frame,
        constants=ctx.constants,
        settings=settings,
        timeline=ctx.timeline,
        results=keep,
    )
    stages = registry()
    return run_stages(again, [stages[n] for n in names])


def _coherent_rows(ctx: PartContext) -> dict:
    """``{(transform label, tol): (iterations, pct coherent, captured, collapsed)}``."""
    centres = ctx.results["neighbours"].centres
    frame = ctx.frame
    pos = frame.pos[centres]
    vol = frame.mass[centres] / frame.rho[centres]
    vor = ctx.results["vorticity"]
    out = {}
    for label, kw in TRANSFORMS:
        for tol in TOLS:
            res = coherent_vorticity(
                pos, vol, vor, ctx.constants.dim, dp=ctx.constants.dp, tol=tol, **kw
            )
            captured = max(int(res.captured.sum()), 1)
            out[label, tol] = (
                res.iterations,
                100.0 * res.n_coherent / captured,
                res.captured_fraction,
                res.collapsed,
            )
    return out


def measure(tank: Path, disc: dict) -> list[dict]:
    """Per part of ``tank``: the detector's rates, the coherent rows, the movement stats."""
    run = discover(tank, source="bi4")
    settings = _settings(disc)
    stages = plan(["movement"])
    literal = literal_options(disc)
    series = len(run.series)
    parts = []
    for entry in run.parts:
        ctx = process_part(run, entry, settings, stages)
        row = {"part": entry.number, "time": ctx.frame.time, **ctx.stats}
        row["h_over_dp"] = ctx.constants.h / ctx.constants.dp
        row["coherent"] = _coherent_rows(ctx)
        if literal is not None:
            lit = _again(ctx, _settings(literal), ["discontinuities"])
            row["pct_disc_literal"] = lit.stats.get("pct_disc", math.nan)
        movement = {}
        for label, kw in MOVEMENT_CELLS:
            if label == "scattered":
                stats = ctx.stats
            else:
                stats = _again(ctx, _settings(disc, kw), ["coherent", "movement"]).stats
            movement[label] = {k: stats.get(k, math.nan) for k in _MOVEMENT_KEYS}
        if ctx.stats.get("movement_next_part", -1) != -1 and series > 1:
            # the same selection to the next part of the bi4 series (a longer dt)
            same = _settings(disc)
            same.movement.next_part = "same_series"
            stats = _again(ctx, same, ["movement"]).stats
            movement["scattered, next bi4 part"] = {
                k: stats.get(k, math.nan) for k in _MOVEMENT_KEYS
            }
        row["movement"] = movement
        parts.append(row)
    return parts


_MOVEMENT_KEYS = (
    "movement_dt",
    "n_selected",
    "n_control",
    *(
        f"{s}_{r}"
        for r in ("lower", "upper")
        for s in (
            "n_selected",
            "movement_rel_median",
            "control_rel_median",
            "movement_rel_ratio",
            "delta_median",
            "control_delta_median",
            "delta_ratio",
        )
    ),
)


def _span(values) -> str:
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    if v.size == 0:
        return "n/a"
    return f"{np.median(v):.3g} ({v.min():.3g}-{v.max():.3g})"


def _pct(values) -> str:
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    if v.size == 0:
        return "n/a"
    return f"{np.median(v):.1f}% ({v.min():.1f}-{v.max():.1f})"


def _trend(parts: list[dict], key: str) -> tuple[float, float]:
    """Mean of ``key`` over the first and the last third of the moving parts (t > 0)."""
    moving = [p[key] for p in parts if p["time"] > 0 and np.isfinite(p.get(key, np.nan))]
    if len(moving) < 3:
        return math.nan, math.nan
    k = max(len(moving) // 3, 1)
    return float(np.mean(moving[:k])), float(np.mean(moving[-k:]))


def _rows_disc(parts: list[dict], method: str) -> list[tuple]:
    rest = [p for p in parts if p["time"] == 0]
    rate = [p["pct_disc"] for p in parts if p["time"] > 0]
    lo, hi = _trend(parts, "pct_disc")
    rows = []
    ours = f"{_pct(rate)}; first / last third {lo:.1f}% / {hi:.1f}%"
    if rest:
        ours += f"; at rest {rest[0]['pct_disc']:.1f}%"
    constant = np.isfinite(lo) and abs(hi - lo) <= 0.25 * max(lo, hi, 1e-9)
    inside = bool(rate) and 24 <= np.median(rate) <= 27
    if inside and constant:
        why = "matches"
    else:
        why = (
            "unexplained: the rate is "
            + ("not in 24-27%" if not inside else "in range")
            + (", constant" if constant else ", not constant")
        )
    rows.append((f"% of fluid with a discontinuity ({method})", PAPER["disc"], ours, why))
    if "pct_disc_literal" in parts[0]:
        lit = [p["pct_disc_literal"] for p in parts if p["time"] > 0]
        llo, lhi = _trend(parts, "pct_disc_literal")
        ours = f"{_pct(lit)}; first / last third {llo:.1f}% / {lhi:.1f}%"
        if rest:
            ours += f"; at rest {rest[0]['pct_disc_literal']:.1f}%"
        med = float(np.median(lit))
        why = (
            "matches"
            if 24 <= med <= 27
            else (
                f'contradicts "the paper\'s 24-27% is the literal reading": {med / 25.5:.1f} x '
                f"the paper's midpoint, rising {llo:.1f}% -> {lhi:.1f}%"
                + (f", {rest[0]['pct_disc_literal']:.1f}% at rest" if rest else "")
            )
        )
        rows.append(
            (f'... literal reading coefficients = "all" ({method})', PAPER["disc"], ours, why)
        )
    return rows


def _rows_coherent(parts: list[dict]) -> list[tuple]:
    live = [p for p in parts if p["time"] > 0]
    rows = []
    for label, _ in TRANSFORMS:
        it = {tol: [p["coherent"][label, tol][0] for p in live] for tol in TOLS}
        coh = {tol: [p["coherent"][label, tol][1] for p in live] for tol in TOLS}
        coll = sum(p["coherent"][label, 1e-3][3] for p in live)
        ours = f"tol 1e-3: {_span(it[1e-3])}" + (f" ({coll} collapsed)" if coll else "")
        ours += "; " + ", ".join(f"tol {t:g}: {_span(it[t])}" for t in TOLS[1:])
        ours += "; coherent " + ", ".join(f"{np.median(coh[t]):.1f}%" for t in TOLS)
        ours += " at these tols"
        k = max(len(live) // 3, 1)
        first, last = (float(np.median(it[0.1][sl])) for sl in (slice(0, k), slice(-k, None)))
        ours += f"; at tol 0.1 the first / last third {first:.0f} / {last:.0f}"
        in_paper = [t for t in TOLS if 4 <= np.median(it[t]) <= 7]
        if 4 <= np.median(it[1e-3]) <= 7:
            why = "matches at the default tolerance"
        elif in_paper:
            why = (
                f"explained by the tolerance (the paper states none): tol {in_paper[0]:g} gives "
                f"a median of {np.median(it[in_paper[0]]):.0f}, inside 4-7, against "
                f"{np.median(it[1e-3]):.0f} at 1e-3; the coherent share moves "
                f"{np.median(coh[1e-3]):.1f}% -> {np.median(coh[in_paper[0]]):.1f}%"
            )
        else:
            why = "unexplained: no tolerance measured gives a median of 4-7"
        rows.append((f"iterations of the threshold ({label})", PAPER["iterations"], ours, why))
    for label, _ in TRANSFORMS[1:]:
        cap = [p["coherent"][label, 1e-3][2] for p in parts]
        moving = [p["coherent"][label, 1e-3][2] for p in live]
        ours = f"{_span(moving)}; at rest {cap[0]:.3f}" if parts[0]["time"] == 0 else _span(cap)
        med = float(np.median(moving))
        spread = float(np.ptp(moving))
        if 0.55 <= med <= 0.65 and spread <= 0.05:
            why = (
                f"explained by the cell size: {label} captures {med:.3f} at every moving part "
                f"(spread {spread:.3f}); (dp / cell)^2 = {(1 / 1.3) ** 2:.3f} for 1.3 dp (this "
                f"tank's h / dp = {parts[0]['h_over_dp']:.3f}); disorder gives 1 - 1/e = 0.632 "
                "with cells of dp only once the lattice order is lost, not at every step"
            )
        elif label.endswith("dp") and "1.3" not in label:
            drop = f"{moving[0]:.3f} -> {moving[-1]:.3f}"
            why = (
                f"not the paper's grid: cells of dp keep the lattice order ({drop} over the "
                "run, above 1 - 1/e = 0.632)"
            )
        else:
            why = f"not the paper's grid: {med:.3f}"
        rows.append((f"captured by the grid transform ({label})", PAPER["captured"], ours, why))
    return rows


def _movement_groups(parts: list[dict], label: str) -> dict[float, list[dict]]:
    """The moving parts' movement stats of transform ``label``, by dt (never pooled)."""
    stats = {p["part"]: p["movement"][label] for p in parts if label in p["movement"]}
    stats = {n: v for n, v in stats.items() if n in {p["part"] for p in parts if p["time"] > 0}}
    return {dt: [stats[n] for n in members] for dt, members in dt_groups(stats).items()}


def _med(of: list[dict], key: str) -> float:
    v = np.asarray([s[key] for s in of], dtype=float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else math.nan


def beyond_cut(ratio: float) -> str:
    """The share of the selected's median beyond the control's: ``1 - 1 / ratio``.

    A ratio below 1 (the selected move less than the control) has none beyond the cut:
    "none (ratio 0.87)", not a negative share.
    """
    if ratio < 1:
        return f"none (ratio {ratio:.2f})"
    return f"{1 - 1 / ratio:.0%}"


def _rows_movement(parts: list[dict], method: str) -> list[tuple]:
    rows = []
    for label, _ in MOVEMENT_CELLS:
        groups = _movement_groups(parts, label)
        if label == "scattered":  # and the same selection over the next bi4 part's dt
            groups.update(_movement_groups(parts, f"{label}, next bi4 part"))
        # the same particles at two dt (dp 0.004: 0.02 s and 0.2 s): how the change scales
        scaling = ""
        if len(groups) >= 2:
            (dt0, g0), (dt1, g1) = sorted(groups.items())[:2]
            lo0, lo1 = _med(g0, "movement_rel_median_lower"), _med(g1, "movement_rel_median_lower")
            up0, up1 = _med(g0, "movement_rel_median_upper"), _med(g1, "movement_rel_median_upper")
            scaling = (
                f"the same selection at dt {dt0:.3g} and {dt1:.3g} s: lower {lo0:.0%} -> "
                f"{lo1:.0%}, upper {up0:.0%} -> {up1:.0%} (x{lo1 / lo0:.1f}, x{up1 / up0:.1f}; "
                f"delta ~ dt^2 over D ~ dt predicts x{dt1 / dt0:.0f}): the measure depends on "
                "dt, which the paper does not state"
            )
        for dt, mine in sorted(groups.items()):
            lower, upper = (
                _med(mine, "movement_rel_median_lower"),
                _med(mine, "movement_rel_median_upper"),
            )
            cl, cu = _med(mine, "control_rel_median_lower"), _med(mine, "control_rel_median_upper")
            rl, ru = _med(mine, "movement_rel_ratio_lower"), _med(mine, "movement_rel_ratio_upper")
            dl, du = _med(mine, "delta_ratio_lower"), _med(mine, "delta_ratio_upper")
            more = sum(
                s["movement_rel_median_lower"] > s["movement_rel_median_upper"] for s in mine
            )
            ctl_more = sum(
                s["control_rel_median_lower"] > s["control_rel_median_upper"] for s in mine
            )
            n = len(mine)
            ours = (
                f"dt {dt:.3g} s, {n} parts (medians over them): selected lower / upper "
                f"{lower:.0%} / {upper:.0%}; control {cl:.0%} / {cu:.0%}; ratio selected / "
                f"control {rl:.2f} / {ru:.2f} (of the median delta {dl:.2f} / {du:.2f}); lower "
                f"above upper in {more} of {n} parts (control: {ctl_more} of {n})"
            )
            notes = [
                f"cutting an unflagged sequence at the same rank already changes the movement "
                f"by {cl:.0%} / {cu:.0%}, so {beyond_cut(rl)} / {beyond_cut(ru)} of the "
                "selected's median is beyond what the cut alone does"
                if rl > 0 and ru > 0
                else "no control"
            ]
            if more > n / 2:
                notes.append(
                    "more in the lower tank: reproduced"
                    + (
                        f", and the control is larger there too ({ctl_more} of {n}): part of "
                        "it is the region (walls, floor), not the discontinuity"
                        if ctl_more > n / 2
                        else ", not in the control: the discontinuity's"
                    )
                )
            else:
                notes.append(f"more in the lower tank: not reproduced ({more} of {n} parts)")
            if lower <= 0.5 and upper <= 0.5:
                notes.append("about 50% or less: matches")
            elif scaling:
                notes.append("about 50% or less: " + scaling)
            else:
                notes.append(
                    f"about 50% or less: not at dt {dt:.3g} s; unexplained at this dt (how the "
                    "measure grows with dt: the scattered rows of the dp 0.004 tank)"
                )
            rows.append(
                (f"movement change ({label}, detector {method})", PAPER["movement"], ours,
                 "; ".join(notes))
            )  # fmt: skip
    return rows


def table(tank: str, results: dict[str, list[dict]]) -> str:
    lines = [
        f"### dp {tank} (`{TANKS[tank]}`)",
        "",
        "| quantity | paper | dsph-post | explanation (measured here) |",
        "|---|---|---|---|",
    ]
    first = True
    for method, parts in results.items():
        rows = _rows_disc(parts, method)
        if first:  # the coherent and movement rows of the first detector (the table's default)
            rows += _rows_coherent(parts)
        rows += _rows_movement(parts, method)
        first = False
        for q, paper, ours, why in rows:
            lines.append(f"| {q} | {paper} | {ours} | {why} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    root = Path(__file__).resolve().parents[1]
    data = Path(os.environ.get("DSPH_DATA", root.parent / "shared" / "dualsphysics"))
    wanted = [a for a in argv if a in TANKS] or list(TANKS)
    for tank in wanted:
        path = data / TANKS[tank]
        if not path.is_dir():
            raise SystemExit(f"paper_table: {path} not found (set DSPH_DATA)")
        results = {}
        for method, disc in detector_variants():
            start = time.perf_counter()
            results[method] = measure(path, disc)
            print(
                f"dp {tank}, detector {method}: {len(results[method])} parts in "
                f"{time.perf_counter() - start:.0f} s",
                flush=True,
            )
        print()
        print(table(tank, results))
        print()
        print(f"per part, dp {tank} (t, pct_disc, captured at 1.3 dp, movement ratio lower/upper):")
        for method, parts in results.items():
            for p in parts:
                m = p["movement"]["scattered"]
                print(
                    f"  {method} part {p['part']} t {p['time']:.2f}: {p['pct_disc']:.1f}%, "
                    f"captured {p['coherent']['grid, cells of 1.3 dp', 1e-3][2]:.3f}, ratio "
                    f"{m['movement_rel_ratio_lower']:.2f} / {m['movement_rel_ratio_upper']:.2f}, "
                    f"delta ratio {m['delta_ratio_lower']:.2f} / {m['delta_ratio_upper']:.2f}"
                )
        print()


if __name__ == "__main__":
    main()
