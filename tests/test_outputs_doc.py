"""Every per-particle array a run writes is in docs/outputs.md, with the unit the view uses.

The table "The per-particle arrays of a `.vtp`" of docs/outputs.md is parsed; a run of every
stage on a small synthetic scene must write no array it does not name, and its units must be
those of ``dsph_post.paraview.ARRAY_UNITS`` (the view's colour-bar titles).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from dsph_post import paraview as pv

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "outputs.md"
HEADING = "### The per-particle arrays of a `.vtp`"


def doc_table() -> dict[str, str]:
    """``{array: unit}`` from the doc's table (rows whose first cell is one `name`)."""
    text = DOC.read_text(encoding="utf-8")
    assert HEADING in text, f"{DOC}: no section {HEADING!r}"
    section = text.split(HEADING, 1)[1].split("\n#", 1)[0]
    rows = {}
    for line in section.splitlines():
        m = re.match(r"^\| `([^`]+)` \| ([^|]+) \| (.+) \|$", line.strip())
        if m:
            name, unit, meaning = m.group(1), m.group(2).strip(), m.group(3).strip()
            assert meaning, f"{DOC}: array {name} has no meaning"
            rows[name] = unit
    assert rows, f"{DOC}: the table under {HEADING!r} has no row"
    return rows


def test_the_view_units_are_the_doc_units():
    table = doc_table()
    for name, unit in pv.ARRAY_UNITS.items():
        assert name in table, f"{name} has a unit in ARRAY_UNITS but no row in {DOC.name}"
        assert table[name] == unit, f"{name}: {DOC.name} says {table[name]!r}, the view {unit!r}"
    for name in table:
        if name.startswith("<"):
            continue  # the pattern row (`<name>_input`)
        assert name in pv.ARRAY_UNITS, f"{name} documented but the view has no unit for it"


def test_every_stage_array_is_documented():
    from dsph_post.stages import registry
    from dsph_post.tracks import track_arrays

    table = doc_table()
    declared = [a for stage in registry().values() for a in stage.arrays] + list(track_arrays())
    missing = [a for a in declared if a not in table]
    assert not missing, f"stage arrays without a row in {DOC.name}: {missing}"


def test_bar_titles_carry_units():
    assert pv.bar_title("vorticity", None) == "vorticity [1/s]"
    assert pv.bar_title("Vor", "Y") == "Vor Y [1/s]"
    assert pv.bar_title("Vor_input", "Y") == "Vor_input Y [1/s]"
    assert pv.bar_title("disc_count", None) == "disc_count"
    assert pv.bar_title("movement_delta", None) == "movement_delta [m]"
    assert pv.bar_title("unknown_thing", None) == "unknown_thing"


@pytest.mark.slow
def test_a_run_writes_only_documented_arrays(tmp_path: Path):
    from dsph_post.batch import run_pipeline
    from dsph_post.io.vtp import read_vtp
    from dsph_post.outputs import open_output
    from dsph_post.settings import Settings
    from dsph_post.synth.rundir import write_run
    from dsph_post.synth.scenes import scene_sloshing

    run = write_run(scene_sloshing(dp=0.02, parts=3), tmp_path / "Case_out", formats=("bi4",))
    result = run_pipeline(run, tmp_path / "out", Settings())
    assert result.counts()["done"] == 3
    folder = open_output(tmp_path / "out")
    table = doc_table()
    written = set()
    for rec in folder.parts:
        _, arrays, fields = read_vtp(folder.vtp(rec))
        written |= set(arrays)
        assert set(fields) == {"TimeValue", "PartNumber"}
    undocumented = sorted(
        a for a in written if a not in table and not (a.endswith("_input") and a[:-6] in table)
    )
    assert not undocumented, f"arrays a run writes with no row in {DOC.name}: {undocumented}"
    # every stage the run made wrote its arrays (the check covers them all)
    assert set(folder.all_stage_arrays()) <= written
    assert {"acc", "wavelet_coeff", "region", "disc_parts"} <= written
