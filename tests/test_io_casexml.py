"""Case XML: the real generated cases, the definitions, a writer round trip, bad input."""

from __future__ import annotations

import dataclasses
import math

import pytest

from dsph_post.errors import InputError
from dsph_post.frame import FIXED, FLOATING, FLUID, MOVING, CaseConstants, MkBlock
from dsph_post.io import bi4, casexml

# The head stores the solver's single-precision h, B and masses in double slots.
F32 = 1e-7


def test_real_2d_case(run2d):
    c = casexml.read_case_xml(run2d / "CaseOpenFtMove.xml")
    assert c.case_name == "CaseOpenFtMove"
    assert (c.casenfixed, c.casenmoving, c.casenfloat, c.casenfluid) == (151, 44, 138, 7368)
    assert c.kernel == 2 and c.visco == 0.02 and c.time_out == 0.01 and c.dp == 0.02
    assert c.data2d and c.gravity == (0.0, 0.0, -9.81)
    floats = [b for b in c.mk_blocks if b.ptype == FLOATING]
    assert [b.masspart for b in floats] == [0.4, 0.4, 0.4]
    assert [(b.mk, b.begin, b.count) for b in floats] == [
        (12, 195, 36),
        (13, 231, 66),
        (14, 297, 36),
    ]
    # Run.out: PeriodicXinc=(-3.02,0,0): particles span 3.0 m, the period is 3.0 + dp.
    assert len(c.periodic) == 1
    assert c.periodic[0] == pytest.approx((-3.02, 0.0, 0.0), abs=1e-12)
    assert c.domain_min == (0.0, 0.0, 0.0) and c.domain_max == (3.0, 0.0, 1.0)


@pytest.mark.parametrize(
    "run, name",
    [("v5.0-CaseOpenFtMove_out", "CaseOpenFtMove"), ("v5.0-CasePendulum_out-3d", "CasePendulum")],
)
def test_xml_and_head_agree(dsph_data, run, name):
    x = casexml.read_case_xml(dsph_data / run / f"{name}.xml")
    h = bi4.read_head(dsph_data / run / "data" / "Part_Head.ibi4")
    for f in ("dp", "gamma", "rho0", "visco", "visco_bound_factor", "gravity", "data2d"):
        assert getattr(x, f) == getattr(h, f), f
    for f in ("h", "b", "massbound", "massfluid"):
        assert getattr(x, f) == pytest.approx(getattr(h, f), rel=F32), f
    for f in ("casenfixed", "casenmoving", "casenfloat", "casenfluid", "case_name", "data2d_posy"):
        assert getattr(x, f) == getattr(h, f), f
    # The period rule reproduces the head's PeriXinc bit for bit (-3.0199999999999996 in 2D).
    assert x.periodic == h.periodic
    assert x.domain_min == pytest.approx(h.domain_min) and x.domain_max == pytest.approx(
        h.domain_max
    )
    strip = [(b.mk, b.ptype, b.begin, b.count, b.mkbound, b.mkfluid) for b in x.mk_blocks]
    assert strip == [(b.mk, b.ptype, b.begin, b.count, b.mkbound, b.mkfluid) for b in h.mk_blocks]


def test_case_definition_is_refused(dsph_data):
    with pytest.raises(InputError, match="GenCase") as err:
        casexml.read_case_xml(dsph_data / "cases" / "CaseSloshingMotion_Def.xml")
    assert "execution/constants" in str(err.value) and "CaseSloshingMotion_Def.xml" in str(
        err.value
    )


def _constants(**kw):
    base = dict(
        case_name="Tank",
        h=0.0026,
        dp=0.002,
        b=12345.678,
        gamma=7.0,
        rho0=1000.0,
        massfluid=4e-3,
        massbound=4e-3,
        gravity=(0.1, 0.0, -9.81),
        visco=0.05,
        visco_bound_factor=0.0,
        visco_treatment=1,
        kernel=1,
        data2d=True,
        data2d_posy=0.25,
        casenfixed=5,
        casenmoving=2,
        casenfloat=3,
        casenfluid=7,
        mk_blocks=(
            MkBlock(mk=10, ptype=FIXED, begin=0, count=5, mkbound=0),
            MkBlock(mk=11, ptype=MOVING, begin=5, count=2, mkbound=1),
            MkBlock(mk=12, ptype=FLOATING, begin=7, count=3, mkbound=2, masspart=0.0031),
            MkBlock(mk=1, ptype=FLUID, begin=10, count=7, mkfluid=0),
        ),
        time_out=0.02,
        domain_min=(-0.45, 0.25, 0.0),
        domain_max=(0.45, 0.25, 0.508),
    )
    base.update(kw)
    return CaseConstants(**base)


def test_write_read_round_trip(tmp_path):
    per = casexml.period_vector("x", (-0.45, 0.25, 0.0), (0.45, 0.25, 0.508), 0.002, (0.0, 0.1))
    assert per[0] == pytest.approx(-0.902) and per[2] == 0.1
    c = _constants(periodic=(per,))
    p = tmp_path / "Tank.xml"
    casexml.write_case_xml(p, c)
    back = casexml.read_case_xml(p)
    for f in dataclasses.fields(c):
        if f.name != "source":
            assert getattr(back, f.name) == getattr(c, f.name), f.name
    assert [x.name for x in tmp_path.iterdir()] == ["Tank.xml"]


def test_write_without_blocks_keeps_counts(tmp_path):
    c = _constants(mk_blocks=(), domain_min=None, domain_max=None, time_out=None)
    casexml.write_case_xml(tmp_path / "Tank.xml", c)
    back = casexml.read_case_xml(tmp_path / "Tank.xml")
    assert (back.casenfixed, back.casenmoving, back.casenfloat, back.casenfluid) == (5, 2, 3, 7)
    assert back.domain_min is None and back.time_out is None


def test_writer_refuses_an_inconsistent_period(tmp_path):
    with pytest.raises(ValueError, match="period_vector"):
        casexml.write_case_xml(tmp_path / "Tank.xml", _constants(periodic=((-1.0, 0.0, 0.0),)))


GOOD = """<case><execution>
<parameters><parameter key="Visco" value="0.01"/>{extra}</parameters>
<particles np="3"><fixed mk="10" mkbound="0" begin="0" count="1"/>
<fluid mk="1" mkfluid="0" begin="1" count="2"/></particles>
<constants><gravity x="0" y="0" z="-9.81"/><gamma value="7"/><rhop0 value="1000"/>
<dp value="{dp}"/><h value="0.01"/><b value="1000"/><massbound value="1"/><massfluid value="1"/>
</constants></execution></case>"""


@pytest.mark.parametrize(
    "text, message",
    [
        ("<case><execution>", "not valid XML"),
        ("<other/>", "root element <other>"),
        (GOOD.format(extra="", dp="abc"), "'value' is 'abc'"),
        (GOOD.format(extra="", dp="nan"), "'value' is nan"),
        (GOOD.replace('np="3"', 'np="4"'), "blocks hold 3"),
        (GOOD.format(extra="", dp="0.01").replace('begin="1"', 'begin="2"'), "expected 1"),
        (GOOD.format(extra='<parameter key="Kernel" value="3"/>', dp="0.01"), "Kernel is 3"),
        (
            GOOD.format(extra='<parameter key="XPeriodicIncY" value="0"/>', dp="0.01"),
            "particle limits",
        ),
        (GOOD.format(extra="", dp="0.01").replace("<h value", "<hh value"), "no <h>"),
    ],
)
def test_bad_xml(tmp_path, text, message):
    if "{" in text:
        text = text.format(extra="", dp="0.01")
    p = tmp_path / "Bad.xml"
    p.write_text(text)
    with pytest.raises(InputError, match=message) as err:
        casexml.read_case_xml(p)
    assert "Bad.xml" in str(err.value)


def test_minimal_xml_defaults(tmp_path):
    p = tmp_path / "Mini.xml"
    p.write_text(GOOD.format(extra="", dp="0.01"))
    c = casexml.read_case_xml(p)
    assert c.case_name == "Mini" and c.kernel == 2 and c.visco_bound_factor == 1.0
    assert c.casenfixed == 1 and c.casenfluid == 2 and not c.data2d
    assert c.cs0 == pytest.approx(math.sqrt(7.0))
