"""``import dsph_post`` and ``dsph-post --help``: before and after the lazy imports, one run.

The "before" tree is the ``dsph_post/`` package of another git revision (``DSPH_BENCH_BEFORE``,
default the last commit of main before issue 11: 5731859), unpacked into a temporary folder
with ``git archive``; the "after" tree is this checkout. Each measurement is a fresh Python
process, alternating the trees, ``REPEATS`` times; medians and minima are printed, with the
bare interpreter start (``python -c pass``) for scale. ``python -m benchmarks import``.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEFORE = os.environ.get("DSPH_BENCH_BEFORE", "5731859")
REPEATS = 15

IMPORT = "import time; t = time.perf_counter(); import dsph_post; print(time.perf_counter() - t)"
HELP = "from dsph_post.cli import main; main()"
HEAVY = (
    "import sys, dsph_post.cli; "
    "print(' '.join(sorted({m.split('.')[0] for m in sys.modules} & "
    "{'numpy', 'scipy', 'pandas', 'vtkmodules', 'matplotlib', 'pywt', 'tqdm'})))"
)


def _unpack(rev: str, dest: Path) -> Path:
    archive = dest / "before.tar"
    with archive.open("wb") as fh:
        subprocess.run(["git", "-C", str(ROOT), "archive", rev, "dsph_post"], stdout=fh, check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(dest / "tree", filter="data")
    return dest / "tree"


def _seconds(tree: Path, code: str, *args: str, inner: bool = False) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    start = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", code, *args],
        env=env,
        cwd=tree,  # `python -c` puts the working folder first on sys.path
        capture_output=True,
        text=True,
        check=True,
    )
    wall = time.perf_counter() - start
    return float(out.stdout.strip()) if inner else wall


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        trees = {f"before ({BEFORE})": _unpack(BEFORE, Path(tmp)), "after (this tree)": ROOT}
        times: dict[str, dict[str, list[float]]] = {k: {"import": [], "help": []} for k in trees}
        bare = []
        for _ in range(REPEATS):
            bare.append(_seconds(ROOT, "pass"))
            for label, tree in trees.items():
                times[label]["import"].append(_seconds(tree, IMPORT, inner=True))
                times[label]["help"].append(_seconds(tree, HELP, "--help"))
        start = statistics.median(bare)
        print(f"{REPEATS} fresh processes each; python -c pass: median {start:.3f} s")
        print(f"{'tree':24s} {'import dsph_post':>22s} {'dsph-post --help (wall)':>26s}  heavy")
        for label, tree in trees.items():
            imp, hlp = times[label]["import"], times[label]["help"]
            env = {**os.environ, "PYTHONPATH": str(tree)}
            heavy = subprocess.run(
                [sys.executable, "-c", HEAVY], env=env, cwd=tree, capture_output=True, text=True
            ).stdout.strip()
            print(
                f"{label:24s} {statistics.median(imp):8.3f} s (min {min(imp):.3f})"
                f"   {statistics.median(hlp):8.3f} s (min {min(hlp):.3f})   {heavy or '-'}"
            )


if __name__ == "__main__":
    main()
