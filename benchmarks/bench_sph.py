"""SPH operators on scene 6 at the paper's size (~83,000 fluid particles).

Times, measured in the same run on the same points, as medians over repetitions:

* the neighbour query: ``find_neighbours`` (the stage's query, sorted CSR lists with pair
  displacements) and, for scale, a bare ``cKDTree.query_ball_point`` of every fluid
  particle within 2h;
* ``vorticity`` (uncorrected and corrected), ``acceleration`` of every fluid particle, and
  ``segment_acceleration`` of a quarter of them (segment 1 = the closer half of each
  neighbourhood), each as a ratio to the neighbour query. The aim for the vorticity is at
  most 0.25 x the query.

Then the accuracy tables of ``docs/sph.md`` on the scenes with known answers: solid-body
rotation (vorticity 2 Omega) and the hydrostatic tank (eqn-1 acceleration 0 inside), for
three spacings.

Set ``DSPH_BENCH_QUICK=1`` for a smaller scene (dp = 0.002) and two spacings.
"""

from __future__ import annotations

import os

import numpy as np
from scipy.spatial import cKDTree

from dsph_post.sph.kernels import kernel_of_case
from dsph_post.sph.neighbours import find_neighbours
from dsph_post.sph.operators import acceleration, segment_acceleration, vorticity
from dsph_post.synth.scenes import SCENES, scene_sloshing

from .timing import median_time


def main() -> None:
    dp = 0.002 if os.environ.get("DSPH_BENCH_QUICK") else 0.001
    scene = scene_sloshing(dp=dp, parts=1, seed=0)
    fr, c = scene.frames[0], scene.constants
    fluid = np.flatnonzero(fr.fluid)
    support = 2.0 * c.h
    kernel = kernel_of_case(c)
    print(
        f"scene 6 (sloshing) dp={dp}: {fr.n} particles, {fluid.size} fluid, "
        f"h={c.h:.6g} m, kernel {kernel.name} {kernel.dim}D"
    )
    xz = np.ascontiguousarray(fr.pos[:, [0, 2]])

    def query():
        return find_neighbours(fr.pos, support, fluid, dim=c.dim, periodic=c.periodic, idp=fr.idp)

    t_query, nb = median_time(query)
    t_ball, _ = median_time(lambda: cKDTree(xz).query_ball_point(xz[fluid], support))
    print(f"{nb.indices.size} neighbour entries, median {np.median(nb.counts):.0f} a particle")
    print(f"find_neighbours                      median {t_query:7.3f} s")
    print(f"bare cKDTree.query_ball_point        median {t_ball:7.3f} s")

    boundary = ~fr.fluid
    common = (fr.vel, fr.press, fr.mass, fr.rho, boundary, kernel)
    rng = np.random.default_rng(0)
    disc_first = np.where(rng.random(nb.n_centres) < 0.25, nb.counts // 2, 0)
    cases = {
        "vorticity": lambda: vorticity(nb, fr.vel, fr.mass, fr.rho, kernel, c.h),
        "vorticity corrected": lambda: vorticity(
            nb, fr.vel, fr.mass, fr.rho, kernel, c.h, corrected=True
        ),
        "acceleration (all fluid)": lambda: acceleration(
            nb, *common, c.h, c.cs0, c.visco, c.visco_bound_factor, c.gravity
        ),
        f"segment_acceleration ({np.count_nonzero(disc_first)} rows)": lambda: segment_acceleration(
            nb, disc_first, *common, c.cs0, c.visco, c.visco_bound_factor, c.gravity
        ),
    }
    for name, fn in cases.items():
        t, _ = median_time(fn)
        print(
            f"{name:36s} median {t:7.3f} s  = {t / t_query:5.2f} x find_neighbours, "
            f"{t / t_ball:5.2f} x query_ball_point"
        )
    print("aim: vorticity <= 0.25 x the neighbour query")
    accuracy((0.01, 0.005) if os.environ.get("DSPH_BENCH_QUICK") else (0.01, 0.005, 0.0025))


def _scene_lists(scene):
    fr, c = scene.frames[0], scene.constants
    fl = np.flatnonzero(fr.fluid)
    nb = find_neighbours(fr.pos, 2 * c.h, fl, dim=c.dim, periodic=c.periodic, idp=fr.idp)
    return fr, c, fl, nb


def rotation_interior(scene, fl: np.ndarray) -> np.ndarray:
    """Fluid particles ``fl`` of the rotation scene more than 2h below its top particle."""
    fr, c = scene.frames[0], scene.constants
    dp = scene.params["dp"]
    return fr.pos[fl, 2] < fr.pos[fl, 2].max() - 2 * c.h - 0.05 * dp


def rotation_error(scene, fl: np.ndarray, omega_y: np.ndarray) -> np.ndarray:
    """``|omega - 2 Omega| / (2 Omega)`` of the rotation scene at the fluid particles ``fl``."""
    truth = scene.truth[0]["vorticity"][fl]
    return np.abs(omega_y - truth) / (2 * float(scene.truth[0]["omega"]))


def hydrostatic_error(scene, fr, nb, kernel) -> np.ndarray:
    """``|a| / g`` (eqn 1) of the hydrostatic scene's interior fluid (``nb``: fluid centres).

    ``fr`` is the scene's frame (or a copy of it with rounded fields).
    """
    c = scene.constants
    a = acceleration(
        nb, fr.vel, fr.press, fr.mass, fr.rho, ~fr.fluid, kernel, c.h, c.cs0, c.visco,
        c.visco_bound_factor, c.gravity,
    )  # fmt: skip
    inner = scene.truth[0]["interior"][nb.centres]
    return np.linalg.norm(a[inner], axis=1) / abs(c.gravity[2])


def accuracy(spacings) -> None:
    """Errors of the operators on the rotation and hydrostatic scenes (docs/sph.md)."""
    print("rotation: |omega - 2 Omega| / (2 Omega); interior = 2h below the top particle")
    for dp in spacings:
        scene = SCENES["rotation"](dp=dp, parts=1)
        fr, c, fl, nb = _scene_lists(scene)
        k = kernel_of_case(c)
        inner = rotation_interior(scene, fl)
        plain = vorticity(nb, fr.vel, fr.mass, fr.rho, k, c.h)[:, 1]
        corr, fb = vorticity(
            nb, fr.vel, fr.mass, fr.rho, k, c.h, corrected=True, return_fallback=True
        )
        ep = rotation_error(scene, fl, plain)
        ec = rotation_error(scene, fl, corr[:, 1])
        print(
            f"  dp {dp}: uncorrected interior median {np.median(ep[inner]):.2e} max "
            f"{ep[inner].max():.2e}, free surface max {ep[~inner].max():.2e}; corrected "
            f"max {ec.max():.2e} over all {fl.size}, fallbacks {int(fb.sum())}"
        )
    print("hydrostatic: |a| / g over the interior fluid particles (eqn 1)")
    for dp in spacings:
        for jitter in (0.0, 0.02):
            scene = SCENES["hydrostatic"](dp=dp, parts=1, jitter=jitter)
            fr, c, fl, nb = _scene_lists(scene)
            inner = scene.truth[0]["interior"][fl]
            parts = []
            for constants in ("dualsphysics", "exact"):
                e = hydrostatic_error(scene, fr, nb, kernel_of_case(c, constants))
                parts.append(f"{constants} median {np.median(e):.2e} max {e.max():.2e}")
            print(f"  dp {dp} jitter {jitter} ({int(inner.sum())} interior): " + "; ".join(parts))


if __name__ == "__main__":
    main()
