"""Settings profiles (``dsph-post run --profile``, ``dp.run(..., profile=)``; issue 12 item 2).

The ``fast`` profile must leave the discontinuity flags of the real runs (nearly) as they
are: fewer than 1% of the fluid particles may change ``disc_count > 0``. Its speed is a
benchmark's business (``python -m benchmarks tradeoffs``), not a test's.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import dsph_post as dp
from dsph_post.cli import main
from dsph_post.errors import SettingsError
from dsph_post.settings import PROFILES, Settings, load_settings


@pytest.mark.parametrize("part", [10, 20])
def test_fast_profile_changes_under_one_percent_of_the_flags(run2d: Path, part: int):
    run = dp.open_run(run2d, source="bi4")
    default = dp.analyse(run, part=part)
    fast = dp.analyse(run, part=part, profile="fast")
    assert fast.settings.to_dict() != default.settings.to_dict(), "the profile changes settings"
    fluid = default.part.fluid
    before, after = default.arrays["disc_count"][fluid] > 0, fast.arrays["disc_count"][fluid] > 0
    assert before.sum() > 50, "a part with flags to compare"
    changed = np.count_nonzero(before != after)
    assert changed < 0.01 * fluid.sum(), f"{changed} of {fluid.sum()} flags changed"


def test_fast_profile_real_sloshing_part(dsph_data: Path):
    run = dp.open_run(dsph_data / "v5.4-CaseSloshingMotion_dp0.004_out", source="bi4")
    default = dp.analyse(run, part=50, stages="disc_count")
    fast = dp.analyse(run, part=50, stages="disc_count", profile="fast")
    fluid = default.part.fluid
    changed = np.count_nonzero(
        (default.arrays["disc_count"][fluid] > 0) != (fast.arrays["disc_count"][fluid] > 0)
    )
    assert changed < 0.01 * fluid.sum()


def _manifest(out: Path) -> dict:
    return json.loads((out / "manifest.json").read_text())


def test_profile_values_are_in_the_manifest(run2d: Path, tmp_path: Path):
    out = tmp_path / "fast"
    dp.run(run2d, out, parts="3", stages="coherent", profile="fast")
    settings = _manifest(out)["settings"]
    for section, table in PROFILES["fast"].items():
        for key, value in table.items():
            assert settings[section][key] == value


def test_cli_profile_under_the_settings_file(run2d: Path, tmp_path: Path):
    """``--profile`` sets the values, and a settings file still overrides them."""
    runner = CliRunner()
    out = tmp_path / "cli"
    args = ["run", str(run2d), "-o", str(out), "--parts", "3", "--stages", "coherent"]
    res = runner.invoke(main, [*args, "--profile", "fast"])
    assert res.exit_code == 0, res.output
    assert _manifest(out)["settings"]["coherent"]["transform"] == "grid"
    toml = tmp_path / "s.toml"
    toml.write_text('[coherent]\ntransform = "scattered"\n')
    res = runner.invoke(main, [*args, "--profile", "fast", "--settings", str(toml), "--force"])
    assert res.exit_code == 0, res.output
    assert _manifest(out)["settings"]["coherent"]["transform"] == "scattered"
    res = runner.invoke(main, [*args, "--profile", "nope"])
    assert res.exit_code == 2 and "nope" in res.output


def test_profile_errors(tmp_path: Path):
    with pytest.raises(SettingsError, match="unknown profile 'nope'"):
        load_settings(profile="nope")
    with pytest.raises(SettingsError, match="Settings object"):
        dp.run(tmp_path / "no_run", tmp_path / "out", settings=Settings(), profile="fast")
    assert not (tmp_path / "out").exists()
    assert load_settings(profile="fast").coherent.transform == "grid"
    assert load_settings().coherent.transform == "scattered"
