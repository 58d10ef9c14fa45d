"""Run time against error for the settings that trade one for the other (issue 12 item 2).

For every variant of the settings (:data:`VARIANTS`), measured in one run:

* **time**: the whole all-stage pipeline on one part of scene 6 (``synth sloshing``, written
  as a bi4 run directory so ``movement`` has its next part), as
  :func:`dsph_post.batch.process_part` runs it (the part already read, outputs not
  written); the variants take turns, repeat after repeat, and each one's median is divided
  by the default's median of the same run;
* **error** on the scenes with known answers, each through the pipeline's stages with the
  variant's settings:

  - detector: the ``pressure-step`` scene with Gaussian pressure noise of 5% of the step
    (:data:`STEP_NOISE`; without noise every step is ``degenerate``, docs/detector.md):
    recall = share of the fluid particles whose sequence crosses the step
    (``break_count > 0``) with ``disc_count > 0``; false alarms = the same share of the
    others;
  - vorticity: the ``rotation`` scene, median ``|omega - 2 Omega| / 2 Omega`` over the
    interior (:func:`benchmarks.bench_sph.rotation_error`);
  - coherent: the ``coherent-noise`` scene with the file's noisy ``Vor`` (``[vorticity]
    source = "file"``), correlation of the coherent vorticity with the known vortices
    (:func:`benchmarks.bench_coherent.coherent_scores`; the grid's uncaptured particles
    left out);
  - acceleration: the ``hydrostatic`` scene (jitter 0.02), median ``|a| / g`` of eqn 1 over
    the interior on the variant's neighbour lists (:func:`benchmarks.bench_sph.hydrostatic_error`).

The variants (the neighbour search is no longer one: one search, no setting): the
noise level (per-particle against pooled sigma), the FDR quantile, the coherent transform
(scattered against the grid, whose wavelet ``[coherent] wavelet`` is the only transform
order there is to choose: METHOD.md fixes the detector's wavelet to coif1, so it has no
order option), the corrected vorticity and float32 inputs. The
pipeline computes in float64 throughout and has no float32 path: "float32" is every float
field of the frame rounded to float32 (as a file holds them) and computed in float64. The
synthetic scenes already hold float32 positions, velocities and densities, so there only
the pressure and mass are rounded.

Then :func:`real_runs`: every variant against the default on every bi4 part of the real
runs (v5.0 CaseOpenFtMove, v5.4 CaseSloshingMotion; ``$DSPH_DATA`` or
``../shared/dualsphysics``, skipped without it): seconds a part (stages, the part read
once) and the share of fluid particles whose flag ``disc_count > 0`` changes (the issue's
"fewer than 1% of the flags changed on the real runs" for a faster setting).

Writes ``out/bench/tradeoffs.csv``, ``out/bench/tradeoffs.png`` and
``out/bench/real_runs.csv``. ``DSPH_BENCH_QUICK=1``: scene 6 at dp 0.002 (22k
particles, else 0.001: 85k), smaller error scenes, 3 repeats and 4 parts a real run.
"""

from __future__ import annotations

import dataclasses
import json
import os
import statistics
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dsph_post.settings import Settings
from dsph_post.stages import PartContext, plan, run_stages
from dsph_post.synth.scenes import SCENES

from .bench_coherent import _data_dir, coherent_scores
from .bench_sph import hydrostatic_error, rotation_error, rotation_interior

OUT = Path(__file__).resolve().parents[1] / "out" / "bench"
#: Standard deviation of the pressure noise added to the pressure-step scene, as a share
#: of the step (3000 - 1000 Pa).
STEP_NOISE = 0.05
#: The error columns of the CSV, one panel each in the PNG.
ERRORS = (
    ("recall", "detector recall (pressure step)"),
    ("false_alarm", "detector false alarms (pressure step)"),
    ("vorticity_error", "vorticity error (rotation)"),
    ("coherent_corr", "coherent correlation (coherent-noise)"),
    ("acceleration_error", "acceleration |a|/g (hydrostatic)"),
)
COLUMNS = ("variant", "settings", "seconds", "spread", "time_ratio") + tuple(e for e, _ in ERRORS)


@dataclass(frozen=True)
class Variant:
    """A named set of settings sections (as the settings file has them), maybe float32."""

    name: str
    sections: dict = field(default_factory=dict)
    float32: bool = False

    def settings(self, **extra: dict) -> Settings:
        """Defaults updated by the variant's sections, then by ``extra`` sections."""
        s = Settings().update(json.loads(json.dumps(self.sections)), origin=self.name)
        return s.update(extra, origin=self.name).validate()


VARIANTS = (
    Variant("default"),
    Variant("sigma pooled", {"discontinuities": {"method": "paper", "sigma": "pooled"}}),
    Variant("fdr_quantile t", {"discontinuities": {"method": "paper", "fdr_quantile": "t"}}),
    Variant(
        "fdr_quantile calibrated",
        {"discontinuities": {"method": "paper", "fdr_quantile": "calibrated"}},
    ),
    Variant("coherent grid sym3", {"coherent": {"transform": "grid"}}),
    Variant("coherent grid bior1.3", {"coherent": {"transform": "grid", "wavelet": "bior1.3"}}),
    Variant("vorticity corrected", {"vorticity": {"corrected": True}}),
    Variant("float32 inputs", {}, float32=True),
)


def _quick() -> bool:
    return bool(os.environ.get("DSPH_BENCH_QUICK"))


def as_float32(frame):
    """``frame`` with every float field rounded to float32 (kept as float64 arrays)."""

    def r(a):
        return None if a is None else np.asarray(a, np.float32).astype(np.float64)

    extra = {k: r(v) if np.asarray(v).dtype.kind == "f" else v for k, v in frame.extra.items()}
    return dataclasses.replace(
        frame,
        pos=r(frame.pos),
        vel=r(frame.vel),
        rho=r(frame.rho),
        press=r(frame.press),
        mass=r(frame.mass),
        extra=extra,
        notes=list(frame.notes),
    )


def _stages(scene, variant: Variant, wanted: list[str], frame=None, **extra) -> PartContext:
    frame = scene.frames[0] if frame is None else frame
    frame = as_float32(frame) if variant.float32 else frame
    ctx = PartContext(frame, scene.constants, variant.settings(**extra))
    return run_stages(ctx, plan(wanted))


def detector_error(variant: Variant, dp: float, seed: int = 0) -> dict[str, float]:
    """Recall and false-alarm rate of ``disc_count > 0`` on the noisy pressure step."""
    scene = SCENES["pressure-step"](dp=dp, parts=1, seed=seed)
    frame, truth = scene.frames[0], scene.truth[0]
    step = scene.params["p_high"] - scene.params["p_low"]
    noise = np.random.default_rng(seed + 1).normal(0.0, STEP_NOISE * step, frame.n)
    noisy = dataclasses.replace(frame, press=frame.press + noise, notes=[])
    ctx = _stages(scene, variant, ["discontinuities"], frame=noisy)
    centres = ctx.results["neighbours"].centres
    flagged = ctx.results["discontinuities"].disc_count > 0
    step_rows = truth["break_count"][centres] > 0
    return {
        "recall": float(flagged[step_rows].mean()),
        "false_alarm": float(flagged[~step_rows].mean()),
    }


def vorticity_error(variant: Variant, dp: float) -> float:
    """Median relative error of the vorticity over the rotation scene's interior."""
    scene = SCENES["rotation"](dp=dp, parts=1)
    ctx = _stages(scene, variant, ["vorticity"])
    fl = ctx.results["neighbours"].centres
    err = rotation_error(scene, fl, ctx.results["vorticity"][:, 1])
    return float(np.median(err[rotation_interior(scene, fl)]))


def coherent_error(variant: Variant, dp: float, seed: int = 0) -> float:
    """Correlation of the coherent vorticity with the known vortices (noise 0.5 1/s)."""
    scene = SCENES["coherent-noise"](dp=dp, parts=1, seed=seed)
    ctx = _stages(scene, variant, ["coherent"], vorticity={"source": "file"})
    frame, fl = ctx.frame, ctx.results["neighbours"].centres
    res = ctx.results["coherent"].detail
    vol = frame.mass[fl] / frame.rho[fl]
    vort = ctx.results["vorticity"][:, 1]
    coherent = np.where(res.captured, res.vorticity_coherent, np.nan)
    true = scene.truth[0]["vorticity_coherent"][fl]
    return coherent_scores(coherent, true, vort, vol)[0]


def acceleration_error(variant: Variant, dp: float) -> float:
    """Median ``|a| / g`` of eqn 1 over the hydrostatic scene's interior (jitter 0.02)."""
    scene = SCENES["hydrostatic"](dp=dp, parts=1, jitter=0.02)
    ctx = _stages(scene, variant, ["kernel", "neighbours"])
    err = hydrostatic_error(scene, ctx.frame, ctx.results["neighbours"], ctx.results["kernel"])
    return float(np.median(err))


def errors(variant: Variant, dp: float) -> dict[str, float]:
    """Every error measure of ``variant`` (the columns of :data:`ERRORS`)."""
    out = detector_error(variant, dp)
    out["vorticity_error"] = vorticity_error(variant, dp)
    out["coherent_corr"] = coherent_error(variant, dp)
    out["acceleration_error"] = acceleration_error(variant, dp)
    return out


def timing_run(dp: float, root: Path) -> Path:
    """Scene 6 at spacing ``dp``, two parts, written as a bi4 run directory under ``root``."""
    from dsph_post.synth.rundir import write_run

    return write_run(
        SCENES["sloshing"](dp=dp, parts=2, seed=0), root / "CaseSloshing_out", formats=("bi4",)
    )


def time_variants(variants, run_path: Path, part: int = 0, repeats: int = 5) -> dict[str, dict]:
    """Median seconds of the all-stage pipeline on ``part`` for every variant, and spread.

    The variants take turns within each repeat (after one warm-up call each), the order
    rotated by one every repeat, so a change of the machine's load falls on all of them
    alike. Returns ``{name: {"seconds": median, "spread": max / min of the repeats,
    "seconds_<stage>": the stage's median}}``.
    """
    from dsph_post.api import open_run
    from dsph_post.batch import process_part

    run = open_run(run_path)
    entry, frame = run.entry(part), run.frame(part).frame
    frames = {False: frame, True: as_float32(frame)}
    stages = plan(None)

    def once(v: Variant) -> dict[str, float]:
        settings = v.settings()
        f = dataclasses.replace(frames[v.float32], notes=[])
        start = time.perf_counter()
        ctx = process_part(run.rundir, entry, settings, stages, frame=f)
        total = time.perf_counter() - start
        return {"seconds": total, **{f"seconds_{k}": t for k, t in ctx.seconds.items()}}

    times: dict[str, list[dict]] = {v.name: [] for v in variants}
    for v in variants:
        once(v)
    for r in range(repeats):
        for v in variants[r % len(variants) :] + variants[: r % len(variants)]:
            times[v.name].append(once(v))
    out = {}
    for name, runs in times.items():
        total = [t["seconds"] for t in runs]
        out[name] = {k: statistics.median(t[k] for t in runs) for k in runs[0]}
        out[name]["spread"] = max(total) / min(total)
    return out


def tradeoffs(variants=VARIANTS, dp_time: float = 0.001, dp_error: float = 0.005, repeats: int = 5):
    """Rows of :data:`COLUMNS` for ``variants`` (the first is the reference of the ratios)."""
    with tempfile.TemporaryDirectory() as tmp:
        seconds = time_variants(variants, timing_run(dp_time, Path(tmp)), repeats=repeats)
    base = seconds[variants[0].name]["seconds"]
    rows = []
    for v in variants:
        row = {"variant": v.name, "settings": _describe(v)}
        t = seconds[v.name]
        row.update(seconds=t["seconds"], spread=t["spread"], time_ratio=t["seconds"] / base)
        row.update(errors(v, dp_error))
        row.update({k: val for k, val in t.items() if k.startswith("seconds_")})
        rows.append(row)
    return rows


def _describe(v: Variant) -> str:
    items = [f"{s}.{k}={val}" for s, table in v.sections.items() for k, val in table.items()]
    if v.float32:
        items.append("inputs rounded to float32")
    return "; ".join(items) or "defaults"


def write_csv(rows: list[dict], path: Path) -> Path:
    """``rows`` as CSV at ``path`` (columns of the first row)."""
    import pandas as pd

    path.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_csv(path, index=False)
    return path


def plot(rows: list[dict], path: Path) -> Path:
    """Time ratio (x) against each error measure (y), one panel a measure, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(ERRORS), figsize=(4.2 * len(ERRORS), 4.2))
    for ax, (col, title) in zip(axes, ERRORS, strict=True):
        for i, row in enumerate(rows):
            ax.scatter(row["time_ratio"], row[col], color=f"C{i % 10}", label=row["variant"])
        ax.axvline(1.0, color="0.7", lw=0.8)
        ax.ticklabel_format(axis="y", useOffset=False)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("time / default (same run)")
    axes[0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


REAL_RUNS = ("v5.0-CaseOpenFtMove_out", "v5.4-CaseSloshingMotion_dp0.004_out")


def compare_on_real_run(run_path: Path, variants=VARIANTS, parts=None, repeats: int = 1):
    """Every variant against the defaults on the bi4 parts of a real run, part by part.

    Returns rows: run, part, variant, fluid particles, seconds of the stages with the
    variant and with the defaults (medians of ``repeats``, the variants taking turns, the
    part read once), their ratio, the fluid particles whose ``disc_count > 0`` differs,
    those whose ``coherent`` label differs and those left unclassified (the grid's
    uncaptured).
    """
    from dsph_post.api import open_run
    from dsph_post.batch import process_part

    run = open_run(run_path, source="bi4")
    stages = plan(None)
    numbers = run.parts if parts is None else [p for p in run.parts if p in set(parts)]
    process_part(run.rundir, run.entry(numbers[0]), Settings(), stages)  # warm-up
    chosen = [(v, v.settings()) for v in variants]
    rows = []
    for number in numbers:
        entry, frame = run.entry(number), run.frame(number).frame
        secs: dict[str, list[float]] = {v.name: [] for v, _ in chosen}
        flags, labels = {}, {}
        for _ in range(repeats):
            for v, settings in chosen:
                part = as_float32(frame) if v.float32 else frame
                start = time.perf_counter()
                ctx = process_part(
                    run.rundir, entry, settings, stages, frame=dataclasses.replace(part, notes=[])
                )
                secs[v.name].append(time.perf_counter() - start)
                flags[v.name] = ctx.results["discontinuities"].disc_count > 0
                labels[v.name] = ctx.results["coherent"].label
        t0 = statistics.median(secs["default"])
        for v, _ in chosen:
            t1 = statistics.median(secs[v.name])
            rows.append(
                {
                    "run": Path(run_path).name,
                    "part": number,
                    "variant": v.name,
                    "n_fluid": int(flags["default"].size),
                    "seconds_default": t0,
                    "seconds": t1,
                    "time_ratio": t1 / t0,
                    "flags_changed": int(np.count_nonzero(flags["default"] != flags[v.name])),
                    "coherent_changed": int(np.count_nonzero(labels["default"] != labels[v.name])),
                    "unclassified": int(np.count_nonzero(labels[v.name] < 0)),
                }
            )
    return rows


def real_runs(quick: bool = False) -> list[dict]:
    """:func:`compare_on_real_run` on the real runs (four parts of each when ``quick``)."""
    data = _data_dir()
    if data is None:
        print("real data not found ($DSPH_DATA or ../shared/dualsphysics): real runs skipped")
        return []
    rows = []
    for name in REAL_RUNS:
        from dsph_post.api import open_run

        numbers = open_run(data / name, source="bi4").parts
        chosen = numbers[:: max(1, len(numbers) // 4)][:4] if quick else None
        rows += compare_on_real_run(data / name, parts=chosen, repeats=1 if quick else 3)
    return rows


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
        )
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def main() -> None:
    quick = _quick()
    dp_time, dp_error = (0.002, 0.01) if quick else (0.001, 0.005)
    repeats = 3 if quick else 5
    print(
        f"commit {_commit()}, load average {os.getloadavg()[0]:.2f}; scene 6 dp {dp_time} "
        f"(timing), error scenes dp {dp_error}, {repeats} repeats"
    )
    rows = tradeoffs(VARIANTS, dp_time=dp_time, dp_error=dp_error, repeats=repeats)
    print(f"load average after the timings {os.getloadavg()[0]:.2f}")
    print("| variant | seconds | max/min | time / default | recall | false alarms |"
          " vorticity err | coherent corr | accel |a|/g |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['variant']} | {r['seconds']:.3f} | {r['spread']:.2f} | {r['time_ratio']:.2f} "
            f"| {r['recall']:.3f} "
            f"| {r['false_alarm']:.4f} | {r['vorticity_error']:.2e} | {r['coherent_corr']:.3f} "
            f"| {r['acceleration_error']:.2e} |"
        )
    stages = [k for k in rows[0] if k.startswith("seconds_") and k != "seconds_read"]
    print("median seconds per stage: | variant | " + " | ".join(k[8:] for k in stages) + " |")
    for r in rows:
        print(f"| {r['variant']} | " + " | ".join(f"{r[k]:.3f}" for k in stages) + " |")
    print(f"wrote {write_csv(rows, OUT / 'tradeoffs.csv')} and {plot(rows, OUT / 'tradeoffs.png')}")

    real = real_runs(quick)
    if real:
        print(f"every variant against the defaults on the real runs (bi4 parts), load "
              f"{os.getloadavg()[0]:.2f}:")  # fmt: skip
        print("| run | variant | parts | fluid particles | s a part default | s a part variant |"
              " ratio | flags changed | coherent label changed | unclassified |")  # fmt: skip
        print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
        for name in REAL_RUNS:
            for v in VARIANTS[1:]:
                rs = [r for r in real if r["run"] == name and r["variant"] == v.name]
                n = sum(r["n_fluid"] for r in rs)
                changed = sum(r["flags_changed"] for r in rs)
                label = sum(r["coherent_changed"] for r in rs)
                lost = sum(r["unclassified"] for r in rs)
                t0 = statistics.median(r["seconds_default"] for r in rs)
                t1 = statistics.median(r["seconds"] for r in rs)
                print(
                    f"| {name} | {v.name} | {len(rs)} | {n} | {t0:.3f} | {t1:.3f} | "
                    f"{t1 / t0:.2f} | {changed} ({100 * changed / n:.3f}%) | "
                    f"{100 * label / n:.1f}% | {100 * lost / n:.1f}% |"
                )
        print(f"wrote {write_csv(real, OUT / 'real_runs.csv')}")


if __name__ == "__main__":
    main()
