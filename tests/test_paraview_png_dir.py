"""``paraview --png`` naming a file, or a folder that cannot be made: one clear line."""

from __future__ import annotations

from pathlib import Path

import pytest

from dsph_post.errors import InputError
from dsph_post.paraview import run_view_script


def test_png_naming_a_file_is_refused_before_pvbatch(tmp_path: Path):
    script = tmp_path / "view.py"
    script.write_text("raise SystemExit(1)\n")  # never run: the check comes first
    target = tmp_path / "shots"
    target.write_text("not a folder")
    with pytest.raises(InputError) as err:
        run_view_script(script, png_dir=target)
    assert str(err.value) == f"{target}: --png names a file: give the folder the PNGs go to"
    blocked = target / "below"  # its parent is a file
    with pytest.raises(InputError) as err:
        run_view_script(script, png_dir=blocked)
    assert (
        str(err.value).startswith(f"{blocked}: ")
        and "tmp" not in str(err.value)[len(str(blocked)) :]
    )
