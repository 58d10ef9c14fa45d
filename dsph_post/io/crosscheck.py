"""The case constants checked against those the run's own bi4 files store.

Every ``Part_XXXX.bi4`` and ``Part_Head.ibi4`` holds the constants the solver ran with (h, dp,
2D or 3D, the particle counts by type, rho0, B, gamma, the masses, the periodicity). The
case XML (found beside the parts or given with ``--case``) is taken for what the files lack
(kernel, viscosity, gravity, mk blocks), but it is only a file of the same name: a wrong h, a
3D case for a 2D run or another case's XML once gave wrong numbers with exit 0. So before a
batch reads a part, :func:`check_constants` compares the two and refuses a disagreement with
an :class:`~dsph_post.errors.InputError` naming both files and each constant that differs.

What counts as a disagreement (docs/inputs.md, "The case XML against the parts"):

- the dimension (``data2d``) or a particle count by type: any difference;
- h, dp, rho0, B, gamma, MassFluid, MassBound, the 2D plane's y and each period vector: a
  relative difference above :data:`REL_TOL`. The parts store h and the masses as float32
  (h 0.02828427031636238 where the XML says 0.028284271247: 3e-8 apart) and the XML prints
  about 11 significant digits, so round-off stays below 1e-7; :data:`REL_TOL` is ten times
  that. A larger difference is another case or a hand-edited file: the smoothing length or
  the equation of state would not be the solver's, so it is an error, not a warning.
"""

from __future__ import annotations

import math
from pathlib import Path

from ..errors import InputError
from ..frame import CaseConstants

#: Relative difference beyond float32 and printed-decimal round-off (see the module docstring).
REL_TOL = 1e-6

#: Float constants compared with :data:`REL_TOL`: attribute, name in messages.
FLOATS = (
    ("h", "h"),
    ("dp", "dp"),
    ("rho0", "rho0"),
    ("b", "B"),
    ("gamma", "gamma"),
    ("massfluid", "MassFluid"),
    ("massbound", "MassBound"),
)
#: Particle counts by type: attribute, name in messages.
COUNTS = (
    ("casenfixed", "fixed"),
    ("casenmoving", "moving"),
    ("casenfloat", "floating"),
    ("casenfluid", "fluid"),
)


def _close(a: float, b: float, scale: float) -> bool:
    return math.isclose(a, b, rel_tol=REL_TOL, abs_tol=REL_TOL * scale)


def differences(given: CaseConstants, stored: CaseConstants) -> list[str]:
    """Each constant ``given`` and ``stored`` disagree on, as ``"h 0.03 against 0.0282843"``.

    ``given`` first, ``stored`` second in each text; empty when they agree within round-off.
    """
    out: list[str] = []
    if bool(given.data2d) != bool(stored.data2d):
        dim = {True: "2D", False: "3D"}
        out.append(f"dimension {dim[bool(given.data2d)]} against {dim[bool(stored.data2d)]}")
    counts = [(n, getattr(given, a), getattr(stored, a)) for a, n in COUNTS]
    if any(g != s for _, g, s in counts):
        text = ", ".join(f"{n} {g} against {s}" for n, g, s in counts if g != s)
        out.append(f"particle counts ({text})")
    for attr, name in FLOATS:
        g, s = float(getattr(given, attr)), float(getattr(stored, attr))
        if not _close(g, s, 0.0):
            out.append(f"{name} {g:.10g} against {s:.10g}")
    scale = max(float(stored.dp), 0.0)
    if given.data2d and stored.data2d and not _close(given.data2d_posy, stored.data2d_posy, scale):
        out.append(f"2D plane y {given.data2d_posy:.10g} against {stored.data2d_posy:.10g}")
    gp, sp = tuple(given.periodic), tuple(stored.periodic)
    same = len(gp) == len(sp) and all(
        _close(a, b, scale) for u, v in zip(gp, sp, strict=True) for a, b in zip(u, v, strict=True)
    )
    if not same:

        def vecs(p):
            if not p:
                return "none"
            return "; ".join("(" + ", ".join(f"{c:.10g}" for c in v) + ")" for v in p)

        out.append(f"period vectors {vecs(gp)} against {vecs(sp)}")
    return out


def check_constants(
    given: CaseConstants, given_path: Path, stored: CaseConstants, stored_path: Path
) -> None:
    """Refuse case constants that disagree with those a bi4 file of the run stores.

    Parameters
    ----------
    given, given_path : CaseConstants, Path
        The constants taken for the run (the case XML, ``--case``) and their file.
    stored, stored_path : CaseConstants, Path
        Those a part or ``Part_Head.ibi4`` of the run holds, and that file.

    Raises
    ------
    InputError
        Naming ``given_path``, ``stored_path`` and every constant that differs beyond
        round-off (the module docstring).
    """
    diffs = differences(given, stored)
    if diffs:
        raise InputError(
            given_path,
            f"the case constants disagree with those {stored_path} stores: "
            f"{'; '.join(diffs)} (this file first, the run's second): the case of another "
            "run? Give the run's own case XML with --case FILE",
        )
