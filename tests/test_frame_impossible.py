"""Values no DualSPHysics run can hold are an error or a named warning, never analysed silently.

Issue 13: a VTK ``long`` Idp of 2^32 wrapped to 0, Type 259 read as 3, a density of 1e300
gave ``Press = inf`` and a numpy warning, Idp beyond the case's count and a 2D part whose y
is not constant were analysed as if real.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from dsph_post.errors import InputError
from dsph_post.frame import FLUID, CaseConstants, RawPart, build_frame


def consts(**kw) -> CaseConstants:
    base = dict(
        case_name="C",
        h=0.01,
        dp=0.01,
        b=1e5,
        gamma=7.0,
        rho0=1000.0,
        massfluid=0.1,
        massbound=0.1,
        casenfluid=4,
        data2d=True,
    )
    base.update(kw)
    return CaseConstants(**base)


def raw(**override) -> RawPart:
    arrays = {
        "idp": np.array([3, 1, 2, 0], dtype=np.int64),
        "pos": np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1], [1, 0, 1]], np.float32) * 0.01,
        "vel": np.zeros((4, 3), np.float32),
        "rho": np.full(4, 1000.0, np.float32),
    }
    arrays.update(override)
    return RawPart(Path("Part_0003.vtk"), {k: v for k, v in arrays.items() if v is not None})


def test_a_plausible_part_has_no_note():
    frame = build_frame(raw(), consts())
    assert frame.notes == []
    assert np.all(frame.ptype == FLUID)


def test_idp_beyond_32_bits_is_an_error_not_a_wrap():
    with pytest.raises(InputError, match=r"Part_0003.vtk.*beyond 2\^32 - 1"):
        build_frame(raw(idp=np.array([3, 1, 2, 2**32], np.int64)), consts())


def test_type_259_is_an_error_not_fluid():
    typ = np.array([3, 3, 259, 3], np.int32)
    with pytest.raises(InputError, match=r"'Type' has codes outside 0..3: \[259\]"):
        build_frame(raw(type=typ), consts())


def test_a_density_whose_pressure_overflows_is_an_error_without_numpy_warnings():
    rho = np.array([1000.0, 1e300, 1000.0, 1000.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InputError, match=r"pressure is\s+not finite \(first Idp 1"):
            build_frame(raw(rho=rho), consts())


def test_idp_beyond_the_case_count_is_a_named_warning():
    frame = build_frame(raw(idp=np.array([3, 1, 2, 9], np.int64)), consts())
    assert any("Idp >= the case's particle count 4" in n and "first 9" in n for n in frame.notes)


def test_2d_part_with_varying_y_is_a_named_warning():
    pos = raw().arrays["pos"].copy()
    pos[2, 1] = 0.5
    frame = build_frame(raw(pos=pos), consts())
    assert any("2D" in n and "y varies" in n for n in frame.notes)
    # the same positions in a 3D case are fine
    assert build_frame(raw(pos=pos), consts(data2d=False)).notes == []
    # a constant y other than 0 is fine in 2D
    pos[:, 1] = 0.25
    assert build_frame(raw(pos=pos), consts()).notes == []
