"""The real-run table of docs/results.md: percent of fluid particles flagged, per part.

Runs ``dsph-post run`` on the real 2D run (``$DSPH_DATA``, default ../shared/dualsphysics)
with the detector's options side by side and prints a Markdown table:

- ``step``: the default detector (``method = "step"``, bi4 input: walls and bodies are
  neighbours);
- ``step vtk``: the default on PartVTK's fluid-only files (wall neighbourhoods truncated);
- ``inside``: the paper's detector (``method = "paper"``) with its defaults (coefficients
  ``"inside"``, per-particle sigma);
- ``all``: the paper's detector, its literal reading, every padded detail coefficient;
- ``pooled``: the paper's detector, one noise level over the frame's fluid;
- ``vtk``: the paper's detector on PartVTK's fluid-only files.

The ``coefficients`` and ``sigma`` options are the paper method's own (the step method ignores
them), so those columns name ``method = "paper"``.

Usage: ``python -m benchmarks.report_real_runs [OUT_DIR]``.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pandas as pd

from dsph_post.batch import run_pipeline
from dsph_post.settings import Settings

PAPER = {"method": "paper"}
VARIANTS = {
    "step": {},
    "step vtk": {"input": {"source": "partvtk"}},
    "inside": {"discontinuities": PAPER},
    "all": {"discontinuities": {**PAPER, "coefficients": "all"}},
    "pooled": {"discontinuities": {**PAPER, "sigma": "pooled"}},
    "vtk": {"discontinuities": PAPER, "input": {"source": "partvtk"}},
}


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    root = Path(__file__).resolve().parents[1]
    data = Path(os.environ.get("DSPH_DATA", root.parent / "shared" / "dualsphysics"))
    run = data / "v5.0-CaseOpenFtMove_out"
    out_root = Path(argv[0]) if argv else Path(tempfile.mkdtemp(prefix="dsph_real_"))
    columns = {}
    seconds = {}
    for name, values in VARIANTS.items():
        result = run_pipeline(run, out_root / name, Settings().update(values), force=True)
        table = pd.read_csv(result.summary).set_index("part")
        columns[name] = table["pct_disc"]
        seconds[name] = result.seconds
        if name == "step":
            base = table[["time", "n_fluid", "neighbours_mean"]]
    frame = base.join(pd.DataFrame(columns))
    heads = " | ".join(f"% {name}" for name in VARIANTS)
    print(f"| part | time [s] | fluid | mean neighbours | {heads} |")
    print("|---:|---:|---:|---:|" + "---:|" * len(VARIANTS))
    for part, row in frame.iterrows():
        cells = " | ".join(f"{row[name]:.1f}" for name in VARIANTS)
        print(
            f"| {part} | {row['time']:.4f} | {int(row['n_fluid'])} | {row['neighbours_mean']:.1f} "
            f"| {cells} |"
        )
    med = frame[list(VARIANTS)].median()
    print("| median | | | | " + " | ".join(f"{med[name]:.1f}" for name in VARIANTS) + " |")
    print("\nbatch seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in seconds.items()))


if __name__ == "__main__":
    main()
