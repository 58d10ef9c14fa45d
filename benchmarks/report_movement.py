"""The "Movement" numbers of docs/results.md: the relative change delta / D by region.

Runs the pipeline on the real v5.4 sloshing tank (``$DSPH_DATA``, default
../shared/dualsphysics, ``v5.4-CaseSloshingMotion_dp0.004_out``: PartVTK fluid parts every
0.02 s, bi4 parts of every particle type every 10th part) three ways:

- ``partvtk``: ``--source partvtk``, consecutive PartVTK parts 0-100 (fluid only: the walls
  are missing from the neighbourhoods and from eqn 1), dt = 0.02 s;
- ``bi4 any``: the 11 bi4 parts, ``movement.next_part = "any"`` (the next PartVTK part,
  dt = 0.02 s);
- ``bi4 same_series``: the 11 bi4 parts, ``movement.next_part = "same_series"`` (the next
  bi4 part, dt = 0.2 s).

For each, the selected particles' ``movement_rel`` pooled over the parts (each variant has
one dt), per region (lower / upper, split at the median z of each part's fluid): median,
p90, p99, the shares above 50% and above 100%; the control's median relative change
(METHOD.md section 6: unflagged particles of the same region and sequence-length band cut at
the same relative rank; the median over the parts of ``control_rel_median_<region>``) and
the median over the parts of the ratio ``movement_rel_ratio_<region>``; then the cost of
the tracks pass (rebuilding tracks.csv and rewriting every .vtp with its two track arrays)
per part.

Usage: ``python -m benchmarks.report_movement [OUT_DIR]``.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from dsph_post.batch import run_pipeline
from dsph_post.io.vtp import read_vtp
from dsph_post.outputs import MANIFEST
from dsph_post.settings import Settings
from dsph_post.tracks import rebuild_tracks

RUN = "v5.4-CaseSloshingMotion_dp0.004_out"
VARIANTS = {
    "partvtk": ({"input": {"source": "partvtk"}}, None),
    "bi4 any": ({"movement": {"next_part": "any"}}, None),
    "bi4 same_series": ({"movement": {"next_part": "same_series"}}, None),
}


def pooled(out: Path) -> pd.DataFrame:
    """``movement_rel``, ``movement_delta`` and ``region`` of every selected particle."""
    frames = []
    for path in sorted((out / "vtp").glob("*.vtp")):
        arrays = read_vtp(path)[1]
        sel = arrays["region"] != -1
        frames.append(
            pd.DataFrame(
                {
                    "region": np.where(arrays["region"][sel] == 0, "lower", "upper"),
                    "rel": arrays["movement_rel"][sel],
                    "delta": arrays["movement_delta"][sel],
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


def tracks_cost(out: Path) -> tuple[float, int]:
    """Seconds of a tracks pass that rewrites every .vtp, and the number of parts."""
    manifest = json.loads((out / MANIFEST).read_text())
    parts = {
        p["part"]: (p["outputs"]["track"], p.get("vtp"), None)  # no digest: all rewritten
        for p in manifest["parts"]
        if p.get("status") == "done" and "track" in p.get("outputs", {})
    }
    start = time.perf_counter()
    rebuild_tracks(out, parts, manifest["settings"]["output"]["compressor"])
    return time.perf_counter() - start, len(parts)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    root = Path(__file__).resolve().parents[1]
    data = Path(os.environ.get("DSPH_DATA", root.parent / "shared" / "dualsphysics"))
    run = data / RUN
    out_root = Path(argv[0]) if argv else Path(tempfile.mkdtemp(prefix="dsph_movement_"))
    print(
        "| input | parts | dt [s] | region | selected | % of fluid | median | p90 | p99 "
        "| > 50% | > 100% | median delta [m] | control median | ratio to control |"
    )
    print("|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    notes = []
    for name, (values, parts) in VARIANTS.items():
        out = out_root / name.replace(" ", "_")
        result = run_pipeline(run, out, Settings().update(values), parts=parts, force=True)
        summary = pd.read_csv(result.summary)
        table = pooled(out)
        dts = summary["movement_dt"].round(4).unique()
        fluid = summary["n_fluid"].sum()
        for region in ("lower", "upper"):
            rel = table.loc[table.region == region, "rel"].to_numpy()
            rel = rel[np.isfinite(rel)]
            q = np.percentile(rel, [50, 90, 99]) if rel.size else [np.nan] * 3
            delta = np.median(table.loc[table.region == region, "delta"])
            control = summary[f"control_rel_median_{region}"].median()
            ratio = summary[f"movement_rel_ratio_{region}"].median()
            print(
                f"| {name} | {len(summary)} | {', '.join(f'{d:g}' for d in dts)} | {region} "
                f"| {rel.size} | {100 * rel.size / fluid:.2f} | {100 * q[0]:.1f}% "
                f"| {100 * q[1]:.1f}% | {100 * q[2]:.0f}% | {100 * np.mean(rel > 0.5):.1f}% "
                f"| {100 * np.mean(rel > 1.0):.1f}% | {delta:.3g} | {100 * control:.1f}% "
                f"| {ratio:.2f} |"
            )
        seconds, n = tracks_cost(out)
        tracks = pd.read_csv(out / "tracks.csv")
        ever = tracks[tracks.disc_parts >= 1]
        notes.append(
            f"{name}: batch {result.seconds:.1f} s, {summary['pct_disc'].median():.1f}% of fluid "
            f"flagged (median over parts), tracks pass {1000 * seconds / n:.0f} ms per part "
            f"({n} parts, every .vtp rewritten); {len(ever)} of {len(tracks)} particles "
            f"discontinuous in at least one part, {int((ever.disc_parts >= 2).sum())} in two or "
            f"more, longest run {int(tracks.longest_disc_run.max())} parts, "
            f"{int((tracks.selected_parts >= 1).sum())} ever selected"
        )
    print()
    for note in notes:
        print(note)


if __name__ == "__main__":
    main()
