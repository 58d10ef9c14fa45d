"""Every code example of the README and docs/ runs (issue 11 item 5).

The ``python`` fenced blocks of ``README.md`` and ``docs/*.md`` run in order, one
interpreter per file (a page's blocks build on each other), and every ``docs/*.py`` runs as
a script; each from a scratch folder that sees the project's ``sample_data/`` as the root
folder does, so examples may write files. A block preceded by ``<!-- no-run: reason -->``
is a sketch, not an example, and is not run (:data:`SKETCHES` lists the ones written before
that marker existed).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"(?P<before>[^\n]*\n)?```python[ \t]*\n(?P<code>.*?)^```", re.S | re.M)
NO_RUN = "<!-- no-run"
#: Blocks that show a call's signature with the caller's own arrays (first line -> why).
SKETCHES = {
    ("docs/coherent.md", "from dsph_post.wavelets.threshold import coherent_vorticity"): (
        "coherent_vorticity's arguments are the caller's arrays (pos, volume, vorticity)"
    ),
}


def examples(path: Path, text: str | None = None) -> tuple[list[str], list[str]]:
    """The runnable blocks of a markdown file, and the first lines of the skipped ones."""
    rel = path.relative_to(ROOT).as_posix()
    run, skipped = [], []
    text = path.read_text(encoding="utf-8") if text is None else text
    for m in BLOCK.finditer(text):
        code = m.group("code")
        first = code.strip().splitlines()[0] if code.strip() else ""
        if NO_RUN in (m.group("before") or "") or (rel, first) in SKETCHES:
            skipped.append(first)
        else:
            run.append(code)
    return run, skipped


def _pages() -> list[Path]:
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    return [p for p in pages if p.is_file() and examples(p)[0]]


def _run(code: str, tmp_path: Path, name: str) -> None:
    (tmp_path / "sample_data").symlink_to(ROOT / "sample_data")
    script = tmp_path / name
    script.write_text(code, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    out = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, f"{name} failed:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}"


@pytest.mark.parametrize("page", _pages(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_markdown_examples_run(page: Path, tmp_path: Path):
    blocks, _ = examples(page)
    _run("\n\n".join(blocks), tmp_path, page.stem + "_examples.py")


@pytest.mark.parametrize(
    "script", sorted((ROOT / "docs").glob("*.py")), ids=lambda p: p.relative_to(ROOT).as_posix()
)
@pytest.mark.slow
def test_docs_scripts_run(script: Path, tmp_path: Path):
    _run(script.read_text(encoding="utf-8"), tmp_path, script.name)
    if script.name == "notebook.py":
        assert (tmp_path / "out" / "notebook_part3.png").stat().st_size > 10_000
        assert not list(tmp_path.glob("*.png"))  # nothing in the folder it runs from


def test_the_examples_are_found():
    """The extraction finds the API page's blocks, and every listed sketch still exists."""
    api, _ = examples(ROOT / "docs" / "api.md")
    assert len(api) >= 4 and "import dsph_post as dp" in api[0]
    assert ROOT / "docs" / "api.md" in _pages()
    for (rel, first), _why in SKETCHES.items():
        assert first in examples(ROOT / rel)[1], f"{rel}: sketch {first!r} gone; drop it"
    # the marker skips a block; an unmarked one runs
    page = "x\n<!-- no-run: a sketch -->\n```python\nsketch\n```\n\n```python\nrun_me\n```\n"
    assert examples(ROOT / "docs" / "probe.md", page) == (["run_me\n"], ["sketch"])
