"""The full output-folder fuzz (issue 27, deliverable 5): ``python -m benchmarks fuzz_output``.

Runs the 2,000 seeded cases of ``tests/test_fuzz_output_folder.py`` (the suite runs one
case of each mutation) and prints the table of docs/reliability.md; exits 1 on a failure.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

TEST = Path(__file__).resolve().parents[1] / "tests" / "test_fuzz_output_folder.py"


def main() -> None:
    spec = importlib.util.spec_from_file_location("test_fuzz_output_folder", TEST)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if any(outcome == "FAILED" for _, _, outcome, _ in module.report()):
        sys.exit(1)
