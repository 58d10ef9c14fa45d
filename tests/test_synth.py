"""Synthetic scenes: reproducible bytes, exact read-back, and each stated ground truth.

The truths are checked by means independent of the generator: least-squares gradients of
the written velocity, finite differences of the analytic velocity formulas, a brute-force
neighbour recount, an SPH sum of eqn 1 written here from the Wendland kernel.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest

from dsph_post.errors import SettingsError
from dsph_post.frame import FLUID, MOVING
from dsph_post.io import read_frame
from dsph_post.io.bi4 import read_head
from dsph_post.io.casexml import read_case_xml
from dsph_post.io.runlog import read_run_out
from dsph_post.synth import rundir
from dsph_post.synth.rundir import run_out_text, write_run
from dsph_post.synth.scenes import (
    SCENES,
    gaussian_vortex_velocity,
    gaussian_vortex_vorticity,
    gencase_constants,
    lamb_oseen_velocity,
    scene_coherent_noise,
    scene_lamb_oseen,
    scene_pressure_step,
    scene_sloshing,
    scene_taylor_green,
    tank_lattice,
    taylor_green_velocity,
)

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data" / "CaseSloshing_out"

# small versions of every scene, fast enough for the unit tests
SMALL = {
    "rotation": dict(dp=0.02, parts=2),
    "lamb-oseen": dict(dp=0.02, parts=2),
    "taylor-green": dict(dp=0.02, parts=2),
    "hydrostatic": dict(dp=0.02, parts=2),
    "pressure-step": dict(dp=0.02, parts=1),
    "coherent-noise": dict(dp=0.02, parts=2),
    "sloshing": dict(dp=0.01, parts=3),
}


def digests(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def xz(frame) -> np.ndarray:
    return frame.pos[:, [0, 2]]


def neighbour_pairs(pos: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """All ordered pairs i != j with r_ij <= radius, by a dense distance matrix."""
    d = pos[:, None, :] - pos[None, :, :]
    r = np.sqrt(np.sum(d * d, axis=-1))
    np.fill_diagonal(r, np.inf)
    return np.nonzero(r <= radius)


# --------------------------------------------------------------------------------------
# constants and geometry
# --------------------------------------------------------------------------------------


def test_gencase_constants_match_the_real_case_xml():
    # CaseOpenFtMove: dp 0.02, coefh 1, coefsound 20, fluid from z 0.02 to 1.0 (hswl 0.98);
    # its generated XML says h 0.028284271247 and b 549360, Run.out Cs0=62.0123
    c = gencase_constants("CaseOpenFtMove", 0.02, hswl=0.98, coefh=1.0, coefsound=20.0)
    assert c.h == pytest.approx(0.028284271247, abs=1e-12)
    assert c.b == pytest.approx(549360.0, abs=0.5)
    assert c.cs0 == pytest.approx(62.0123, abs=5e-5)
    assert c.massfluid == pytest.approx(0.4) and c.massbound == pytest.approx(0.4)
    assert c.data2d and c.kernel == 2


def test_sloshing_lattice_has_gencase_and_paper_counts():
    # the DualSPHysics case definition says 20,654 fluid particles at dp 0.002; the paper
    # reports 82,708 at dp 0.001
    for dp, n in ((0.002, 20654), (0.001, 82708)):
        fluid, _ = tank_lattice(0.9, 0.093, dp, wall_layers=1, height=0.508, lid=True)
        assert fluid.shape[0] == n
    fluid, walls = tank_lattice(0.9, 0.093, 0.004, wall_layers=1, height=0.508, lid=True)
    # one layer on the perimeter of the 0.9 x 0.508 box at dp 0.004: 226 x 128 lattice
    # points, of which 2 * 226 + 2 * 126 lie on the edges
    assert walls.shape[0] == 2 * 226 + 2 * 126
    assert np.unique(np.round(walls, 9), axis=0).shape[0] == walls.shape[0]


@pytest.mark.parametrize("name", sorted(SCENES))
def test_scene_structure(name):
    scene = SCENES[name](**SMALL[name], seed=3)
    c = scene.constants
    assert len(scene.frames) == SMALL[name]["parts"] == len(scene.truth)
    coefh = scene.params.get("coefh", 0.91924)  # the sloshing case definition's coefh
    assert c.h == pytest.approx(coefh * math.sqrt(2.0) * c.dp, rel=1e-12) and c.data2d
    assert c.massfluid == pytest.approx(c.rho0 * c.dp**2)
    assert c.b == pytest.approx(c.cs0**2 * c.rho0 / c.gamma)
    times = scene.times
    assert times[0] == 0.0 and np.all(np.diff(times) > 0)
    assert np.all(np.abs(np.diff(times) - c.time_out) < 0.011 * c.time_out)
    for frame, truth in zip(scene.frames, scene.truth, strict=True):
        assert frame.n == c.casenp
        np.testing.assert_array_equal(truth["idp"], frame.idp)
        # Idp ranges: boundary first, fluid last; type and mk as the blocks say
        np.testing.assert_array_equal(frame.ptype, c.type_from_idp(frame.idp))
        assert np.all(frame.ptype[c.casenbound :] == FLUID)
        np.testing.assert_array_equal(frame.mk, c.mk_from_idp(frame.idp))
        assert np.all(frame.pos[:, 1] == c.data2d_posy) and np.all(frame.vel[:, 1] == 0)
        for arr in (frame.pos, frame.vel, frame.rho):
            np.testing.assert_array_equal(arr, arr.astype(np.float32).astype(np.float64))
        np.testing.assert_allclose(frame.press, c.eos_pressure(frame.rho), rtol=0, atol=1e-9)
        small = {"centre", "line_point", "line_normal", "vortices"}
        for key, arr in truth.items():
            if arr.ndim and key not in small:
                assert arr.shape[0] == frame.n, key


def test_sloshing_at_paper_scale_builds_quickly():
    import time

    t0 = time.perf_counter()
    scene = scene_sloshing(dp=0.001, parts=2, seed=0)
    elapsed = time.perf_counter() - t0
    counts = scene.frames[0].counts_by_type()
    assert counts["fluid"] == 82708 and counts["moving"] == 2 * 901 + 2 * 507
    assert elapsed < 10.0
    c = scene.constants
    assert c.h / c.dp == pytest.approx(1.3, abs=1e-5)
    assert (c.visco, c.visco_bound_factor) == (0.05, 0.0)


# --------------------------------------------------------------------------------------
# reproducibility and the run directory
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """Every small scene written with every format (seed 3)."""
    base = tmp_path_factory.mktemp("synth")
    out = {}
    for name, kw in SMALL.items():
        scene = SCENES[name](**kw, seed=3)
        out[name] = (scene, write_run(scene, base / name, formats=("vtk", "bi4", "csv")))
    return out


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path):
    a = write_run(scene_lamb_oseen(dp=0.02, parts=2, seed=5), tmp_path / "a")
    b = write_run(scene_lamb_oseen(dp=0.02, parts=2, seed=5), tmp_path / "b")
    c = write_run(scene_lamb_oseen(dp=0.02, parts=2, seed=6), tmp_path / "c")
    da, db, dc = digests(a), digests(b), digests(c)
    assert da == db
    assert set(da) == set(dc)
    for key in ("data/Part_0001.bi4", "particles/PartFluid_0001.vtk", "truth/Part_0001.npz"):
        assert da[key] != dc[key]


def test_run_directory_layout(written):
    scene, out = written["sloshing"]
    names = set(digests(out))
    parts = len(scene.frames)
    expect = {"CaseSloshing.xml", "Run.out", "Run.csv", "data/Part_Head.ibi4", "truth/scene.json"}
    for k in range(parts):
        expect |= {
            f"data/Part_{k:04d}.bi4",
            f"particles/PartFluid_{k:04d}.vtk",
            f"particles/PartFluid_{k:04d}.csv",
            f"truth/Part_{k:04d}.npz",
        }
    assert names == expect
    assert not list(out.parent.glob(".*synth-*"))


def test_run_out_part_lines_have_the_solvers_layout(written):
    scene, out = written["sloshing"]
    text = (out / "Run.out").read_text()
    header = "PART       PartTime      TotalSteps    Steps    Time/Sec   Finish time        "
    assert header in text.splitlines()
    real = "Part_0001      0.010019           110      110      26.96  28-07-2020 12:59:48"
    line = next(ln for ln in text.splitlines() if ln.startswith("Part_0001 "))
    assert len(line) == len(real)
    # same column boundaries as the real log: every field ends where the real one ends
    ends = [i + 1 for i in range(len(real) - 1) if real[i] != " " and real[i + 1] == " "]
    assert all(line[e - 1] != " " and line[e] == " " for e in ends)
    assert run_out_text(scene) == text


def test_refuses_non_empty_directory_and_overwrites_on_request(tmp_path):
    scene = scene_pressure_step(dp=0.02, seed=0)
    target = tmp_path / "run"
    target.mkdir()
    (target / "keep.txt").write_text("x")
    with pytest.raises(SettingsError, match="not empty"):
        write_run(scene, target)
    assert (target / "keep.txt").exists()
    write_run(scene, target, overwrite=True)
    assert not (target / "keep.txt").exists() and (target / "Run.out").exists()
    with pytest.raises(SettingsError, match="format"):
        write_run(scene, tmp_path / "other", formats=("vtk", "hdf5"))
    empty = tmp_path / "empty"
    empty.mkdir()
    write_run(scene, empty)  # an empty directory is fine
    assert (empty / "Run.out").exists()


def test_interrupted_write_leaves_nothing_half_written(tmp_path, monkeypatch):
    scene = scene_pressure_step(dp=0.02, seed=0)
    target = tmp_path / "run"
    write_run(scene, target)
    before = digests(target)

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(rundir, "write_npz", boom)
    with pytest.raises(KeyboardInterrupt):
        write_run(scene_pressure_step(dp=0.02, seed=1), target, overwrite=True)
    assert digests(target) == before  # the old run is untouched
    with pytest.raises(KeyboardInterrupt):
        write_run(scene, tmp_path / "new")
    assert not (tmp_path / "new").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


# --------------------------------------------------------------------------------------
# read-back through the project's readers
# --------------------------------------------------------------------------------------

CONST_FIELDS = ("h", "dp", "b", "gamma", "rho0", "massfluid", "massbound", "data2d")
COUNT_FIELDS = ("casenfixed", "casenmoving", "casenfloat", "casenfluid")


@pytest.mark.parametrize("name", sorted(SMALL))
def test_read_back_is_exact(written, name):
    scene, out = written[name]
    c = scene.constants
    xml = read_case_xml(out / f"{c.case_name}.xml")
    head = read_head(out / "data" / "Part_Head.ibi4")
    for got in (xml, head):
        for f in CONST_FIELDS + COUNT_FIELDS:
            assert getattr(got, f) == getattr(c, f), f
        assert tuple(got.gravity) == pytest.approx(c.gravity)
    assert xml.visco == c.visco and xml.visco_bound_factor == c.visco_bound_factor
    assert xml.time_out == c.time_out
    assert [(b.mk, b.ptype, b.begin, b.count) for b in xml.mk_blocks] == [
        (b.mk, b.ptype, b.begin, b.count) for b in c.mk_blocks
    ]
    log = read_run_out(out / "Run.out")
    np.testing.assert_array_equal(log.table["time"].to_numpy(float), scene.times)
    fields = ("idp", "pos", "vel", "rho", "press", "mass", "ptype")
    for k, frame in enumerate(scene.frames):
        bi4 = read_frame(out / "data" / f"Part_{k:04d}.bi4", xml)
        for f in fields + ("mk",):
            np.testing.assert_array_equal(getattr(bi4, f), getattr(frame, f), err_msg=f)
        assert bi4.time == frame.time
        fluid = frame.ptype == FLUID
        vtk = read_frame(out / "particles" / f"PartFluid_{k:04d}.vtk", xml)
        for f in fields:
            np.testing.assert_array_equal(getattr(vtk, f), getattr(frame, f)[fluid], err_msg=f)
        for arr in scene.partvtk_arrays:
            if arr in frame.extra:
                np.testing.assert_array_equal(vtk.extra[arr], frame.extra[arr][fluid])
        csv = read_frame(out / "particles" / f"PartFluid_{k:04d}.csv", xml)
        np.testing.assert_array_equal(csv.idp, frame.idp[fluid])
        for f in ("pos", "vel", "rho"):  # %15.7E: 8 significant digits
            np.testing.assert_allclose(getattr(csv, f), getattr(frame, f)[fluid], rtol=6e-8)
        with np.load(out / "truth" / f"Part_{k:04d}.npz") as npz:
            assert sorted(npz.files) == sorted(scene.truth[k])
            for key, arr in scene.truth[k].items():
                np.testing.assert_array_equal(npz[key], arr, err_msg=key)


# --------------------------------------------------------------------------------------
# ground truths, checked independently
# --------------------------------------------------------------------------------------


def lsq_vorticity(pos: np.ndarray, vel: np.ndarray, radius: float, targets: np.ndarray):
    """y-vorticity from least-squares velocity gradients over neighbours within radius."""
    i, j = neighbour_pairs(pos, radius)
    keep = np.isin(i, targets)
    i, j = i[keep], j[keep]
    dx = pos[j][:, [0, 2]] - pos[i][:, [0, 2]]
    dv = vel[j][:, [0, 2]] - vel[i][:, [0, 2]]
    n = pos.shape[0]
    m = np.zeros((n, 2, 2))
    rhs = np.zeros((n, 2, 2))
    np.add.at(m, i, dx[:, :, None] * dx[:, None, :])
    np.add.at(rhs, i, dx[:, :, None] * dv[:, None, :])
    grad = np.linalg.solve(m[targets], rhs[targets])  # grad[a, b] = d v_b / d x_a
    return grad[:, 1, 0] - grad[:, 0, 1]  # d vx/dz - d vz/dx


def test_rotation_vorticity_is_two_omega_from_the_written_velocity(written):
    scene, out = written["rotation"]
    omega = float(scene.truth[0]["omega"])
    xml = read_case_xml(out / "CaseRotation.xml")
    assert scene.constants.casenmoving > 0 and scene.constants.casenfixed == 0
    for k in range(len(scene.frames)):
        frame = read_frame(out / "data" / f"Part_{k:04d}.bi4", xml)
        assert np.all(frame.ptype[frame.ptype != FLUID] == MOVING)
        fluid = np.nonzero(frame.fluid)[0]
        w = lsq_vorticity(frame.pos, frame.vel, 2 * xml.h, fluid)
        np.testing.assert_allclose(w, 2 * omega, atol=2e-5)
        np.testing.assert_array_equal(scene.truth[k]["vorticity"][fluid], 2 * omega)


def central_curl(velocity, xz: np.ndarray, eps: float) -> np.ndarray:
    ex, ez = np.array([eps, 0.0]), np.array([0.0, eps])
    dvx_dz = (velocity(xz + ez)[:, 0] - velocity(xz - ez)[:, 0]) / (2 * eps)
    dvz_dx = (velocity(xz + ex)[:, 1] - velocity(xz - ex)[:, 1]) / (2 * eps)
    return dvx_dz - dvz_dx


def test_lamb_oseen_vorticity_matches_finite_differences_of_its_velocity():
    kw = dict(circulation=0.02, core=0.04)
    scene = scene_lamb_oseen(dp=0.01, parts=3, seed=1, **kw)
    centre = tuple(scene.params["centre"])

    def velocity(p):
        return lamb_oseen_velocity(p, centre, kw["circulation"], kw["core"])

    peak = kw["circulation"] / (math.pi * kw["core"] ** 2)
    for frame, truth in zip(scene.frames, scene.truth, strict=True):
        f = frame.fluid
        fd = central_curl(velocity, xz(frame)[f], 1e-6)
        np.testing.assert_allclose(truth["vorticity"][f], fd, rtol=0, atol=1e-6 * peak)
        assert truth["vorticity"][f].max() > 0.9 * peak
        assert np.all(np.isnan(truth["vorticity"][~f]))
        # the written velocity is the formula at the written position (float32)
        np.testing.assert_allclose(
            frame.vel[f][:, [0, 2]], velocity(xz(frame)[f]), rtol=2**-23, atol=1e-12
        )
        # particles keep their distance to the centre (circular paths)
        r = np.hypot(*(xz(frame)[f] - centre).T)
        r0 = np.hypot(*(xz(scene.frames[0])[f] - centre).T)
        np.testing.assert_allclose(r, r0, atol=1e-7)
    moved = np.abs(scene.frames[-1].pos - scene.frames[0].pos).max()
    assert moved > 1e-4  # the vortex turns the particles between parts


def test_taylor_green_vorticity_matches_finite_differences_of_its_velocity():
    scene = scene_taylor_green(dp=0.01, parts=2, seed=2)
    p = scene.params
    for frame, truth in zip(scene.frames, scene.truth, strict=True):
        decay = float(truth["decay"])

        def velocity(q, decay=decay):
            return taylor_green_velocity(q, tuple(p["origin"]), p["kx"], p["kz"], p["u0"], decay)

        f = frame.fluid
        fd = central_curl(velocity, xz(frame)[f], 1e-7)
        scale = p["u0"] * (p["kz"] + p["kx"] ** 2 / p["kz"])
        np.testing.assert_allclose(truth["vorticity"][f], fd, atol=1e-6 * scale)
        np.testing.assert_allclose(
            frame.vel[f][:, [0, 2]], velocity(xz(frame)[f]), rtol=2**-23, atol=1e-12
        )
    # no flow through the walls: normal velocity at the fluid's edges vanishes
    lx = p["width"] - p["dp"]
    edge = np.array([[p["origin"][0], 0.1], [p["origin"][0] + lx, 0.1]])
    assert (
        np.abs(taylor_green_velocity(edge, p["origin"], p["kx"], p["kz"], 1.0)[:, 0]).max() < 1e-12
    )


def wendland_grad_2d(d: np.ndarray, h: float) -> np.ndarray:
    """grad_i W(r_ij) of the 2D Wendland kernel, alpha_D = 7 / (4 pi h^2), for d = r_i - r_j."""
    r = np.linalg.norm(d, axis=1)
    q = r / h
    dwdr = 7.0 / (4.0 * math.pi * h * h) * (-5.0 * q * (1.0 - q / 2.0) ** 3) / h
    return (dwdr / r)[:, None] * d


def test_hydrostatic_pressure_and_zero_acceleration(written):
    scene, out = written["hydrostatic"]
    xml = read_case_xml(out / "CaseHydrostatic.xml")
    frame = read_frame(out / "data" / "Part_0001.bi4", xml)
    dp, g = xml.dp, abs(xml.gravity[2])
    z_top = frame.pos[frame.fluid, 2].max()
    surface = (round(z_top / dp) + 0.5) * dp  # half a spacing above the top layer
    exact = xml.rho0 * g * np.maximum(surface - frame.pos[:, 2], 0.0)
    # the reader's pressure is the EOS of the written (float32) density
    drho = xml.rho0 * 2.0**-23  # one float32 ulp of rho near rho0
    tol = xml.gamma * xml.b / xml.rho0 * drho * 1.05
    np.testing.assert_allclose(frame.press, exact, rtol=0, atol=tol)
    np.testing.assert_allclose(scene.truth[1]["pressure"], exact, rtol=0, atol=1e-9)
    assert np.all(frame.vel == 0)
    # eqn 1 (beta = 0, at rest: no viscosity) summed over all neighbours within 2h
    interior = scene.truth[1]["interior"]
    assert interior.sum() > 20 and not interior[~frame.fluid].any()
    i, j = neighbour_pairs(frame.pos, 2 * xml.h)
    grad = wendland_grad_2d(frame.pos[i] - frame.pos[j], xml.h)
    s = frame.mass[j] * (frame.press[i] + frame.press[j]) / (frame.rho[i] * frame.rho[j])
    acc = np.tile(np.asarray(xml.gravity), (frame.n, 1))
    np.add.at(acc, i, -s[:, None] * grad)
    a = np.linalg.norm(acc, axis=1)
    # zero up to the lattice's SPH error: measured 1.6% of g at dp 0.02 and 0.01
    assert a[interior].max() < 0.02 * g
    # the check discriminates: the truncated kernel of the top layer leaves 6.9% of g
    top = frame.fluid & (frame.pos[:, 2] > z_top - 0.5 * dp)
    assert a[top].min() > 3 * a[interior].max()
    np.testing.assert_array_equal(scene.truth[1]["acceleration"][interior], 0.0)


def test_pressure_step_break_index_by_brute_force(written):
    scene, out = written["pressure-step"]
    xml = read_case_xml(out / "CasePressureStep.xml")
    frame = read_frame(out / "data" / "Part_0000.bi4", xml)
    truth = scene.truth[0]
    p = scene.params
    normal = np.array([math.cos(math.radians(p["angle"])), math.sin(math.radians(p["angle"]))])
    side = ((xz(frame) - np.asarray(p["point"])) @ normal > 0).astype(int)
    np.testing.assert_array_equal(truth["side"], side)
    np.testing.assert_allclose(frame.press, np.where(side == 1, p["p_high"], p["p_low"]), atol=0.1)
    # brute force: dense distances, every fluid particle's neighbours sorted by (r, Idp)
    d = frame.pos[:, None, :] - frame.pos[None, :, :]
    r = np.sqrt(np.sum(d * d, axis=-1))
    np.fill_diagonal(r, np.inf)
    fluid = np.nonzero(frame.fluid)[0]
    rf = r[fluid]
    inside = rf <= 2 * xml.h
    order = np.lexsort((np.broadcast_to(frame.idp, rf.shape), np.where(inside, rf, np.inf)))
    length = inside.sum(axis=1)
    ranks = np.arange(rf.shape[1])[None, :]
    valid = ranks < length[:, None]
    # the sequence of eqn 3 from the read-back frame, padded with NaN
    i = fluid[:, None]
    s = (
        frame.mass[order]
        * (frame.press[order] + frame.press[i])
        / (frame.rho[order] * frame.rho[i])
    )
    s = np.where(valid, s, np.nan)
    jumps = valid[:, 1:] & (np.abs(np.diff(s, axis=1)) > 1e-9 * np.nanmax(np.abs(s)))
    side_jump = valid[:, 1:] & (side[order][:, 1:] != side[order][:, :-1])
    np.testing.assert_array_equal(jumps, side_jump)  # the sequence jumps where the side does
    first = np.where(jumps.any(axis=1), np.argmax(jumps, axis=1) + 1, 0)
    np.testing.assert_array_equal(truth["seq_len"][fluid], length)
    np.testing.assert_array_equal(truth["break_first"][fluid], first)
    np.testing.assert_array_equal(truth["break_count"][fluid], jumps.sum(axis=1))
    assert (first > 0).sum() > 20 and (first == 0).sum() > 20
    assert np.all(truth["break_first"][~frame.fluid] == -1)


def test_coherent_noise_has_the_stated_noise_and_coherent_part():
    scene = scene_coherent_noise(dp=0.01, parts=2, seed=4, noise_sigma=0.5)
    samples = []
    for frame, truth in zip(scene.frames, scene.truth, strict=True):
        f = frame.fluid
        vor = frame.extra["Vor"]
        assert np.all(vor[:, [0, 2]] == 0)
        noise = vor[f, 1] - truth["vorticity_coherent"][f]
        np.testing.assert_allclose(noise, truth["noise"][f], atol=1e-5)
        n = noise.size
        assert abs(noise.std() / 0.5 - 1.0) < 5.0 / math.sqrt(2 * n)
        assert abs(noise.mean()) < 5.0 * 0.5 / math.sqrt(n)
        samples.append(noise)

        # the coherent part is the vorticity of the written velocity field
        def velocity(q, rows=truth["vortices"]):
            return sum(lamb_oseen_velocity(q, (x, z), c, a) for x, z, c, a in rows)

        fd = central_curl(velocity, xz(frame)[f], 1e-6)
        np.testing.assert_allclose(truth["vorticity_coherent"][f], fd, atol=1e-5)
        np.testing.assert_allclose(
            frame.vel[f][:, [0, 2]], velocity(xz(frame)[f]), rtol=2**-23, atol=1e-12
        )
    # a fresh noise sample per part
    assert abs(np.corrcoef(samples[0], samples[1])[0, 1]) < 0.1
    assert np.max(np.abs(scene.truth[0]["vorticity_coherent"][scene.frames[0].fluid])) > 1.0


def test_gaussian_vortex_vorticity_matches_finite_differences():
    pts = np.random.default_rng(0).uniform(-0.03, 0.03, size=(200, 2))
    w = gaussian_vortex_vorticity(pts, (0.001, -0.002), 7.0, 0.01)

    def velocity(q):
        return gaussian_vortex_velocity(q, (0.001, -0.002), 7.0, 0.01)

    np.testing.assert_allclose(w, central_curl(velocity, pts, 1e-7), atol=1e-5)


def test_sloshing_moves_consistently_and_stays_in_the_tank(written):
    scene, _ = written["sloshing"]
    c = scene.constants
    for frame, truth in zip(scene.frames, scene.truth, strict=True):
        f = frame.fluid
        x, z = frame.pos[f, 0], frame.pos[f, 2]
        assert x.min() > -0.45 and x.max() < 0.45 and z.min() > 0.0
        # the stated noise level of the pressure
        noise = frame.press - truth["pressure_smooth"]
        sigma = float(truth["pressure_noise_sigma"])
        assert abs(noise.std() / sigma - 1.0) < 5.0 / math.sqrt(2 * noise.size)
        # the vortices' vorticity, from their velocity formula
        rows = truth["vortices"]

        def vortex_velocity(q, rows=rows):
            return sum(gaussian_vortex_velocity(q, (x_, z_), om, a) for x_, z_, om, a in rows)

        fd = central_curl(vortex_velocity, xz(frame)[f], 1e-7)
        np.testing.assert_allclose(truth["vorticity"][f], fd, atol=1e-3)
    # step-to-step movement matches the velocity (the positions follow the flow)
    f0, f1 = scene.frames[1], scene.frames[2]
    moved = np.linalg.norm(f1.pos - f0.pos, axis=1)[f0.fluid]
    speed = 0.5 * np.linalg.norm(f0.vel + f1.vel, axis=1)[f0.fluid] * (f1.time - f0.time)
    fast = speed > np.quantile(speed, 0.5)
    ratio = np.median(moved[fast] / speed[fast])
    assert 0.9 < ratio < 1.1
    assert c.casenmoving == scene.frames[0].counts_by_type()["moving"]


# --------------------------------------------------------------------------------------
# the committed sample data
# --------------------------------------------------------------------------------------


def test_sample_data_regenerates_byte_for_byte(tmp_path):
    # the Makefile's command: dsph-post synth sloshing --dp 0.004 --parts 10 --seed 1
    assert SAMPLE.is_dir(), "sample_data/CaseSloshing_out is committed; make sample-data"
    fresh = write_run(scene_sloshing(dp=0.004, parts=10, seed=1), tmp_path / "CaseSloshing_out")
    assert digests(fresh) == digests(SAMPLE)
    size = sum(p.stat().st_size for p in SAMPLE.rglob("*") if p.is_file())
    assert size < 4.6e6
