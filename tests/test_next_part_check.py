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
