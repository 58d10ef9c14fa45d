"""The library functions and the stages agree on every option default (issue 23 item 6)."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from dsph_post.sph import operators
from dsph_post.stages.coherent import CoherentOptions
from dsph_post.stages.movement import MovementOptions
from dsph_post.wavelets import threshold

#: (function, its keyword -> the option of the stage's options class, options class)
PAIRS = [
    (threshold.coherent_vorticity, {}, CoherentOptions),
    (threshold.iterative_threshold, {}, CoherentOptions),
    (operators.segment_acceleration, {}, MovementOptions),
]


#: Options whose API default is None on purpose: ``wavelet=None`` is the transform's own
#: wavelet (sym3 on the grid, the stage's default; haar, the only one, scattered), below.
BY_TRANSFORM = {"wavelet"}


def _stage_defaults(options) -> dict:
    return {f.name: f.default for f in dataclasses.fields(options)}


@pytest.mark.parametrize("func, rename, options", PAIRS, ids=lambda v: getattr(v, "__name__", ""))
def test_every_shared_option_has_one_default(func, rename, options):
    stage = _stage_defaults(options)
    shared = 0
    for name, param in inspect.signature(func).parameters.items():
        key = rename.get(name, name)
        if key not in stage or key in BY_TRANSFORM or param.default is inspect.Parameter.empty:
            continue
        shared += 1
        assert param.default == stage[key], (
            f"{func.__name__}({name}={param.default!r}) but the stage's "
            f"{options.__name__}.{key} = {stage[key]!r}"
        )
    assert shared >= 2  # the comparison compared something


def test_the_grid_keeps_the_occupied_details_by_default_in_both():
    assert (
        inspect.signature(threshold.coherent_vorticity).parameters["grid_details"].default
        == (CoherentOptions().grid_details)
        == "occupied"
    )


def test_wavelet_default_is_the_stage_s_for_each_transform():
    # the stage passes its wavelet to the grid only; the API's None means sym3 there
    from dsph_post.wavelets.grid import WAVELET

    assert CoherentOptions().wavelet == WAVELET
    assert inspect.signature(threshold.coherent_vorticity).parameters["wavelet"].default is None
