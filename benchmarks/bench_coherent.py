"""The ``coherent`` computation on scene 6 at the paper's size (~83,000 fluid particles).

Measured in the same run on the same points:

1. The whole scattered computation (kd tree, forward lifting transform, iterative
   threshold, inverse transform of the kept coefficients: :func:`coherent_vorticity`)
   against a bare ``scipy.spatial.cKDTree.query_ball_point`` of every fluid particle
   within 2h (the same reference as ``bench_pipeline``). Aim: at most 1x the query.
2. Its parts, and the grid transform (the paper's) for comparison.
3. The fast backends against the references (recursive tree and transform; the threshold
   with a loop over coefficients), with the largest difference between them.

The vorticity is the scene's exact vortex vorticity plus white noise of 0.5 1/s, so the
threshold has noise to find. Medians over repetitions; the machine is a noisy shared
2-core box, so ratios matter. ``DSPH_BENCH_QUICK=1``: a smaller scene (dp = 0.002).

Then the accuracy study quoted in ``docs/coherent.md`` (:func:`study`): the coherent part
against the known vortices of scene ``coherent-noise``, the iterations on the scenes with
known vorticity, the grid's captured fraction on scene 6 and on the real runs, and the
threshold on the real ``Vor`` of PartVTK (the real-data rows need ``$DSPH_DATA`` or
``../shared/dualsphysics``; they are skipped without it).
"""

from __future__ import annotations

import glob
import os
import sys
import time

import numpy as np
from scipy.spatial import cKDTree

from dsph_post.synth.scenes import SCENES, scene_sloshing
from dsph_post.wavelets.grid import bin_particles
from dsph_post.wavelets.lifting import (
    build_tree,
    build_tree_reference,
    forward,
    forward_reference,
    inverse,
    per_particle,
)
from dsph_post.wavelets.threshold import (
    coherent_vorticity,
    iterative_threshold,
    iterative_threshold_reference,
)

from .timing import median_time

NOISE = 0.5


def main() -> None:
    dp = 0.002 if os.environ.get("DSPH_BENCH_QUICK") else 0.001
    scene = scene_sloshing(dp=dp, parts=1, seed=0)
    frame, const = scene.frames[0], scene.constants
    fluid = np.flatnonzero(frame.fluid)
    xz_all = np.ascontiguousarray(frame.pos[:, [0, 2]])
    xz = xz_all[fluid]
    vol = frame.mass[fluid] / frame.rho[fluid]
    rng = np.random.default_rng(0)
    vort = scene.truth[0]["vorticity"][fluid].astype(np.float64)
    vort = vort + rng.normal(0.0, NOISE, fluid.size)
    support = 2.0 * const.h
    print(f"scene 6 (sloshing) dp={dp}: {frame.n} particles, {fluid.size} fluid, h={const.h:.6g} m")

    t_ball, _ = median_time(lambda: cKDTree(xz_all).query_ball_point(xz, support))
    t_all, res = median_time(lambda: coherent_vorticity(xz, vol, vort, 2))
    w = vol / vol.mean()
    t_tree, tree = median_time(lambda: build_tree(xz, w))
    t_fwd, (s, d) = median_time(lambda: forward(tree, vort))
    t_thr, thr = median_time(lambda: iterative_threshold(d))
    kept = np.where(thr.coherent, d, 0.0)
    t_inv, _ = median_time(lambda: inverse(tree, s, kept))
    t_grid, gres = median_time(
        lambda: coherent_vorticity(xz, vol, vort, 2, transform="grid", dp=dp), repeats=3
    )
    print(f"bare cKDTree.query_ball_point (fluid, 2h)  median {t_ball:7.3f} s")
    print(
        f"coherent_vorticity, scattered             median {t_all:7.3f} s  (tree {t_tree:.3f}, "
        f"forward {t_fwd:.3f}, threshold {t_thr:.3f}, inverse {t_inv:.3f} s)"
    )
    print(f"ratio scattered coherent / query_ball_point: {t_all / t_ball:.2f}x (aim <= 1)")
    print(
        f"  {res.iterations} iterations, converged {res.converged}, high cut "
        f"{res.high_cut:.3g}, low cut {res.low_cut:.3g}, {res.n_coherent} coherent particles "
        f"({100 * res.n_coherent / fluid.size:.2f}%), noise sigma {res.noise_sigma:.3f} "
        f"(added {NOISE})"
    )
    print(
        f"coherent_vorticity, grid                  median {t_grid:7.3f} s  "
        f"({t_grid / t_ball:.2f}x the query; grid {gres.options['grid_shape']}, captured "
        f"{100 * gres.captured_fraction:.1f}%, {gres.iterations} iterations)"
    )

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10000))
    start = time.perf_counter()
    root = build_tree_reference(xz, w)
    ref = forward_reference(root, vort)
    t_ref_tr = time.perf_counter() - start
    ref_coeff = np.array([ref[i][0] for i in range(fluid.size)])
    diff = float(np.max(np.abs(per_particle(tree, s, d) - ref_coeff)))
    print(
        f"tree + forward reference once {t_ref_tr:7.3f} s: {t_ref_tr / (t_tree + t_fwd):.0f}x "
        f"the fast backend; largest coefficient difference {diff:.2g}"
    )
    start = time.perf_counter()
    thr_ref = iterative_threshold_reference(d)
    t_ref_thr = time.perf_counter() - start
    same = np.array_equal(thr_ref.coherent, thr.coherent) and thr_ref.iterations == thr.iterations
    print(
        f"threshold reference once      {t_ref_thr:7.3f} s: {t_ref_thr / t_thr:.0f}x the fast "
        f"backend; same iterations and coherent set: {same}"
    )
    study()


def _row(label: str, res, true=None, vort=None, vol=None) -> str:
    out = f"  {label:<34} it {res.iterations:>2} {_status(res):<9}"
    if true is not None:
        corr, zc_z, zc_true = coherent_scores(res.vorticity_coherent, true, vort, vol)
        out += f" corr {corr:.3f}  Zc/Z {zc_z:.3f}  Zc/Ztrue {zc_true:.3f}"
    out += f"  coherent {100 * res.n_coherent / res.n:5.2f}%  sigma {res.noise_sigma:.3g}"
    return out


def coherent_scores(coherent, true, vort, vol) -> tuple[float, float, float]:
    """Correlation of the coherent vorticity with the true one, Zc / Z and Zc / Ztrue.

    ``Z = sum V omega^2`` (enstrophy) of the input ``vort``, the coherent part ``coherent``
    and the known coherent part ``true``; NaN (uncaptured) particles are left out.
    """
    ok = np.isfinite(coherent)
    c, t, v, w = coherent[ok], true[ok], vort[ok], vol[ok]
    z_c = float(np.sum(w * c**2))
    corr = float(np.corrcoef(c, t)[0, 1])
    return corr, z_c / float(np.sum(w * v**2)), z_c / float(np.sum(w * t**2))


def _status(res) -> str:
    return "collapsed" if res.collapsed else ("converged" if res.converged else "cap")


def _xz(raw) -> np.ndarray:
    return raw.arrays["pos"][:, [0, 2]]


def _data_dir():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    path = Path(os.environ.get("DSPH_DATA", root.parent / "shared" / "dualsphysics"))
    return path if (path / "README.md").is_file() else None


def study() -> None:
    """Accuracy of the coherent extraction on scenes with known answers (docs/coherent.md)."""
    configs = [
        ("scattered", {}),
        ("scattered variance=all", dict(variance="all")),
        ("grid sym3", dict(transform="grid", grid_details="all")),
        ("grid sym3 occupied", dict(transform="grid", grid_details="occupied")),
        ("grid bior1.3", dict(transform="grid", wavelet="bior1.3", grid_details="all")),
    ]
    dp = 0.0025
    for sigma in (0.5, 0.25):
        scene = SCENES["coherent-noise"](dp=dp, parts=1, seed=0, noise_sigma=sigma)
        frame, truth = scene.frames[0], scene.truth[0]
        fl = frame.fluid
        vol = frame.mass[fl] / frame.rho[fl]
        vort, true = frame.extra["Vor"][fl, 1], truth["vorticity_coherent"][fl]
        print(f"coherent-noise dp={dp} seed 0, {fl.sum()} fluid, noise sigma {sigma}:")
        for c, cname in ((2.0 / 3.0, "c=2/3"), (2.0, "c=2")):
            for label, kw in configs:
                res = coherent_vorticity(frame.pos[fl], vol, vort, 2, dp=dp, c=c, **kw)
                print(_row(f"{label} {cname}", res, true, vort, vol))

    rng = np.random.default_rng(1)
    print("iterations on the scenes (dp 0.005, c=2/3), noise in % of max |vorticity|:")
    for name in ("lamb-oseen", "taylor-green", "rotation"):
        scene = SCENES[name](dp=0.005, parts=1, seed=0)
        frame, truth = scene.frames[0], scene.truth[0]
        fl = frame.fluid
        vol = frame.mass[fl] / frame.rho[fl]
        true = truth["vorticity"][fl]
        for pct in (0, 5, 20):
            vort = true + rng.normal(0.0, pct / 100 * np.max(np.abs(true)), true.size)
            for label, kw in configs[0:1] + configs[2:4]:
                res = coherent_vorticity(frame.pos[fl], vol, vort, 2, dp=0.005, **kw)
                smooth = np.std(true) > 0
                args = (true, vort, vol) if smooth else ()
                print(_row(f"{name} {pct:>2}% {label}", res, *args))

    print("grid captured fraction:")
    sc6 = scene_sloshing(dp=0.001, parts=10, seed=0)
    fracs = [bin_particles(f.pos[f.fluid][:, [0, 2]], 0.001).captured_fraction for f in sc6.frames]
    print(
        f"  scene 6 dp 0.001, parts 0-9: {min(fracs):.3f} - {max(fracs):.3f} "
        f"(part 0 {fracs[0]:.3f}); paper ~0.60"
    )
    poisson = np.random.default_rng(2).random((40000, 2)) * 2.0
    frac = bin_particles(poisson, 0.01).captured_fraction
    print(f"  uniform random cloud, 1 particle per cell: {frac:.3f}")
    data = _data_dir()
    if data is None:
        print("  (real data not found: real-data rows skipped)")
        return
    from dsph_post.io import partvtk

    files = sorted(glob.glob(str(data / "v5.4-CaseSloshingMotion_dp0.004_out/particles/*.vtk")))
    fr = np.array([bin_particles(_xz(partvtk.read(f)), 0.004).captured_fraction for f in files])
    print(
        f"  real v5.4 sloshing dp 0.004, {len(files)} parts: part 0 {fr[0]:.3f}, median "
        f"{np.median(fr):.3f}, min {fr.min():.3f}"
    )
    arr = partvtk.read(data / "v5.0-partvtk-allvars/vtkAll_0050.vtk").arrays
    fl = arr["type"] == 3
    vol = arr["mass"][fl] / arr["rho"][fl]
    vort = arr["Vor"][fl, 1]
    print(f"real Vor (PartVTK) of CaseOpenFtMove part 50, {fl.sum()} fluid, dp 0.02:")
    for c, cname in ((2.0 / 3.0, "c=2/3"), (2.0, "c=2")):
        for label, kw in configs:
            res = coherent_vorticity(arr["pos"][fl], vol, vort, 2, dp=0.02, c=c, **kw)
            z = float(np.sum(vol * res.vorticity_coherent**2) / np.sum(vol * vort**2))
            cap = f"  captured {100 * res.captured_fraction:.1f}%" if "grid" in label else ""
            print(_row(f"{label} {cname}", res) + f"  Zc/Z {z:.3f}{cap}")


if __name__ == "__main__":
    main()
