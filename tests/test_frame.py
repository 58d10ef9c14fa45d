"""The frame model: validation shared by every reader, EOS pressure, masses and types."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dsph_post.errors import InputError
from dsph_post.frame import FIXED, FLOATING, FLUID, MOVING, RawPart, build_frame
from dsph_post.io import read_frame
from dsph_post.io.casexml import read_case_xml
from dsph_post.synth.signals import sod_pressure, sod_star_state


def raw(n: int = 4, **override) -> RawPart:
    arrays = {
        "idp": np.array([3, 1, 2, 0][:n], dtype=np.uint32),
        "pos": np.arange(3 * n, dtype=np.float32).reshape(n, 3),
        "vel": np.zeros((n, 3), np.float32),
        "rho": np.full(n, 1000.0, np.float32),
        "type": np.full(n, FLUID, np.uint8),
        "mass": np.full(n, 0.4, np.float32),
        "press": np.zeros(n, np.float32),
    }
    arrays.update(override)
    return RawPart(Path("Part_0007.vtk"), {k: v for k, v in arrays.items() if v is not None})


def test_sorted_by_idp_with_every_array_following():
    r = raw(Vor=np.arange(12, dtype=np.float32).reshape(4, 3))
    f = build_frame(r)
    assert list(f.idp) == [0, 1, 2, 3]
    # Idp 0 was the last row: its position and extra array moved with it
    assert list(f.pos[0]) == [9.0, 10.0, 11.0]
    assert list(f.extra["Vor"][0]) == [9.0, 10.0, 11.0]
    assert f.pos.dtype == np.float64


@pytest.mark.parametrize(
    "override, match",
    [
        ({"idp": None}, "no Idp array"),
        ({"rho": None}, r"no density \(Rhop\)"),
        ({"vel": None}, r"no velocity \(Vel\)"),
        ({"rho": np.array([1000, 0, 1000, 1000], np.float32)}, "zero or negative density"),
        ({"rho": np.array([1000, np.nan, 1000, 1000], np.float32)}, "'Rhop' has 1 particle"),
        ({"pos": np.full((4, 3), np.inf)}, "'Pos' has 4 particle"),
        ({"idp": np.array([1, 1, 2, 3], np.uint32)}, "duplicate Idp"),
        ({"idp": np.array([0.0, 1, 2, 3])}, "non-integer"),
        ({"rho": np.ones(3, np.float32)}, "'Rhop' has 3 values, expected 4"),
        ({"type": np.full(4, 7, np.uint8)}, "codes outside 0..3"),
        ({"mass": np.zeros(4, np.float32)}, "'Mass' has zero or negative"),
        ({"Ace": np.zeros((3, 3))}, "'Ace' has 3 rows, expected 4"),
    ],
)
def test_bad_values_are_named_with_the_file(override, match):
    with pytest.raises(InputError, match=match) as info:
        build_frame(raw(**override))
    assert "Part_0007.vtk" in str(info.value)


def test_empty_part():
    empty = RawPart(
        Path("e.vtk"),
        {"idp": np.zeros(0, np.uint32), "pos": np.zeros((0, 3)), "rho": np.zeros(0)},
    )
    with pytest.raises(InputError, match="no particles"):
        build_frame(empty)


def test_without_constants_missing_values_are_errors():
    with pytest.raises(InputError, match="no Press array and no case constants"):
        build_frame(raw(press=None))
    with pytest.raises(InputError, match="no Type array"):
        build_frame(raw(type=None))


def test_types_masses_and_pressure_from_constants(run2d: Path):
    c = read_case_xml(run2d / "CaseOpenFtMove.xml")
    idp = np.array([0, 150, 151, 194, 195, 332, 333, 7700], dtype=np.uint32)
    assert (
        list(c.type_from_idp(idp)) == [FIXED, FIXED, MOVING, MOVING] + [FLOATING] * 2 + [FLUID] * 2
    )
    n = idp.size
    r = RawPart(
        Path("x.bi4"),
        {
            "idp": idp,
            "pos": np.zeros((n, 3)) + np.arange(n)[:, None],
            "vel": np.zeros((n, 3)),
            "rho": np.full(n, 1010.0),
        },
    )
    f = build_frame(r, c)
    assert f.press_source == "eos" and f.mass_source == "constants"
    np.testing.assert_allclose(f.press, c.b * ((1010.0 / 1000.0) ** 7 - 1.0))
    np.testing.assert_array_equal(f.mass, np.full(n, 0.4))  # masspart 0.4 for floating too
    assert list(f.mk) == [10, 10, 11, 11, 12, 14, 1, 1]


def test_partvtk_press_is_the_equation_of_state(allvars: Path, run2d: Path):
    """PartVTK's Press is B ((rho/rho0)^gamma - 1) of its Rhop, rounded to float32.

    The bound is half a float32 ulp of the stored value: 1e-3 Pa is finer than float32
    resolves above 16 kPa (the largest pressure here is 35 kPa, half an ulp 1.95e-3 Pa).
    """
    c = read_case_xml(run2d / "CaseOpenFtMove.xml")
    f = read_frame(allvars / "vtkAll_0050.vtk", c)
    assert f.press_source == "file"
    eos = c.eos_pressure(f.rho)
    diff = np.abs(f.press - eos)
    half_ulp = 0.5 * np.spacing(np.abs(f.press).astype(np.float32)).astype(np.float64)
    assert np.all(diff <= half_ulp * (1 + 1e-6))
    assert diff.max() < 1.2e-3
    small = np.abs(f.press) < 8192  # where float32 resolves 1e-3 Pa
    assert diff[small].max() < 1e-3
    assert not f.notes, "no disagreement warning for agreeing pressure"


def test_disagreeing_pressure_is_warned_not_replaced(allvars: Path, run2d: Path):
    c = read_case_xml(run2d / "CaseOpenFtMove.xml")
    r = raw()
    r.arrays["press"] = np.full(4, 5.0e4, np.float32)
    f = build_frame(r, c)
    assert f.press[0] == 5.0e4
    assert any("differs from the equation of state" in n for n in f.notes)


def test_sod_exact_solution():
    """Toro's standard Sod problem: p* = 0.30313, shock at x = 0.8504 at t = 0.2."""
    p_star, _ = sod_star_state()
    assert p_star == pytest.approx(0.30313, abs=5e-6)
    x = np.linspace(0, 1, 100001)
    p = sod_pressure(x, t=0.2)
    assert p[0] == pytest.approx(1.0) and p[-1] == pytest.approx(0.1)
    shock = x[np.flatnonzero(np.abs(np.diff(p)) > 0.1)[-1]]
    assert shock == pytest.approx(0.8504, abs=2e-4)
    plateau = p[(x > 0.6) & (x < 0.8)]
    np.testing.assert_allclose(plateau, p_star, rtol=1e-9)


def test_types_disagreeing_with_the_case_are_noted(allvars: Path, run2d: Path, run3d: Path):
    right = read_case_xml(run2d / "CaseOpenFtMove.xml")
    assert not read_frame(allvars / "vtkAll_0050.vtk", right).notes
    wrong = read_case_xml(run3d / "CasePendulum.xml")
    notes = read_frame(allvars / "vtkAll_0050.vtk", wrong).notes
    assert any("disagrees with the Idp ranges" in n for n in notes)


def test_nan_in_an_extra_array_is_noted():
    vor = np.zeros((4, 3), np.float32)
    vor[2, 1] = np.nan
    f = build_frame(raw(Vor=vor))
    assert any("'Vor' has NaN or infinite values for 1 particle" in n for n in f.notes)


def _at_rest_constants():
    from dsph_post.frame import CaseConstants

    return CaseConstants("Rest", h=0.01, dp=0.005, b=1.3e5, gamma=7.0, rho0=1000.0,
                         massfluid=0.025, massbound=0.025)  # fmt: skip


def test_eos_note_at_rest_is_in_pascal_not_relative_to_zero():
    """rho = rho0 gives p_eos = 0: the note compares in Pa, never by a 1e-12 Pa floor."""
    from dsph_post.frame import EOS_SCALE_FLOOR, EOS_TOLERANCE

    c = _at_rest_constants()
    tol = EOS_TOLERANCE * EOS_SCALE_FLOOR * c.b  # 0.13 Pa
    f = build_frame(raw(press=np.full(4, 3.0, np.float32)), c)
    (note,) = [n for n in f.notes if "equation of state" in n]
    assert "by up to 3 Pa where the equation of state gives at most 0 Pa" in note
    assert "B = 1.3e+05 Pa" in note and "e+50" not in note and "e+1" not in note
    quiet = build_frame(raw(press=np.full(4, 0.5 * tol, np.float32)), c)
    assert not [n for n in quiet.notes if "equation of state" in n]


def test_eos_note_relative_where_the_reference_pressure_is_not_zero():
    c = _at_rest_constants()
    rho = np.array([1000.0, 1001.0, 1002.0, 1003.0], np.float32)
    eos = c.eos_pressure(rho)  # up to 2,7e3 Pa, above the floor 130 Pa
    off = (eos * (1 + 2e-3)).astype(np.float32)
    f = build_frame(raw(rho=rho, press=off), c)
    (note,) = [n for n in f.notes if "equation of state" in n]
    assert "by up to 2.00e-03 (relative to max |p| = " in note
    good = build_frame(raw(rho=rho, press=eos.astype(np.float32)), c)
    assert not [n for n in good.notes if "equation of state" in n]
