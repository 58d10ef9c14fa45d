"""The GenCase-generated case XML (``<Case>.xml`` beside a run's output).

What is read, from ``case/execution``:

* ``constants``: data2d, data2dposy, gravity, gamma, rhop0, dp, h, b, massbound, massfluid.
* ``parameters``: Kernel (default 2, Wendland), Visco (required), ViscoBoundFactor (default
  1), ViscoTreatment (default 1), TimeOut, and the periodicity keys ``XPeriodicIncY/Z``,
  ``YPeriodicIncX/Z``, ``ZPeriodicIncX/Y``: any key of an axis makes that axis periodic.
* ``particles``: the fixed / moving / floating / fluid blocks (mk, mkbound or mkfluid,
  begin, count, floating ``masspart``) and the particle limits ``_summary/positions``.

**Period rule.** DualSPHysics widens the particle limits by ``dp / 2`` on each side along a
periodic axis and takes the period as the size of that box, with the opposite sign (the
increment that carries a particle from the top of the axis to the bottom). For a periodic
x axis: ``PeriXinc = (-((xmax + dp/2) - (xmin - dp/2)), XPeriodicIncY, XPeriodicIncZ)``.
On the real 2D run (particles at x = 0 .. 3, dp 0.02) this gives -3.02 m, the value in
its ``Part_Head.ibi4`` (``-3.0199999999999996``, bit for bit) and in ``Run.out``
(``PeriodicXinc=(-3.02,0,0)``): the period is 3.02 m, not the 3.0 m the particles span.

**Case definitions** (``*_Def.xml``, input of GenCase) have no ``execution/constants`` and
no particles: h depends on ``coefh`` and the dimension, and B on the speed of sound,
which by default comes from the still-water level GenCase measures on the generated
particles (``hswl auto``). They are not well defined without running GenCase, so
:func:`read_case_xml` raises :class:`~dsph_post.errors.InputError` saying so.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

from ..errors import InputError
from ..frame import FIXED, FLOATING, FLUID, MOVING, CaseConstants, MkBlock
from .atomic import write_bytes_atomic

__all__ = ["read_case_xml", "write_case_xml", "period_vector"]

_BLOCK_TAGS = {"fixed": FIXED, "moving": MOVING, "floating": FLOATING, "fluid": FLUID}
_TAG_OF = {v: k for k, v in _BLOCK_TAGS.items()}
_AXES = "XYZ"


def period_vector(
    axis: str,
    pos_min: tuple[float, float, float],
    pos_max: tuple[float, float, float],
    dp: float,
    inc: tuple[float, float] = (0.0, 0.0),
) -> tuple[float, float, float]:
    """Return the period vector DualSPHysics uses for a periodic ``axis``.

    Parameters
    ----------
    axis : {'x', 'y', 'z'}
        The periodic axis.
    pos_min, pos_max : tuple of float
        The particle limits of the case.
    dp : float
        Particle spacing.
    inc : tuple of float, optional
        The two other components (``XPeriodicIncY``, ``XPeriodicIncZ`` for x, ...).

    Returns
    -------
    tuple of float
        ``-((max + dp/2) - (min - dp/2))`` along ``axis``, ``inc`` along the others.
    """
    k = "xyz".index(axis.lower())
    vec = [0.0, 0.0, 0.0]
    vec[k] = -((pos_max[k] + dp / 2) - (pos_min[k] - dp / 2))
    others = [i for i in range(3) if i != k]
    vec[others[0]], vec[others[1]] = float(inc[0]), float(inc[1])
    return (vec[0], vec[1], vec[2])


def _num(path: Path, elem: ET.Element, attr: str, what: str) -> float:
    text = elem.get(attr)
    if text is None:
        raise InputError(path, f"{what} has no '{attr}' attribute")
    try:
        val = float(text)
    except ValueError:
        raise InputError(path, f"{what}: '{attr}' is '{text}', not a number") from None
    if not math.isfinite(val):
        raise InputError(path, f"{what}: '{attr}' is {text}")
    return val


def _int(path: Path, elem: ET.Element, attr: str, what: str) -> int:
    val = _num(path, elem, attr, what)
    if val != int(val) or val < 0:
        raise InputError(path, f"{what}: '{attr}' is {elem.get(attr)}, not a count")
    return int(val)


def _bool(text: str | None) -> bool:
    return (text or "").strip().lower() in ("true", "1", "yes")


def read_case_xml(path: str | Path) -> CaseConstants:
    """Case constants from a GenCase-generated case XML.

    Parameters
    ----------
    path : str or Path
        The generated ``<Case>.xml``. The case name is the file name without ``.xml``.

    Returns
    -------
    CaseConstants
        With ``mk_blocks`` from the particle blocks, ``domain_min`` / ``domain_max`` the
        particle limits, ``periodic`` by the rule in the module docstring.

    Raises
    ------
    InputError
        Not XML, not a ``<case>``, a case definition that GenCase has not run on, missing
        or non-numeric constants, or particle blocks that overlap or disagree with ``np``.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from exc
    except ET.ParseError as exc:
        raise InputError(path, f"not valid XML: {exc}") from None
    except LookupError as exc:  # <?xml encoding="..."?> names an unknown encoding
        raise InputError(path, f"not valid XML: {exc}") from None
    if root.tag != "case":
        raise InputError(path, f"not a DualSPHysics case XML (root element <{root.tag}>)")
    execution = root.find("execution")
    consts = execution.find("constants") if execution is not None else None
    particles = execution.find("particles") if execution is not None else None
    if consts is None or particles is None:
        missing = [
            name
            for name, el in (("execution/constants", consts), ("execution/particles", particles))
            if el is None
        ]
        raise InputError(
            path,
            f"this is a case definition, not a generated case: it has no {' and no '.join(missing)}"
            " (h and B depend on the particles GenCase generates); run it through GenCase "
            "first and use the <Case>.xml it writes",
        )

    def const(tag: str, attr: str = "value") -> float:
        el = consts.find(tag)
        if el is None:
            raise InputError(path, f"execution/constants has no <{tag}>")
        return _num(path, el, attr, f"<{tag}>")

    params: dict[str, str] = {}
    pel = execution.find("parameters")
    if pel is not None:
        for p in pel.findall("parameter"):
            if p.get("key") is not None:
                params[p.get("key")] = p.get("value", "")

    def param(key: str, default: float | None) -> float | None:
        if key not in params:
            return default
        try:
            val = float(params[key])
        except ValueError:
            raise InputError(path, f"parameter {key} is '{params[key]}', not a number") from None
        if not math.isfinite(val):
            raise InputError(path, f"parameter {key} is {params[key]}")
        return val

    visco = param("Visco", None)
    if visco is None:
        raise InputError(path, "execution/parameters has no Visco")
    kernel = int(param("Kernel", 2))
    if kernel not in (1, 2):
        raise InputError(path, f"parameter Kernel is {kernel}, expected 1 (cubic) or 2 (Wendland)")
    dp = const("dp")
    if dp <= 0:
        raise InputError(path, f"case constant dp = {dp:g} must be positive")
    data2d_el = consts.find("data2d")
    data2d = _bool(data2d_el.get("value")) if data2d_el is not None else False
    posy_el = consts.find("data2dposy")
    posy = _num(path, posy_el, "value", "<data2dposy>") if posy_el is not None else 0.0
    gravity = tuple(const("gravity", a) for a in "xyz")

    # Particle blocks and counts.
    blocks = []
    for el in particles:
        if el.tag not in _BLOCK_TAGS:
            continue
        ptype = _BLOCK_TAGS[el.tag]
        what = f"particles/<{el.tag} mk={el.get('mk')}>"
        masspart = None
        mp = el.find("masspart")
        if mp is not None:
            masspart = _num(path, mp, "value", f"{what}/masspart")
        sub = "mkfluid" if ptype == FLUID else "mkbound"
        blocks.append(
            MkBlock(
                mk=_int(path, el, "mk", what),
                ptype=ptype,
                begin=_int(path, el, "begin", what),
                count=_int(path, el, "count", what),
                mkbound=_int(path, el, sub, what) if ptype != FLUID and el.get(sub) else None,
                mkfluid=_int(path, el, sub, what) if ptype == FLUID and el.get(sub) else None,
                masspart=masspart,
            )
        )
    counts = {t: sum(b.count for b in blocks if b.ptype == t) for t in _TAG_OF}
    summary = particles.find("_summary")
    if not blocks and summary is not None:
        for tag, t in _BLOCK_TAGS.items():
            el = summary.find(tag)
            if el is not None:
                counts[t] = _int(path, el, "count", f"_summary/<{tag}>")
    ordered = sorted(blocks, key=lambda b: b.begin)
    expect = 0
    for b in ordered:
        if b.begin != expect:
            raise InputError(
                path, f"particle block mk={b.mk} begins at Idp {b.begin}, expected {expect}"
            )
        expect = b.end
    types_in_order = [b.ptype for b in ordered]
    if types_in_order != sorted(types_in_order):
        raise InputError(
            path, "particle blocks are not in the order fixed, moving, floating, fluid"
        )
    total = sum(counts.values())
    if particles.get("np") is not None and _int(path, particles, "np", "<particles>") != total:
        raise InputError(path, f"<particles np={particles.get('np')}> but the blocks hold {total}")

    pos_min = pos_max = None
    positions = summary.find("positions") if summary is not None else None
    if positions is not None and positions.find("posmin") is not None:
        pmin, pmax = positions.find("posmin"), positions.find("posmax")
        if pmax is None:
            raise InputError(path, "_summary/positions has posmin but no posmax")
        pos_min = tuple(_num(path, pmin, a, "posmin") for a in "xyz")
        pos_max = tuple(_num(path, pmax, a, "posmax") for a in "xyz")

    periodic = []
    for axis in _AXES:
        others = [a for a in _AXES if a != axis]
        keys = [f"{axis}PeriodicInc{o}" for o in others]
        if not any(k in params for k in keys):
            continue
        if pos_min is None or pos_max is None:
            raise InputError(
                path, f"periodic in {axis.lower()} but no particle limits (_summary/positions)"
            )
        inc = (param(keys[0], 0.0), param(keys[1], 0.0))
        periodic.append(period_vector(axis, pos_min, pos_max, dp, inc))

    return CaseConstants(
        case_name=path.name[:-4] if path.name.lower().endswith(".xml") else path.name,
        h=const("h"),
        dp=dp,
        b=const("b"),
        gamma=const("gamma"),
        rho0=const("rhop0"),
        massfluid=const("massfluid"),
        massbound=const("massbound"),
        gravity=gravity,  # type: ignore[arg-type]
        visco=float(visco),
        visco_bound_factor=float(param("ViscoBoundFactor", 1.0)),
        visco_treatment=int(param("ViscoTreatment", 1)),
        kernel=kernel,
        data2d=data2d,
        data2d_posy=posy,
        periodic=tuple(periodic),
        casenfixed=counts[FIXED],
        casenmoving=counts[MOVING],
        casenfloat=counts[FLOATING],
        casenfluid=counts[FLUID],
        mk_blocks=tuple(blocks),
        time_out=param("TimeOut", None),
        domain_min=pos_min,  # type: ignore[arg-type]
        domain_max=pos_max,  # type: ignore[arg-type]
        source=path,
    ).validated()


def _r(v: float) -> str:
    """Format a float so that ``float()`` gives it back exactly."""
    v = float(v)
    return str(int(v)) if v.is_integer() and abs(v) < 1e15 else repr(v)


def write_case_xml(path: str | Path, constants: CaseConstants) -> None:
    """Write a minimal generated-case XML that :func:`read_case_xml` reads back exactly.

    Name the file ``<case_name>.xml``: the case name is taken from the file name. The
    particle limits are written only when ``domain_min`` / ``domain_max`` are set. Without
    mk blocks the counts go to ``_summary`` only.

    Raises
    ------
    ValueError
        When a period vector does not follow the period rule for the domain and dp
        (build it with :func:`period_vector`), or periodicity is set without a domain.
    """
    c = constants
    case = ET.Element("case", app="dsph-post")
    ET.SubElement(case, "casedef")
    execution = ET.SubElement(case, "execution")
    params = ET.SubElement(execution, "parameters")

    def param(key: str, value) -> None:
        ET.SubElement(params, "parameter", key=key, value=str(value))

    param("Kernel", c.kernel)
    param("ViscoTreatment", c.visco_treatment)
    param("Visco", _r(c.visco))
    param("ViscoBoundFactor", _r(c.visco_bound_factor))
    if c.time_out is not None:
        param("TimeOut", _r(c.time_out))
    for vec in c.periodic:
        k = max(range(3), key=lambda i: abs(vec[i]))
        if c.domain_min is None or c.domain_max is None:
            raise ValueError("periodic constants need domain_min / domain_max for the XML")
        others = [i for i in range(3) if i != k]
        inc = (vec[others[0]], vec[others[1]])
        want = period_vector("xyz"[k], c.domain_min, c.domain_max, c.dp, inc)
        if tuple(float(x) for x in vec) != want:
            raise ValueError(
                f"period vector {vec} is not what DualSPHysics derives from the domain and dp "
                f"({want}); build it with casexml.period_vector"
            )
        for i in others:
            param(f"{'XYZ'[k]}PeriodicInc{'XYZ'[i]}", _r(vec[i]))
    blocks = sorted(c.mk_blocks, key=lambda b: b.begin)
    particles = ET.SubElement(
        execution,
        "particles",
        np=str(c.casenp),
        nb=str(c.casenbound),
        nbf=str(c.casenfixed),
    )
    summary = ET.SubElement(particles, "_summary")
    if c.domain_min is not None and c.domain_max is not None:
        positions = ET.SubElement(summary, "positions")
        ET.SubElement(
            positions, "posmin", **{a: _r(v) for a, v in zip("xyz", c.domain_min, strict=True)}
        )
        ET.SubElement(
            positions, "posmax", **{a: _r(v) for a, v in zip("xyz", c.domain_max, strict=True)}
        )
    for t, n in ((FIXED, c.casenfixed), (MOVING, c.casenmoving), (FLOATING, c.casenfloat)):
        if n:
            ET.SubElement(summary, _TAG_OF[t], count=str(n))
    if c.casenfluid:
        ET.SubElement(summary, "fluid", count=str(c.casenfluid))
    for b in blocks:
        attrs = {"mk": str(b.mk), "begin": str(b.begin), "count": str(b.count)}
        sub = b.mkfluid if b.ptype == FLUID else b.mkbound
        if sub is not None:
            attrs["mkfluid" if b.ptype == FLUID else "mkbound"] = str(sub)
        el = ET.SubElement(particles, _TAG_OF[b.ptype], **attrs)
        if b.masspart is not None:
            ET.SubElement(el, "masspart", value=_r(b.masspart))
    consts = ET.SubElement(execution, "constants")
    ET.SubElement(consts, "data2d", value="true" if c.data2d else "false")
    ET.SubElement(consts, "data2dposy", value=_r(c.data2d_posy))
    ET.SubElement(consts, "gravity", **{a: _r(v) for a, v in zip("xyz", c.gravity, strict=True)})
    for tag, val in (
        ("gamma", c.gamma),
        ("rhop0", c.rho0),
        ("dp", c.dp),
        ("h", c.h),
        ("b", c.b),
        ("massbound", c.massbound),
        ("massfluid", c.massfluid),
    ):
        ET.SubElement(consts, tag, value=_r(val))
    ET.indent(case, space="    ")
    data = b'<?xml version="1.0" encoding="UTF-8" ?>\n' + ET.tostring(case) + b"\n"
    write_bytes_atomic(path, data)
