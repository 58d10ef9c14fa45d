"""Movement says when the next part's Idp do not follow the particles (issue 27 item 14)."""

from __future__ import annotations

import numpy as np

from dsph_post.settings import Settings
from dsph_post.stages import PartContext
from dsph_post.stages.movement import next_part_note
from dsph_post.synth.scenes import SCENES
from dsph_post.timeline import FramesTimeline


def test_a_next_part_whose_idp_do_not_follow_the_particles_is_said(run2d):
    from dsph_post.io.discover import discover

    run = discover(run2d, source="bi4")
    frames = [run.load(run.parts[k]) for k in (0, 1)]
    ctx = PartContext(frames[0], run.constants, Settings(), timeline=FramesTimeline(frames, 0))
    dt = frames[1].time - frames[0].time
    idp, pos = frames[1].idp, frames[1].pos
    assert next_part_note(ctx, dt, (idp, pos), 1) == ""
    shuffled = pos[np.random.default_rng(1).permutation(pos.shape[0])]  # Idp relabelled
    note = next_part_note(ctx, dt, (idp, shuffled), 1)
    assert "Idp do not follow the particles" in note and "next part 1" in note


def test_the_synthetic_scene_as_written_passes():
    scene = SCENES["sloshing"](dp=0.008, parts=2, seed=1)
    f0, f1 = scene.frames
    ctx = PartContext(f0, scene.constants, Settings(), timeline=FramesTimeline(scene.frames, 0))
    assert next_part_note(ctx, f1.time - f0.time, (f1.idp, f1.pos), 1) == ""


def _tank_pair(dsph_data, part: int, source: str):
    """Part ``part`` of the dp 0.004 tank as the batch reads it, and its next part's arrays."""
    from dsph_post.io.discover import discover
    from dsph_post.timeline import RunTimeline

    run = discover(dsph_data / "v5.4-CaseSloshingMotion_dp0.004_out", source=source)
    entry = run.entry(part)
    timeline = RunTimeline(run, entry)
    nxt = timeline.adjacent(+1)
    ctx = PartContext(run.load(entry), run.constants, Settings(), timeline=timeline)
    return ctx, timeline.time(nxt) - entry.time, timeline.positions(nxt), nxt


def test_honest_parts_at_the_sloshings_peak_speed_are_not_said(dsph_data):
    # the false alarm of the earlier check: PartVTK parts 67-76 (median |d| over
    # |v| dt + |g| dt^2/2 + h up to 0.527, above its 0.5), and bi4 part 70 with its next
    # PartVTK part (0.524), particles moving about their velocity
    for part, source in ((67, "partvtk"), (73, "partvtk"), (76, "partvtk"), (70, "bi4")):
        ctx, dt, nxt, number = _tank_pair(dsph_data, part, source)
        assert next_part_note(ctx, dt, nxt, number) == "", (part, source)


def test_a_permuted_or_foreign_next_part_of_the_tank_is_said(dsph_data, run2d):
    from dsph_post.io.discover import discover

    for part, source in ((73, "partvtk"), (70, "bi4")):
        ctx, dt, (idp, pos), number = _tank_pair(dsph_data, part, source)
        permuted = pos[np.random.default_rng(2).permutation(pos.shape[0])]
        assert "Idp do not follow the particles" in next_part_note(ctx, dt, (idp, permuted), 74)
        reversed_ = pos[::-1]
        assert "Idp do not follow the particles" in next_part_note(ctx, dt, (idp, reversed_), 74)
    other = discover(dsph_data / "v5.4-CaseSloshingMotion_dp0.002_out")
    frame = other.load(other.entry(70), merge=False)  # another run's part, matched by Idp
    note = next_part_note(ctx, dt, (frame.idp, frame.pos), 71)
    assert "Idp do not follow the particles" in note and "next part 71" in note


def test_parts_too_far_apart_for_the_test_are_not_said(dsph_data):
    # the PartVTK CSV parts 0, 50 and 100 are 1 s apart: a particle may be anywhere in the
    # tank, so neither the honest nor a permuted next part is said
    from dsph_post.io.discover import discover

    run = discover(dsph_data / "v5.4-CaseSloshingMotion_dp0.004_out", source="partcsv")
    f0, f1 = (run.load(run.entry(k)) for k in (50, 100))
    ctx = PartContext(f0, run.constants, Settings(), timeline=None)
    dt = f1.time - f0.time
    assert dt > 0.9
    assert next_part_note(ctx, dt, (f1.idp, f1.pos), 100) == ""
