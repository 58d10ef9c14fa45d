"""A particle too far from the origin is refused by the frame checks, never searched.

Issue 27, defect 1: one coordinate of 1e18 m (a flipped float32 exponent bit) in a real
PartVTK file passed the frame checks and crashed the compiled neighbour search with SIGSEGV
(exit 139 of ``dsph-post run``; a notebook kernel died); at 1.65e26 m too. The search runs
in a subprocess here, so a crash fails the test instead of killing pytest.
"""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from dsph_post.errors import InputError
from dsph_post.frame import FAR_IN_H, CaseConstants, RawPart, build_frame
from dsph_post.io import read_raw

ROW = 100  # the particle whose x is set, in file order


def far_copy(run2d: Path, root: Path, value: float) -> Path:
    """The 2D run's first two PartVTK parts and its XML, part 0's row ROW at x = value."""
    (root / "particles").mkdir(parents=True)
    shutil.copy(run2d / "CaseOpenFtMove.xml", root)
    for k in (0, 1):
        shutil.copy(run2d / f"particles/PartFluid_000{k}.vtk", root / "particles")
    part = root / "particles/PartFluid_0000.vtk"
    data = bytearray(part.read_bytes())
    head = b"POINTS 7368 float\n"
    at = data.index(head) + len(head) + 12 * ROW  # big-endian float32 x, y, z a point
    data[at : at + 4] = struct.pack(">f", value)
    part.write_bytes(bytes(data))
    return root


SCRIPT = textwrap.dedent(
    """
    import json, sys
    import dsph_post as dp
    from dsph_post.errors import InputError
    out = {}
    for root in sys.argv[1:]:
        try:
            a = dp.analyse(root, "neighbours", part=0)
            out[root] = "ok %d" % a.results["neighbours"].indices.size
        except InputError as exc:
            out[root] = "refused " + str(exc)
    print(json.dumps(out))
    """
)


@pytest.mark.slow
def test_a_coordinate_of_1e18_or_1e26_m_is_refused_naming_file_idp_and_coordinate(
    run2d: Path, tmp_path: Path
):
    idp = int(read_raw(run2d / "particles/PartFluid_0000.vtk").arrays["idp"][ROW])
    h = 0.0282843  # the case's h (CaseOpenFtMove.xml)
    below = 0.9 * FAR_IN_H * h  # still searched (a sparse grid), not refused
    roots = {v: far_copy(run2d, tmp_path / f"x{v:g}", v) for v in (1e18, 1.65e26, below)}
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, *map(str, roots.values())],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stderr[-2000:]}"
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    for value in (1e18, 1.65e26):
        msg = got[str(roots[value])]
        assert msg.startswith("refused "), msg
        assert str(roots[value] / "particles/PartFluid_0000.vtk") in msg
        assert f"Idp {idp} at x = {np.float32(value):.6g} m" in msg
    assert got[str(roots[below])].startswith("ok "), got[str(roots[below])]


def _raw(x: float) -> RawPart:
    pos = np.array([[0.0, 0, 0], [0.01, 0, 0], [0, 0, 0.01], [x, 0, 0.01]])
    arrays = {
        "idp": np.arange(4),
        "pos": pos,
        "vel": np.zeros((4, 3)),
        "rho": np.full(4, 1000.0),
        "type": np.full(4, 3),
        "mass": np.full(4, 0.1),
        "press": np.zeros(4),
    }
    return RawPart(Path("Part_0007.bi4"), arrays)


def test_the_limit_is_2_to_the_32_smoothing_lengths_on_every_axis():
    c = CaseConstants("C", h=0.01, dp=0.01, b=1e5, gamma=7, rho0=1000, massfluid=0.1,
                      massbound=0.1, casenfluid=4)  # fmt: skip
    limit = FAR_IN_H * c.h
    assert build_frame(_raw(limit), c).n == 4
    assert build_frame(_raw(-limit), c).n == 4
    with pytest.raises(InputError, match=r"Part_0007.bi4: 1 particle\(s\) beyond .*Idp 3 at x"):
        build_frame(_raw(np.nextafter(limit, np.inf)), c)
    with pytest.raises(InputError, match=r"Idp 3 at x = -1e\+18 m"):
        build_frame(_raw(-1e18), c)
    far_z = _raw(0.0)
    far_z.arrays["pos"][1, 2] = 1e30
    with pytest.raises(InputError, match=r"Idp 1 at z = 1e\+30 m"):
        build_frame(far_z, c)
    assert build_frame(_raw(1e18)).n == 4  # no constants, no h: nothing to compare with
