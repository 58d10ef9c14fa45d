"""The "Coherent vorticity" section of docs/results.md: the coherent stage on real runs and scenes.

For every run below, the pipeline's stages (neighbours, sequences, discontinuities, kernel,
vorticity, coherent) run once per part with the default settings; the ``coherent`` stage is
then re-run on the same vorticity with each threshold configuration:

- transform ``scattered`` (every fluid particle classified) and ``grid`` (the paper's, one
  particle per cell, ``grid_details = "occupied"``, the default);
- c = 2/3 (the paper's printed constant) and c = 2 (Donoho-Johnstone / Farge).

Runs: the real 2D runs ``v5.0-CaseOpenFtMove_out`` (21 bi4 parts) and
``v5.4-CaseSloshingMotion_dp0.004_out`` (its 11 bi4 parts), from ``$DSPH_DATA`` (default
``../shared/dualsphysics``); scene 6 (``sloshing``, dp 0.001, 82,708 fluid particles, the
paper's size, as ``benchmarks/bench_pipeline.py`` builds it, 3 parts); scene
``coherent-noise`` (dp 0.0025, its noisy ``Vor`` taken as the vorticity, 2 parts).

Printed per run and configuration, over the parts: the iterations of the threshold (median,
min-max over the parts that did not collapse; paper: 4 to 7), how many parts converged /
hit the cap / collapsed, the percent of fluid particles coherent, ``pct_disc_coherent``
(percent of the particles with a discontinuity that are coherent), and the captured
fraction (scattered: 1 by construction). A part that collapses (no vorticity: part 0 of
the real runs starts at rest) is counted, and left out of the other columns.
``DSPH_BENCH_QUICK=1``: scene 6 at dp 0.002, one part.

Usage: ``python -m benchmarks.report_coherent``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from dsph_post.batch import process_part
from dsph_post.io.discover import discover
from dsph_post.settings import Settings
from dsph_post.stages import PartContext, plan, registry, run_stages
from dsph_post.synth.scenes import SCENES, scene_sloshing

#: (label, coherent options) of the threshold configurations compared.
CONFIGS = (
    ("scattered", "2/3", {"transform": "scattered", "c": 2.0 / 3.0}),
    ("scattered", "2", {"transform": "scattered", "c": 2.0}),
    ("grid sym3", "2/3", {"transform": "grid", "c": 2.0 / 3.0}),
    ("grid sym3", "2", {"transform": "grid", "c": 2.0}),
)
STATS = (
    "coherent_iterations",
    "coherent_converged",
    "coherent_collapsed",
    "pct_coherent",
    "pct_disc_coherent",
    "captured_fraction",
    "pct_disc",
    "n_fluid",
)


def _data_dir() -> Path:
    root = Path(__file__).resolve().parents[1]
    return Path(os.environ.get("DSPH_DATA", root.parent / "shared" / "dualsphysics"))


def _with_coherent(settings: Settings, options: dict) -> Settings:
    values = {k: v for k, v in settings.to_dict().items() if k != "run"}
    values["coherent"] = {**values["coherent"], **options}
    return Settings().update(values).validate()


def _configs(ctx: PartContext) -> list[dict]:
    """Re-run the coherent stage on ``ctx``'s vorticity with every configuration."""
    coherent = registry()["coherent"]
    rows = []
    for _, _, options in CONFIGS:
        results = {k: v for k, v in ctx.results.items() if k != "coherent"}
        again = PartContext(
            frame=ctx.frame,
            constants=ctx.constants,
            settings=_with_coherent(ctx.settings, options),
            results=results,
        )
        run_stages(again, [coherent])
        row = {**ctx.stats, **again.stats}
        rows.append({k: row.get(k, np.nan) for k in STATS} | {"seconds": again.seconds["coherent"]})
    return rows


def real_run(path: Path) -> list[list[dict]]:
    """Per part, the rows of every configuration, on a real run's bi4 parts."""
    settings = Settings().update({"input": {"source": "bi4"}}).validate()
    run = discover(path, source="bi4")
    stages = plan(["coherent", "discontinuities"])
    return [_configs(process_part(run, entry, settings, stages)) for entry in run.parts]


def scene_run(scene, vorticity_source: str = "sph") -> list[list[dict]]:
    """Per frame of a synthetic scene, the rows of every configuration."""
    settings = Settings().update({"vorticity": {"source": vorticity_source}}).validate()
    stages = plan(["coherent", "discontinuities"])
    out = []
    for frame in scene.frames:
        ctx = run_stages(
            PartContext(frame=frame, constants=scene.constants, settings=settings), stages
        )
        out.append(_configs(ctx))
    return out


def _table(name: str, parts: list[list[dict]]) -> list[str]:
    lines = []
    for k, (transform, c, _) in enumerate(CONFIGS):
        rows = [p[k] for p in parts]
        # a collapsed part (no vorticity at all, e.g. part 0 at rest) has no iterations
        it = np.array([r["coherent_iterations"] for r in rows if not r["coherent_collapsed"]])
        it = it.astype(float) if it.size else np.array([np.nan])
        conv = sum(bool(r["coherent_converged"]) for r in rows)
        coll = sum(bool(r["coherent_collapsed"]) for r in rows)
        cap = len(rows) - conv - coll
        # a collapsed part classifies everything coherent: left out of the percentages too
        live = [r for r in rows if not r["coherent_collapsed"]] or rows
        pct = np.nanmedian([r["pct_coherent"] for r in live])
        disc = np.array([r["pct_disc_coherent"] for r in live], float)
        cf = np.array([r["captured_fraction"] for r in rows], float)
        # NaN where no particle of the part is flagged: "none flagged" when no part has one
        if np.isnan(disc).all():
            disc_cell = "none flagged"
        else:
            disc_cell = f"{np.nanmedian(disc):.1f} ({np.nanmin(disc):.1f}-{np.nanmax(disc):.1f})"
        lines.append(
            f"| {name} | {transform} | {c} | {np.median(it):.0f} ({it.min():.0f}-{it.max():.0f}) "
            f"| {conv} / {cap} / {coll} | {pct:.1f} | {disc_cell} | {np.median(cf):.3f} "
            f"({cf.min():.3f}-{cf.max():.3f}) |"
        )
    return lines


def main() -> None:
    quick = bool(os.environ.get("DSPH_BENCH_QUICK"))
    data = _data_dir()
    runs: dict[str, list[list[dict]]] = {}
    seconds: dict[str, float] = {}
    todo = []
    for folder, label in (
        ("v5.0-CaseOpenFtMove_out", "CaseOpenFtMove (real v5.0, dp 0.02)"),
        ("v5.4-CaseSloshingMotion_dp0.004_out", "SloshingMotion (real v5.4, dp 0.004)"),
    ):
        if (data / folder).is_dir():
            todo.append((label, lambda p=data / folder: real_run(p)))
        else:
            print(f"skipped {folder}: not found in {data}")
    dp6 = 0.002 if quick else 0.001
    todo.append(
        (
            f"scene 6 sloshing (dp {dp6})",
            lambda: scene_run(scene_sloshing(dp=dp6, parts=1 if quick else 3, seed=0)),
        )
    )
    todo.append(
        (
            "scene coherent-noise (dp 0.0025)",
            lambda: scene_run(SCENES["coherent-noise"](dp=0.0025, parts=2, seed=0), "file"),
        )
    )
    for label, job in todo:
        start = time.perf_counter()
        runs[label] = job()
        seconds[label] = time.perf_counter() - start
        first = runs[label][0][0]
        print(
            f"{label}: {len(runs[label])} parts, {int(first['n_fluid'])} fluid particles, "
            f"{seconds[label]:.1f} s",
            flush=True,
        )
    print()
    print(
        "| run | transform | c | iterations median (min-max), not collapsed "
        "| converged / cap / collapsed | % coherent (median) "
        "| pct_disc_coherent median (min-max) | captured fraction median (min-max) |"
    )
    print("|---|---|---|---|---|---:|---|---|")
    for label, parts in runs.items():
        print("\n".join(_table(label, parts)))
    print()
    print("per part, scattered c = 2/3: iterations, pct_disc, pct_disc_coherent")
    for label, parts in runs.items():
        for key, fmt in (("coherent_iterations", "{:.0f}"), ("pct_disc", "{:.1f}"),
                         ("pct_disc_coherent", "{:.1f}")):  # fmt: skip
            values = " ".join(fmt.format(p[0][key]) for p in parts)
            print(f"  {label}: {key} {values}")


if __name__ == "__main__":
    main()
