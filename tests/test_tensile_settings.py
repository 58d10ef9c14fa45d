"""The tensile correction with a kernel that is not the cubic spline: refused before any part."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from dsph_post.cli import EXIT_BAD_INPUT, main
from dsph_post.errors import SettingsError
from dsph_post.settings import load_settings


def test_tensile_with_wendland_named_is_refused_with_the_file(tmp_path: Path):
    path = tmp_path / "s.toml"
    path.write_text('[movement]\ntensile = true\n[kernel]\nname = "wendland"\n')
    with pytest.raises(SettingsError) as err:
        load_settings(path)
    text = str(err.value)
    assert text.startswith(f"{path}:") and "movement.tensile" in text and "wendland" in text
    path.write_text('[movement]\ntensile = true\n[kernel]\nname = "cubic"\n')
    assert load_settings(path).movement.tensile


def test_tensile_with_the_case_s_wendland_is_refused_before_any_part_is_read(
    run2d: Path, tmp_path: Path, monkeypatch
):
    import dsph_post.io.discover as discover

    def no_read(*args, **kwargs):  # pragma: no cover - the refusal comes first
        raise AssertionError("a part was read")

    monkeypatch.setattr(discover.RunDir, "load", no_read)
    path = tmp_path / "s.toml"
    path.write_text("[movement]\ntensile = true\n")
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["run", str(run2d), "-o", str(out), "--settings", str(path)])
    assert res.exit_code == EXIT_BAD_INPUT, res.output
    assert "movement.tensile" in res.output and "wendland" in res.output
    assert "CaseOpenFtMove.xml" in res.output and "Traceback" not in res.output
    assert not (out / "manifest.json").exists()
    # without the movement stage the option is not used
    from dsph_post.batch.run import check_tensile
    from dsph_post.stages import plan

    run = discover.discover(run2d)
    check_tensile(run, load_settings(path), plan(["discontinuities"]))
    with pytest.raises(SettingsError):
        check_tensile(run, load_settings(path), plan(["movement"]))
