"""The stage registry: stages own their options and declare their arrays and stats."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dsph_post.errors import SettingsError
from dsph_post.settings import BATCH_SECTIONS, Settings
from dsph_post.stages import PartContext, Stage, StageOutput, _check_output, plan, registry
from dsph_post.stages.discontinuities import DiscontinuityOptions


def test_every_stage_with_options_has_a_settings_section():
    settings = Settings()
    for name, stage in registry().items():
        if stage.options is not None:
            section = getattr(settings, name)
            assert isinstance(section, stage.options)
            assert dataclasses.is_dataclass(section)
    assert isinstance(settings.discontinuities, DiscontinuityOptions)
    assert list(settings.sections())[: len(BATCH_SECTIONS)] == list(BATCH_SECTIONS)


def test_stage_section_update_and_validation():
    settings = Settings().update({"discontinuities": {"q": 0.05}})
    assert settings.discontinuities.q == 0.05
    assert settings.to_dict()["discontinuities"]["q"] == 0.05
    with pytest.raises(SettingsError, match="unknown section \\[vorticty\\]"):
        Settings().update({"vorticty": {"corrected": True}})
    with pytest.raises(SettingsError, match="discontinuities.q must be a number"):
        Settings().update({"discontinuities": {"q": "high"}})
    bad = Settings().update({"discontinuities": {"sigma": "global"}})
    with pytest.raises(SettingsError, match="discontinuities.sigma must be one of"):
        bad.validate()


def test_fingerprint_covers_only_the_stages_that_run():
    a, b = Settings(), Settings().update({"discontinuities": {"q": 0.05}})
    assert a.fingerprint(["neighbours"]) == b.fingerprint(["neighbours"])
    assert a.fingerprint(["neighbours", "discontinuities"]) != b.fingerprint(
        ["neighbours", "discontinuities"]
    )
    assert a.fingerprint() != b.fingerprint()
    c = Settings()
    c.run.jobs = 2
    assert a.fingerprint() == c.fingerprint()


def test_settings_sections_are_independent_copies():
    a, b = Settings(), Settings()
    a.discontinuities.q = 0.3
    assert b.discontinuities.q == 0.025


def test_plan_is_ordered_by_dependencies():
    names = [s.name for s in plan(None)]
    for stage in plan(None):
        for need in stage.needs:
            assert names.index(need) < names.index(stage.name)


def _stage(arrays=("a",), stats=()):
    return Stage(name="x", needs=(), arrays=arrays, run=lambda ctx: None, stats=stats)


def test_a_stage_must_return_what_it_declares():
    _check_output(_stage(), StageOutput(arrays={"a": np.zeros(4)}), 4)
    with pytest.raises(RuntimeError, match="declares"):
        _check_output(_stage(), StageOutput(arrays={"b": np.zeros(4)}), 4)
    with pytest.raises(RuntimeError, match="shape"):
        _check_output(_stage(), StageOutput(arrays={"a": np.zeros(3)}), 4)
    with pytest.raises(RuntimeError, match="undeclared stats"):
        _check_output(_stage(), StageOutput(arrays={"a": np.zeros(4)}, stats={"s": 1}), 4)


def test_declared_stats_cover_what_the_stages_return(tmp_path):
    from dsph_post.stages import run_stages
    from dsph_post.synth.scenes import SCENES

    scene = SCENES["hydrostatic"](dp=0.02, parts=1, seed=0)
    ctx = run_stages(PartContext(scene.frames[0], scene.constants, Settings()), plan(None))
    declared = {s for stage in plan(None) for s in stage.stats}
    assert set(ctx.stats) <= declared


def test_threshold_selections_come_from_the_stages():
    from dsph_post.stages import thresholds

    known = thresholds()
    assert known == {"flagged": ("disc_count", 1.0, None), "coherent": ("coherent", 1.0, 1.0)}
    for stage in registry().values():
        for name, array, _, _ in stage.thresholds:
            assert array in stage.arrays, (stage.name, name)
