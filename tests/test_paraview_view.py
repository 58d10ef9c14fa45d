"""The view script is dsph_post/paraview_view.py below the settings dsph-post chose."""

from __future__ import annotations

from pathlib import Path

import dsph_post as dp
from dsph_post import paraview as pv

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data" / "CaseSloshing_out"


def _names(text: str) -> list[str]:
    ns: dict = {}
    exec(compile(text, "settings", "exec"), ns)
    return sorted(k for k in ns if k.isupper())


def test_the_written_script_is_the_template_with_its_settings(tmp_path: Path):
    dp.run(SAMPLE, tmp_path / "out", parts="1-2", stages=["discontinuities"])
    script = pv.write_view_script(tmp_path / "out", threshold="flagged")
    text = script.read_text(encoding="utf-8")
    template = pv.VIEW_TEMPLATE.read_text(encoding="utf-8")
    block, body = template.split(pv._END_OF_SETTINGS, 1)
    head, written_body = text.split("\nimport os\n", 1)
    assert "\nimport os\n" + written_body == body
    # the template's placeholders are exactly the settings written, so it runs as it is
    assert _names(head) == _names(block.split("# --- settings", 1)[1].split("\n", 1)[1])
    settings: dict = {}
    exec(compile(head, str(script), "exec"), settings)
    assert settings["THRESHOLD"] == ["disc_count", 1.0, None]
    assert settings["PARTS"] == [1, 2] and settings["CASE"] == "CaseSloshing"
