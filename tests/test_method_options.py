"""Options of one detector set while the other runs are named, not silently ignored.

``[discontinuities]`` holds the options of both methods (METHOD.md 3.1 ``step``, 3.2
``paper``); each reads its own. An option of the other method set explicitly gives one
warning per run, in the run's warnings and the manifest (not an error: users switch
``method`` to compare the two with the rest of the file unchanged).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from dsph_post.batch import run_pipeline
from dsph_post.cli import main
from dsph_post.settings import Settings, load_settings
from dsph_post.stages.discontinuities import DiscontinuityOptions
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import scene_pressure_step


def test_every_option_belongs_to_one_method():
    """A new option must say which method reads it (or the warning would miss it)."""
    keys = DiscontinuityOptions.METHOD_KEYS
    owned = [k for method in keys.values() for k in method]
    assert len(owned) == len(set(owned))
    fields = {f.name for f in dataclasses.fields(DiscontinuityOptions)}
    assert set(owned) | {"method"} == fields
    assert set(keys) == {"step", "paper"}


@pytest.mark.parametrize(
    "values, expected",
    [
        ({"method": "step", "q": 0.05}, ['q is read only by method = "paper"']),
        (
            {"q": 0.05, "sigma": "pooled", "level": 0.02},  # step: the default method
            ['q, sigma are read only by method = "paper"; this run uses method = "step"'],
        ),
        (
            {"method": "paper", "fit": "quadratic", "floor_factor": 0.0},
            ['fit, floor_factor are read only by method = "step"'],
        ),
        ({"method": "paper", "q": 0.05, "sigma": "pooled"}, []),
        ({"method": "step", "level": 0.05}, []),
        ({"method": "paper"}, []),
        # set to its default value: set all the same
        ({"method": "step", "q": 0.025}, ['q is read only by method = "paper"']),
    ],
)
def test_the_warning_names_the_options_and_their_method(values, expected):
    settings = Settings().update({"discontinuities": values})
    got = settings.warnings()
    assert len(got) == len(expected)
    for text, want in zip(got, expected, strict=True):
        assert want in text and text.startswith("[discontinuities] ")


def test_options_set_in_code_count_too():
    """An attribute changed on a Settings object (not through update) is set as well."""
    settings = Settings()
    settings.discontinuities.max_spikes = 0
    settings.discontinuities.method = "paper"
    (text,) = settings.warnings()
    assert 'max_spikes is read only by method = "step"' in text
    assert settings.warnings(["neighbours"]) == []  # the stage does not run: not asked


def test_settings_file_warning(tmp_path: Path):
    path = tmp_path / "s.toml"
    path.write_text('[discontinuities]\nmethod = "paper"\nspike_k = 4.0\n', encoding="utf-8")
    (text,) = load_settings(path).warnings()
    assert 'spike_k is read only by method = "step"' in text
    assert "ignores it" in text


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    scene = scene_pressure_step(dp=0.02, parts=2, seed=1)
    return write_run(scene, tmp_path_factory.mktemp("method") / "run", formats=("bi4",))


def test_once_per_run_in_the_manifest_and_on_stderr(tiny_run: Path, tmp_path: Path):
    settings = tmp_path / "s.toml"
    settings.write_text("[discontinuities]\nq = 0.05\n", encoding="utf-8")
    out = tmp_path / "out"
    res = CliRunner().invoke(
        main,
        ["run", str(tiny_run), "-o", str(out), "--settings", str(settings)],
        catch_exceptions=False,
    )
    assert res.exit_code == 0, res.output
    lines = [w for w in res.output.splitlines() if "read only by method" in w]
    assert len(lines) == 1 and lines[0].startswith("dsph-post: warning: [discontinuities] q ")
    manifest = json.loads((out / "manifest.json").read_text())
    hits = [w for w in manifest["warnings"] if "read only by method" in w]
    assert len(hits) == 1 and len([p for p in manifest["parts"] if p["status"] == "done"]) == 2


def test_no_warning_without_the_stage_or_the_option(tiny_run: Path, tmp_path: Path):
    plain = run_pipeline(tiny_run, tmp_path / "a", requests=["discontinuities"], parts="0")
    assert not [w for w in plain.warnings if "read only by method" in w]
    settings = Settings().update({"discontinuities": {"q": 0.05}})
    other = run_pipeline(tiny_run, tmp_path / "b", settings, requests=["neighbours"], parts="0")
    assert not [w for w in other.warnings if "read only by method" in w]


def test_analyse_notes_it(tiny_run: Path):
    import dsph_post as dp

    result = dp.analyse(
        tiny_run, ["disc_count"], part=0, discontinuities={"fit": "quadratic", "method": "paper"}
    )
    assert [n for n in result.notes if 'fit is read only by method = "step"' in n]
    given = Settings().update({"discontinuities": {"q": 0.025}})  # the default, but set
    copied = dp.analyse(tiny_run, ["disc_count"], part=0, settings=given)
    assert [n for n in copied.notes if 'q is read only by method = "paper"' in n]
    plain = dp.analyse(tiny_run, ["disc_count"], part=0, settings=Settings())
    assert not [n for n in plain.notes if "read only by method" in n]
