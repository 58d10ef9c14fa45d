"""Figures like the paper's: one particle's sequence with its breaks and its DWT (figs 2, 3)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pywt

from .batch import process_part
from .errors import InputError, SettingsError
from .frame import FLUID
from .io.atomic import atomic_path
from .io.discover import discover, in_parts, parse_parts
from .outputs import open_output, read_table
from .stages import plan
from .wavelets.fdr import STATUS_NAMES, WAVELET, inside_range, support_start


def sequence_of(ctx, c: int) -> np.ndarray:
    """Sequence (paper eqn 3) of centre row ``c`` of a part's results.

    From the held sequences, or, for a part whose lists were processed in blocks (no
    sequences held, docs/performance.md), from that particle's own neighbour list.
    """
    from .sph.sequences import sequences

    neigh, values = ctx.results["neighbours"], ctx.results["sequences"]
    if values is None:
        frame = ctx.frame
        one = neigh.search(neigh.centres[c : c + 1])
        return sequences(one, frame.mass, frame.press, frame.rho)
    return values[neigh.offsets[c] : neigh.offsets[c + 1]]


def _row_lists(ctx, c: int):
    """Centre row ``c``'s own neighbour list (indices, displacements) as one-row lists."""
    neigh = ctx.results["neighbours"]
    if hasattr(neigh, "displacements_of"):
        return neigh.indices[neigh.offsets[c] : neigh.offsets[c + 1]], neigh.displacements_of(c)
    one = neigh.search(neigh.centres[c : c + 1])
    return one.indices, one.displacements


def step_profile(
    seq, disp, fluid, spike, fit: str = "linear", kmin: int = 3, level: float = 0.01
) -> dict:
    """What ``method = "step"`` tests on one sequence (METHOD.md 3.1), for the figure.

    The detector's own :func:`~dsph_post.detector.step.profile` (the residuals without the
    spikes, in rank order, and the standardised CUSUM against the split ``k``) plus, for
    the figure, ``critical``: the detector's null is sequential (no critical value), so it
    is the ``1 - level`` quantile of the maximum over 999 random orders of the same
    residuals. A test pins the profile's maximum to the detector's ``disc_stat``.

    Returns
    -------
    dict
        ``residual`` (L,), ``kept`` (positions of the kept entries), ``split`` (the full
        sequence's neighbours before each split), ``stat`` (the statistic per split),
        ``critical`` (float).
    """
    from .detector.step import profile

    prof = profile(seq, disp, fluid, spike, fit=fit, kmin=kmin)
    d, wts = prof.pop("centred"), prof.pop("weights")
    if prof["stat"].size == 0:
        return dict(prof, critical=np.nan)
    ks = np.arange(kmin, d.size - kmin + 1)
    orders = np.argsort(np.random.default_rng(0).random((999, d.size)), axis=1)
    null = (np.abs(np.cumsum(d[orders], axis=1)[:, ks - 1]) * wts).max(axis=1)
    return dict(prof, critical=float(np.quantile(null, 1.0 - level)))


def _sequence_method(folder, part: int, settings) -> str:
    """The detector a part of the folder was flagged with: its summary's ``disc_method``."""
    try:
        row = folder.record(part).get("summary") or {}
    except (KeyError, SettingsError, InputError):
        row = {}
    method = row.get("disc_method") if isinstance(row, dict) else None
    if method in ("step", "paper"):
        return str(method)
    return settings.discontinuities.method  # the manifest's settings (an older folder)


def recompute_part(folder, part: int, method: str):
    """The one recomputation a plot makes: part ``part`` of ``folder``'s run, to its detector.

    ``plot sequence`` draws one particle's curves: its sequence (one value per neighbour),
    the spikes set apart and the residuals (per neighbour too), and the step statistic per
    split. The output folder holds per-particle results only (the ``.vtp`` arrays, the
    ``flagged`` table's breaks), not these per-neighbour values, which are as many as the
    neighbour lists' entries; so the part is re-read from the run recorded in the manifest
    and its stages up to ``discontinuities`` run again with the manifest's settings and the
    part's own ``method`` (docs/outputs.md, "What the plots read"). Every other plot reads
    the folder only (:func:`~dsph_post.outputs.open_output`).

    Returns
    -------
    tuple
        ``(PartContext, settings)``.
    """
    if not folder.input:
        raise InputError(folder.manifest, "not a dsph-post manifest (no 'input' run directory)")
    settings = folder.settings()
    settings.discontinuities.method = method
    run = discover(
        folder.input,
        source=settings.input.source or None,
        merge_extra=settings.input.merge_extra,
        case=settings.input.case or None,
    )
    entries = [p for p in run.parts if p.number == part]
    if not entries:
        raise SettingsError(f"part {part} is not in {run.root}")
    return process_part(run, entries[0], settings, plan(["discontinuities"])), settings


def plot_sequence(out_dir: str | Path, part: int, idp: int, png: str | Path | None = None) -> Path:
    """Draw particle ``idp``'s sequence (paper eqn 3), its break and what the detector tested.

    The part is re-read from the run recorded in ``out_dir``'s manifest and processed with
    the same settings (:func:`recompute_part`: the folder does not hold one particle's
    per-neighbour values), so the figure shows exactly what the run computed. The lower panels
    follow the run's method (the part's ``disc_method``): ``step`` (METHOD.md 3.1), the
    residuals in rank order with the spikes marked, and the standardised statistic against
    the split with its critical value, the break and the p-value; ``paper`` (3.2), the coif1
    detail coefficients with the noise level and the FDR threshold (paper figs 2, 3).

    Returns
    -------
    Path
        The PNG written (default ``OUT/plots/sequence_<part>_<idp>.png``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    folder = open_output(out_dir)
    if not folder.input:
        raise InputError(folder.manifest, "not a dsph-post manifest (no 'input' run directory)")
    method = _sequence_method(folder, part, folder.settings())
    ctx, settings = recompute_part(folder, part, method)
    frame = ctx.frame
    i = int(np.searchsorted(frame.idp, idp))
    if i >= frame.n or frame.idp[i] != idp:
        raise SettingsError(f"no particle with Idp {idp} in part {part}")
    if frame.ptype[i] != FLUID:
        raise SettingsError(f"Idp {idp} is not a fluid particle: it has no sequence")
    neigh = ctx.results["neighbours"]
    res = ctx.results["discontinuities"]
    c = int(np.searchsorted(neigh.centres, i))
    seq = sequence_of(ctx, c)
    length = seq.size
    breaks = res.breaks_of(c)
    status = STATUS_NAMES[int(res.disc_status[c])]
    step = method == "step"

    rows = 3 if step else 2
    fig, axes = plt.subplots(rows, 1, figsize=(7.5, 3.2 * rows + 0.2), constrained_layout=True)
    ax1 = axes[0]
    k_idx = np.arange(1, length + 1)
    ax1.plot(k_idx, seq, "o-", color="0.2", ms=4, lw=1, label="$s_{ij}$")
    for n, b in enumerate(breaks):
        ax1.axvline(b + 0.5, color="red", lw=1.5, label="break" if n == 0 else None)
    ax1.set_xlabel("neighbour index (1 = closest)")
    ax1.set_ylabel(r"$s_{ij} = m_j (p_j + p_i) / (\rho_j \rho_i)$")
    ax1.set_title(
        f"part {part:04d}, Idp {idp}: L = {length}, {len(breaks)} break(s), status {status} "
        f"(method {method})",
        fontsize=10,
    )
    if step:
        _draw_step(axes[1], axes[2], ctx, res, c, seq, settings.discontinuities)
    else:
        _draw_paper(axes[1], res, c, seq, settings.discontinuities)
    if len(breaks):
        ax1.legend(fontsize=8, loc="best")
    ax1.set_xlim(0.5, length + 0.5)
    for ax in axes:
        ax.xaxis.get_major_locator().set_params(integer=True)
    png = Path(png) if png else out_dir / "plots" / f"sequence_{part:04d}_{idp}.png"
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return png


def _draw_paper(ax2, res, c: int, seq: np.ndarray, opts) -> None:
    """The paper method's panel: the coif1 details, the noise level, the FDR threshold."""
    length = seq.size
    if length < 8:
        ax2.text(0.5, 0.5, f"L = {length} < 8: too short to test", ha="center")
        return
    n = 1 << int(np.ceil(np.log2(length)))
    padded = np.concatenate([seq, np.full(n - length, seq[-1])])
    _, detail = pywt.dwt(padded, WAVELET, mode="periodization")
    flen = pywt.Wavelet(WAVELET).dec_len
    k_all = np.arange(detail.size)
    centre = support_start(k_all, flen) + flen / 2 - 0.5 + 1  # 1-based sample position
    if opts.coefficients == "inside":
        lo, hi = inside_range(length, flen)
        used = (k_all >= lo) & (k_all < int(hi))
    else:
        used = np.ones(detail.size, bool)
    ax2.axvspan(length + 0.5, n + 0.5, color="0.92", label="padding (repeated last value)")
    ax2.stem(centre[used], np.abs(detail[used]), basefmt=" ", label="|d| taking part")
    if (~used).any():
        ax2.plot(centre[~used], np.abs(detail[~used]), "x", color="0.6", label="not used")
    sigma = float(res.disc_sigma[c])
    if np.isfinite(sigma):
        ax2.axhline(sigma, color="0.5", ls=":", lw=1, label=f"noise sigma = {sigma:.3g}")
    thr = float(res.disc_threshold[c])
    if np.isfinite(thr):
        ax2.axhline(thr, color="red", ls="--", lw=1, label=f"threshold $t_{{k_F}}$ = {thr:.3g}")
    ax2.set_xlabel("sample position of the coefficient's support centre")
    ax2.set_ylabel("|detail coefficient| (coif1, level 1)")
    ax2.legend(fontsize=8, loc="best", framealpha=0.85)


def _draw_step(ax2, ax3, ctx, res, c: int, seq: np.ndarray, opts) -> None:
    """The step method's panels: residuals in rank order, the statistic per split."""
    length = seq.size
    status = int(res.disc_status[c])
    if status != 0:
        why = STATUS_NAMES[status]
        for ax in (ax2, ax3):
            ax.text(0.5, 0.5, f"status {why}: not tested (L = {length})", ha="center")
            ax.set_axis_off()
        return
    indices, disp = _row_lists(ctx, c)
    fluid = ctx.frame.ptype[indices] == FLUID
    start = int(np.sum(res.seq_len[:c]))
    spike = np.asarray(res.spike[start : start + length], bool)
    prof = step_profile(seq, disp, fluid, spike, fit=opts.fit, level=opts.level)
    e = prof["residual"]
    k_idx = np.arange(1, length + 1)
    flagged = bool(res.disc_count[c])
    first = int(res.disc_first[c])
    ax2.axhline(0.0, color="0.8", lw=0.8)
    ax2.plot(k_idx[~spike], e[~spike], "o-", color="0.2", ms=4, lw=1, label="residual $e_j$")
    if spike.any():
        ax2.plot(
            k_idx[spike],
            e[spike],
            "X",
            color="tab:orange",
            ms=9,
            ls="none",
            label=f"spike ({int(spike.sum())}: left out of the fit and the test)",
        )
    if flagged:
        kept = prof["kept"]
        before, after = kept[kept < first], kept[kept >= first]
        for part_, name in ((before, "before"), (after, "after")):
            if part_.size:
                ax2.hlines(
                    e[part_].mean(),
                    part_[0] + 0.5,
                    part_[-1] + 1.5,
                    color="red",
                    lw=1.2,
                    label="mean before / after the break" if name == "before" else None,
                )
        ax2.axvline(first + 0.5, color="red", lw=1.5)
    ax2.set_xlim(0.5, length + 0.5)
    ax2.set_xlabel("neighbour index (1 = closest)")
    fit = "a + b.r" + (" + c|r|^2" if opts.fit == "quadratic" else "")
    ax2.set_ylabel(f"residual of $s \\sim$ {fit}")
    step_size = float(res.disc_step[c])
    floor = float(res.floor)
    ax2.set_title(
        f"residuals in rank order; step {step_size:.3g} (floor {floor:.3g}, units of s)",
        fontsize=10,
    )
    ax2.legend(fontsize=8, loc="best")
    crit = float(prof["critical"])
    pvalue = float(res.disc_pvalue[c])
    ax3.plot(
        prof["split"] + 0.5,
        prof["stat"],
        "-",
        color="tab:blue",
        lw=1.2,
        label="standardised CUSUM of the residuals $T_k$",
    )
    if np.isfinite(crit):
        ax3.axhline(
            crit,
            color="red",
            ls="--",
            lw=1,
            label=f"critical value at level {opts.level:g} (999 orders of these residuals): "
            f"{crit:.3g}",
        )
    if prof["stat"].size:
        best = int(np.argmax(prof["stat"]))
        where = prof["split"][best] + 0.5
        ax3.plot(
            where,
            prof["stat"][best],
            "o",
            color="red" if flagged else "0.4",
            label=f"max T = {float(res.disc_stat[c]):.3g}, p = {pvalue:.3g}"
            + ("" if flagged else " (not flagged)"),
        )
    ax3.set_xlim(0.5, length + 0.5)
    ax3.set_xlabel("split: neighbours before it (break between b and b + 1)")
    ax3.set_ylabel("$T_k$")
    verdict = "flagged" if flagged else "not flagged"
    why = ""
    if not flagged and np.isfinite(pvalue) and pvalue <= opts.level:
        why = ": step below the floor"
    elif not flagged:
        why = f": p > {opts.level:g}"
    ax3.set_title(f"the test: {verdict}{why}", fontsize=10)
    ax3.legend(fontsize=8, loc="best")


# --- particles followed across parts, and the movement change (issue 10) -------------------


def _no_movement_why(manifest: dict) -> str:
    """Why a folder has no movement histograms: the stage did not run, wrote none, or had none."""
    arrays = manifest.get("arrays") if isinstance(manifest.get("arrays"), dict) else {}
    if "movement" not in arrays:
        return "no movement outputs: run 'dsph-post run' with the movement stage into it"
    settings = manifest.get("settings") if isinstance(manifest.get("settings"), dict) else {}
    output = settings.get("output") if isinstance(settings.get("output"), dict) else {}
    off = [key for key in ("flagged_csv", "vtp") if output.get(key) is False]
    if off:
        return (
            "the movement stage ran but what the plot reads was not written ([output] "
            f"{' = false, '.join(off)} = false): re-run with it true (and --force)"
        )
    return (
        "the movement stage ran but computed no movement in any part (it needs the time "
        "to the next part: a run of one part, or parts without a usable time, have none)"
    )


def _chosen_parts(spec: str | None, have: list[int], out_dir: Path) -> list[int]:
    """The parts of ``have`` that ``spec`` (``3``, ``2-7``, ``5-``, ``0,4,9``) names."""
    if not spec:
        return list(have)
    wanted, _ = parse_parts(spec, max(have, default=0))
    chosen = [n for n in have if in_parts(n, wanted)]
    if not chosen:
        raise InputError(out_dir, f"no part with movement outputs matches --parts {spec}")
    return chosen


def plural(n: int, word: str) -> str:
    """``1 part``, ``2 parts``: a count with its noun."""
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def _integer_ticks(axis) -> None:
    """Ticks at whole numbers only (an axis of counts: parts, neighbours)."""
    from matplotlib.ticker import MaxNLocator

    axis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))


def _save_png(fig, png: Path) -> Path:
    import matplotlib.pyplot as plt

    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return png


def plot_tracks(
    out_dir: str | Path,
    png: str | Path | None = None,
    plane: str = "xz",
    slice_at: float | None = None,
) -> Path:
    """How long particles stay discontinuous: ``OUT/tracks.csv`` and the last part's ``.vtp``.

    Three panels: the histogram of ``disc_parts`` (in how many parts a particle was
    discontinuous), of ``longest_disc_run`` (its longest run of consecutive discontinuous
    parts), and the particles of the folder's last part at their positions, coloured by
    ``disc_parts`` (the count up to that part; walls and bodies grey).

    A 3D output is projected on ``plane`` (``"xz"``, ``"xy"``, ``"yz"``), or, with
    ``slice_at``, only the particles within one particle spacing of that position along the
    plane's normal are drawn (:func:`plane_view`).

    Returns
    -------
    Path
        The PNG written (default ``OUT/plots/tracks.png``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .tracks import TRACKS

    out_dir = Path(out_dir)
    folder = open_output(out_dir)
    path = out_dir / TRACKS
    if not path.is_file():
        raise InputError(
            out_dir, f"no {TRACKS}: run 'dsph-post run' with the discontinuities stage into it"
        )
    table = read_table(path, ("idp", "disc_parts", "longest_disc_run"))
    done = [p for p in folder.parts if p.get("vtp")]
    n_parts = len(folder.parts)
    last = max(done, key=lambda p: p["part"]) if done else None
    vtp = folder.arrays(last) if last else None
    # tracks.csv holds every particle; only the fluid is tested (the .vtp's Type says which)
    kind = "particles"
    if vtp is not None and "Type" in vtp and "Idp" in vtp:
        fluid_idp = np.asarray(vtp["Idp"])[np.asarray(vtp["Type"]) == FLUID]
        table = table[np.isin(table["idp"].to_numpy(), fluid_idp)]
        kind = "fluid particles"
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), constrained_layout=True)
    ever = table[table["disc_parts"] >= 1]
    for ax, col, label in (
        (axes[0], "disc_parts", "parts in which the particle is discontinuous"),
        (axes[1], "longest_disc_run", "longest run of consecutive discontinuous parts"),
    ):
        values = ever[col].to_numpy()
        top = int(values.max()) if values.size else 1
        ax.hist(values, bins=np.arange(0.5, top + 1.5), color="tab:blue", edgecolor="white")
        if values.size:  # a log scale of no bars warns on stderr
            ax.set_yscale("log")
        else:
            ax.text(0.5, 0.5, "none flagged in any part", ha="center", transform=ax.transAxes)
        ax.set_xlabel(label)
        ax.set_ylabel(kind)
        ax.set_xlim(0.5, top + 0.5)
        _integer_ticks(ax.xaxis)
    axes[0].set_title(
        f"{len(ever)} of {len(table)} {kind} discontinuous at least once "
        f"({plural(n_parts, 'part')})",
        fontsize=10,
    )
    axes[1].set_title(f"median run {np.median(ever['longest_disc_run']) if len(ever) else 0:g}")
    ax = axes[2]
    if vtp is not None:
        points, arrays = vtp["Pos"], vtp
        if folder.dim != 3:
            plane, slice_at = "xz", None
        dp = (folder.data.get("constants") or {}).get("dp")
        spacing = float(dp) if isinstance(dp, int | float) and dp > 0 else _spacing(points)
        u, w, keep, view = plane_view(points, plane, slice_at, spacing)
        fluid = arrays["Type"] == FLUID if "Type" in arrays else np.ones(points.shape[0], bool)
        ax.scatter(u[~fluid & keep], w[~fluid & keep], s=1, c="0.7")
        count = arrays.get("disc_parts", np.zeros(points.shape[0]))
        shown = fluid & keep
        order = np.argsort(count[shown], kind="stable")  # the most persistent on top
        # a count: one colour per whole number, ticks at the numbers
        top = int(max(1, np.max(count[shown]) if shown.any() else 1))
        cmap = plt.get_cmap("viridis", top + 1)
        sc = ax.scatter(
            u[shown][order],
            w[shown][order],
            s=2,
            c=count[shown][order],
            cmap=cmap,
            vmin=-0.5,
            vmax=top + 0.5,
        )
        cb = fig.colorbar(sc, ax=ax, label="disc_parts up to this part")
        _integer_ticks(cb.ax.yaxis)
        ax.set_aspect("equal")
        if shown.any():  # the fluid, not the whole tank
            lo, hi = w[shown].min(), w[shown].max()
            pad = 0.15 * max(hi - lo, 1e-9)
            ax.set_ylim(lo - pad, hi + pad)
        i, j, _ = PLANES[plane]
        caption = f" ({view})" if folder.dim == 3 else ""
        ax.set_xlabel(f"{_AXIS[i]} [m]{caption}")
        ax.set_ylabel(f"{_AXIS[j]} [m]")
        ax.set_title(f"part {last['part']:04d}")
    else:
        ax.text(0.5, 0.5, "no .vtp in the folder", ha="center")
    return _save_png(fig, Path(png) if png else out_dir / "plots" / "tracks.png")


def plot_movement(
    out_dir: str | Path, parts: str | None = None, png: str | Path | None = None
) -> Path:
    """Density of the movement change delta per region (paper figs 8, 9), against its control.

    One row of panels per dt among the chosen parts (all the folder holds by default): parts
    whose dt differ are never pooled. Each row pools the selected particles' delta of its
    parts (read from their .vtp, ``movement_delta`` where ``region`` is 0 lower or 1 upper).
    Left: the density over [0, p99] of the pooled delta (the run's ``hist_range = "data"``,
    the default) or the paper's [0, hist_max] (``"fixed"``); middle: the tail, [p90, max]
    (or [hist_max / 2, hist_max]), log scale; right: per part, the median delta of the
    selected particles and of the control (METHOD.md section 6) per region, with the median
    ratio over the parts in the legend. Densities are normalised by the region's number of
    selected particles, so the panels continue each other.

    Returns
    -------
    Path
        The PNG written (default ``OUT/plots/movement.png``, or
        ``movement_<parts>.png`` for a selection).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .stages.movement import REGION_NAMES, dt_groups, histogram_ranges

    out_dir = Path(out_dir)
    folder = open_output(out_dir)
    manifest = folder.data
    rows = {
        p["part"]: p["summary"]
        for p in folder.parts
        if isinstance(p.get("summary"), dict)
        and isinstance(p.get("outputs"), dict)
        and p["outputs"].get("movement_hist")
        and p.get("vtp")
    }
    if not rows:
        raise InputError(out_dir, _no_movement_why(manifest))
    chosen = set(_chosen_parts(parts, sorted(rows), out_dir))
    groups = dt_groups({n: r for n, r in rows.items() if n in chosen})
    if not groups:
        raise InputError(out_dir, "no chosen part has a movement time step (movement_dt)")
    opts = folder.settings().movement
    fig, axes = plt.subplots(
        len(groups), 3, figsize=(17, 4.6 * len(groups)), constrained_layout=True, squeeze=False
    )
    colours = {"lower": "tab:blue", "upper": "tab:orange"}
    for axrow, (dt, members) in zip(axes, groups.items(), strict=True):
        pooled = {name: [] for name in REGION_NAMES.values()}
        for n in members:
            arrays = folder.arrays(n)
            if "movement_delta" not in arrays or "region" not in arrays:
                raise InputError(folder.vtp(n), "no movement_delta / region arrays")
            region = np.asarray(arrays["region"])
            delta = np.asarray(arrays["movement_delta"], dtype=np.float64)
            for code, name in REGION_NAMES.items():
                pooled[name].append(delta[region == code])
        values = {k: np.concatenate(v) for k, v in pooled.items()}
        every = np.concatenate(list(values.values()))
        ranges = histogram_ranges(every, opts)
        for name, colour in colours.items():
            mine = values[name][np.isfinite(values[name])]
            if mine.size == 0:
                continue
            for ax, kind in zip(axrow[:2], ("all", "tail"), strict=True):
                lo, hi = ranges[kind]
                if hi <= lo:
                    continue
                counts, edges = np.histogram(mine, bins=opts.bins, range=(lo, hi))
                density = counts / (mine.size * np.diff(edges))
                over = int(np.sum(mine > hi))
                ax.stairs(
                    density,
                    edges,
                    color=colour,
                    lw=1.5,
                    label=f"{name}: {mine.size} selected, {over} above {hi:.3g} m",
                )
        for ax in axrow[:2]:
            ax.set_xlabel(r"movement change $\delta = \frac{1}{2}|a_1 - a|\,\Delta t^2$ [m]")
            ax.set_ylabel("density [1/m]")
            ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
            if ax.has_data():
                ax.legend(fontsize=8)
        if axrow[1].has_data():
            axrow[1].set_yscale("log")
        axrow[0].set_title(
            f"dt = {dt:.4g} s, {plural(len(members), 'part')} {_part_list(members)}: "
            "density of delta"
        )
        axrow[1].set_title(f"the tail [{ranges['tail'][0]:.3g}, {ranges['tail'][1]:.3g}] m")
        _draw_control(axrow[2], rows, members, colours)
    suffix = "" if not parts else "_" + "".join(c if c.isalnum() else "_" for c in parts)
    return _save_png(fig, Path(png) if png else out_dir / "plots" / f"movement{suffix}.png")


def _part_list(parts: list[int]) -> str:
    if len(parts) <= 4:
        return ", ".join(str(p) for p in parts)
    return f"{parts[0]}..{parts[-1]}"


def _draw_control(ax, rows: dict[int, dict], members: list[int], colours: dict) -> None:
    """Per part: the selected particles' median delta and the control's, per region."""

    def col(n: int, key: str) -> float:
        v = rows[n].get(key)
        return float(v) if isinstance(v, int | float) else np.nan

    times = np.array([col(n, "time") for n in members])
    x = times if np.all(np.isfinite(times)) else np.asarray(members, dtype=float)
    for name, colour in colours.items():
        sel = np.array([col(n, f"delta_median_{name}") for n in members])
        ctl = np.array([col(n, f"control_delta_median_{name}") for n in members])
        ratio = np.array([col(n, f"delta_ratio_{name}") for n in members])
        finite = ratio[np.isfinite(ratio)]
        med = f"{np.median(finite):.2f}" if finite.size else "n/a"
        ax.plot(x, sel, "o-", color=colour, label=f"{name} selected (median ratio {med})")
        ax.plot(x, ctl, "s--", color=colour, mfc="none", label=f"{name} control")
    if ax.has_data():
        ax.set_yscale("log")
    ax.set_xlabel("time [s]" if np.all(np.isfinite(times)) else "part")
    ax.set_ylabel("median delta [m]")
    ax.set_title("selected against the control (unflagged, same region, length band)", fontsize=9)
    if ax.has_data():
        ax.legend(fontsize=8)


#: The arrays ``plot_coherent`` reads from a part's .vtp (``disc_count`` is optional).
COHERENT_PLOT_ARRAYS = ("vorticity", "wavelet_coeff", "coherent")

#: The planes a 3D output is drawn on: (horizontal axis, vertical axis, normal axis).
PLANES = {"xz": (0, 2, 1), "xy": (0, 1, 2), "yz": (1, 2, 0)}
COMPONENTS = ("magnitude", "x", "y", "z")
_AXIS = "xyz"


def plane_view(
    points: np.ndarray, plane: str = "xz", slice_at: float | None = None, spacing: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """Where a 3D output's particles go on a figure: a projection on ``plane``, or a slice.

    Returns the horizontal and vertical coordinates, the mask of the particles drawn
    (every particle for a projection; for a slice, those within one particle ``spacing``
    of ``slice_at`` along the normal axis: a layer of about two particles) and a caption.
    """
    if plane not in PLANES:
        raise SettingsError(f"plane {plane!r}: one of {', '.join(PLANES)}")
    i, j, k = PLANES[plane]
    u, w = points[:, i].astype(np.float64), points[:, j].astype(np.float64)
    if slice_at is None:
        return u, w, np.ones(points.shape[0], dtype=bool), f"{plane} projection"
    normal = points[:, k].astype(np.float64)
    keep = np.abs(normal - float(slice_at)) <= spacing
    lo, hi = float(normal.min()), float(normal.max())
    if not keep.any():
        raise SettingsError(
            f"slice {_AXIS[k]} = {slice_at:g} m holds no particle (the particles span "
            f"{_AXIS[k]} {lo:.4g}..{hi:.4g} m)"
        )
    return u, w, keep, f"slice {_AXIS[k]} = {slice_at:g} +- {spacing:.3g} m"


def _component(values: np.ndarray, component: str | None) -> np.ndarray:
    """A vector array's magnitude (None, ``"magnitude"``) or one component; scalars as they are."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 1:
        return values
    if component in (None, "magnitude"):
        return np.linalg.norm(values, axis=1)
    if component not in COMPONENTS:
        raise SettingsError(f"component {component!r}: one of {', '.join(COMPONENTS)}")
    return values[:, _AXIS.index(component)]


def plot_coherent(
    out_dir: str | Path,
    part: int,
    png: str | Path | None = None,
    component: str | None = None,
    plane: str = "xz",
    slice_at: float | None = None,
) -> Path:
    """Draw one part's coherent vorticity like the paper's figs 4 and 5.

    Three panels of the fluid in the x-z plane (a 3D run is projected on it): the flow
    coloured by ``vorticity`` (diverging, symmetric about 0); the significant wavelet
    coefficients, i.e. the particles whose ``|wavelet_coeff|`` is above the low cut (paper
    eqn 5), coloured by that magnitude (the others light grey); and the classification:
    coherent particles, and among them those with a discontinuous sequence
    (``disc_count >= 1``) highlighted. The arrays come from the part's .vtp, the cuts and
    iterations from the part's summary row in the manifest, so the figure shows exactly
    what the run wrote.

    Parameters
    ----------
    out_dir : str or Path
        Output folder of ``dsph-post run`` with the ``coherent`` stage.
    part : int
        Part number.
    png : str or Path, optional
        Where to write; default ``OUT/plots/coherent_<part>.png``.
    component : {None, "magnitude", "x", "y", "z"}
        For a 3D output: the vorticity panel shows ``vorticity`` (the magnitude, None) or
        that component of ``Vor`` (signed), the coefficient panel the magnitude of the
        3-component ``wavelet_coeff`` or that component's absolute value. Which particles
        are significant is decided on the magnitude, as the threshold does.
    plane : {"xz", "xy", "yz"}
        The plane a 3D output is drawn on (a 2D run is always x-z).
    slice_at : float, optional
        Draw only the particles within one particle spacing (``dp``) of this position (m)
        along the plane's normal, instead of projecting all of them.

    Returns
    -------
    Path
        The PNG written.

    Raises
    ------
    InputError
        When ``out_dir`` is not a dsph-post output folder, or the part's .vtp is missing or
        lacks an array the manifest lists.
    SettingsError
        When the run did not produce the coherent arrays, or ``part`` is not in it.
    """
    out_dir = Path(out_dir)
    folder = open_output(out_dir)
    manifest = folder.data
    arrays = manifest.get("arrays") if isinstance(manifest.get("arrays"), dict) else {}
    produced = {a for names in arrays.values() if isinstance(names, list) for a in names}
    missing = [a for a in COHERENT_PLOT_ARRAYS if a not in produced]
    if missing:
        raise SettingsError(
            f"{out_dir}: the run has no {', '.join(missing)} array(s): re-run "
            "'dsph-post run' with the coherent stage (e.g. --stages coherent,discontinuities)"
        )
    entries = [p for p in manifest["parts"] if isinstance(p, dict) and p.get("part") == part]
    if entries and not entries[0].get("vtp") and entries[0].get("status") == "done":
        raise SettingsError(
            f"{out_dir}: part {part} has no .vtp ([output] vtp = false): re-run with vtp = "
            "true (and --force) to plot it"
        )
    if not entries or not isinstance(entries[0].get("vtp"), str):
        have = [p.get("part") for p in manifest["parts"] if isinstance(p, dict)]
        listed = f"{have[0]}..{have[-1]}" if have else "none"
        raise SettingsError(f"{out_dir}: part {part} is not in this output (parts: {listed})")
    entry = entries[0]
    values = folder.arrays(entry)
    points = values["Pos"]
    for name in COHERENT_PLOT_ARRAYS:
        if name not in values:
            raise InputError(out_dir / entry["vtp"], f"no point array {name!r}")
    row = entry.get("summary") if isinstance(entry.get("summary"), dict) else {}

    def stat(name: str) -> float:
        value = row.get(name)
        return float(value) if isinstance(value, int | float) else float("nan")

    low, high = stat("low_cut"), stat("high_cut")
    three_d = manifest.get("dim") == 3
    if not three_d:
        plane, slice_at = "xz", None
    dp = (manifest.get("constants") or {}).get("dp")
    spacing = float(dp) if isinstance(dp, int | float) and dp > 0 else _spacing(points)
    u, w, keep, view = plane_view(points, plane, slice_at, spacing)
    label = np.asarray(values["coherent"])
    fluid = np.asarray(values["Type"]) == FLUID if "Type" in values else label != -1
    raw_coeff = np.asarray(values["wavelet_coeff"], dtype=np.float64)
    coeff_mag = np.abs(_component(raw_coeff, None))
    coeff = np.abs(_component(raw_coeff, component))
    if component in ("x", "y", "z") and "Vor" in values and three_d:
        vort = _component(values["Vor"], component)
        vort_title = f"vorticity, {component} component of Vor [1/s]"
    else:
        vort = np.asarray(values["vorticity"], dtype=np.float64)
        vort_title = "vorticity magnitude |omega| [1/s]" if three_d else "vorticity [1/s]"
    if raw_coeff.ndim == 2 and component in ("x", "y", "z"):
        coeff_name = f"|wavelet_coeff:{component}|"
    else:
        coeff_name = "|wavelet_coeff|"
    disc = np.asarray(values["disc_count"]) if "disc_count" in values else None
    if not np.any(fluid):
        raise InputError(out_dir / entry["vtp"], "no fluid particles to draw")
    if not np.any(fluid & keep):
        raise SettingsError(f"{out_dir / entry['vtp']}: the {view} holds no fluid particle")
    i, j, _ = PLANES[plane]
    labels = {
        "x": f"{_AXIS[i]} [m]",
        "z": f"{_AXIS[j]} [m]",
        "view": view if three_d else "",
        "vort": vort_title,
        "coeff": coeff_name,
        "spacing": spacing,
    }
    k = keep
    return _draw_coherent(
        out_dir,
        part,
        png,
        manifest,
        entry,
        u[k],
        w[k],
        fluid[k],
        vort[k],
        coeff[k],
        label[k],
        None if disc is None else disc[k],
        low,
        high,
        stat,
        labels,
        coeff_mag[k],
    )


def _spacing(points: np.ndarray) -> float:
    """A particle spacing estimate when the manifest has no dp: the volume per particle."""
    span = np.ptp(points, axis=0)
    span = span[span > 0]
    if not span.size:
        return 1.0
    return float(np.prod(span) / points.shape[0]) ** (1.0 / span.size)


def _draw_coherent(
    out_dir,
    part,
    png,
    manifest,
    entry,
    x,
    z,
    fluid,
    vort,
    coeff,
    label,
    disc,
    low,
    high,
    stat,
    labels=None,
    coeff_mag=None,
) -> Path:
    """The figure of :func:`plot_coherent` (arrays already read and checked)."""
    labels = labels or {}
    coeff_mag = coeff if coeff_mag is None else coeff_mag
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    xr = max(float(np.ptp(x)), 1e-9)
    zr = max(float(np.ptp(z)), 1e-9)
    width = 10.0
    panel_h = float(np.clip(width * 0.85 * zr / xr, 1.6, 5.0))
    fig, axes = plt.subplots(
        3, 1, figsize=(width, 3 * panel_h + 1.4), layout="compressed", sharex=True
    )
    dp = (manifest.get("constants") or {}).get("dp")
    spacing = float(dp) if isinstance(dp, int | float) and dp > 0 else xr / np.sqrt(x.size)
    spacing = labels.get("spacing", spacing)
    # marker area in points^2: a disc about one particle spacing wide on the page
    size = float(np.clip((0.85 * width * 72.0 * spacing / xr) ** 2, 0.05, 40.0))
    other = ~fluid

    def base(ax, title):
        if other.any():
            ax.scatter(x[other], z[other], s=size, c="0.55", lw=0, rasterized=True)
        ax.set_title(title, fontsize=10)
        ax.set_aspect("equal")
        ax.set_ylabel(labels.get("z", "z [m]"))

    ax = axes[0]
    base(ax, labels.get("vort", "vorticity [1/s]"))
    v = vort[fluid]
    finite = np.isfinite(v)
    vmax = float(np.percentile(np.abs(v[finite]), 99.5)) if finite.any() else 1.0
    vmax = vmax if vmax > 0 else 1.0
    signed = bool(np.any(v[finite] < 0))  # a 3D magnitude is >= 0: sequential from 0
    cmap, vmin = ("RdBu_r", -vmax) if signed else ("viridis", 0.0)
    sc = ax.scatter(
        x[fluid], z[fluid], s=size, c=v, cmap=cmap, vmin=vmin, vmax=vmax, lw=0, rasterized=True
    )
    fig.colorbar(sc, ax=ax, shrink=0.9, label="1/s")

    ax = axes[1]
    cut = low if np.isfinite(low) else np.inf
    significant = fluid & np.isfinite(coeff_mag) & (coeff_mag > cut) & np.isfinite(coeff)
    n_sig = int(np.count_nonzero(significant))
    name = labels.get("coeff", "|wavelet_coeff|")
    base(ax, f"significant coefficients: |wavelet_coeff| > low cut {low:.3g} ({n_sig} particles)")
    rest = fluid & ~significant
    ax.scatter(x[rest], z[rest], s=size, c="0.88", lw=0, rasterized=True)
    if n_sig:
        c = coeff[significant]
        order = np.argsort(c)  # the largest drawn on top
        lo_c = max(float(c.min()), 1e-12)
        hi_c = max(float(c.max()), lo_c * 1.0001)
        sc = ax.scatter(
            x[significant][order],
            z[significant][order],
            s=size,
            c=c[order],
            cmap="magma_r",
            norm=LogNorm(lo_c, hi_c),
            lw=0,
            rasterized=True,
        )
        cb = fig.colorbar(sc, ax=ax, shrink=0.9, label=f"{name} [1/s] (cyan: high cut)")
        if np.isfinite(high) and lo_c < high < hi_c:
            cb.ax.axhline(high, color="cyan", lw=2.0)

    ax = axes[2]
    coherent = fluid & (label == 1)
    unclassified = fluid & (label == -1)
    n_coh = int(np.count_nonzero(coherent))
    parts = [f"coherent ({n_coh})"]
    ax.scatter(
        x[fluid & (label == 0)],
        z[fluid & (label == 0)],
        s=size,
        c="0.85",
        lw=0,
        rasterized=True,
        label="incoherent",
    )
    if unclassified.any():
        ax.scatter(
            x[unclassified],
            z[unclassified],
            s=size,
            c="#f2d7a6",
            lw=0,
            rasterized=True,
            label="not classified (lost its grid cell)",
        )
    ax.scatter(
        x[coherent], z[coherent], s=size, c="#4a90d9", lw=0, rasterized=True, label="coherent"
    )
    if disc is not None:
        both = coherent & (disc >= 1)
        n_both = int(np.count_nonzero(both))
        n_disc = int(np.count_nonzero(fluid & (disc >= 1)))
        share = f"{100.0 * n_both / n_disc:.1f}%" if n_disc else "-"
        parts.append(f"coherent with a discontinuity ({n_both}, {share} of the {n_disc} flagged)")
        ax.scatter(
            x[both],
            z[both],
            s=max(2.5 * size, 2.0),
            c="red",
            lw=0,
            rasterized=True,
            label="coherent, disc_count >= 1",
        )
    else:
        parts.append("no disc_count in this run")
    base(ax, "; ".join(parts))
    # beside the panel, where the other two have their colour bars: never over the particles
    ax.legend(
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize=7,
        markerscale=max(1.0, 3.0 / np.sqrt(size)),
        frameon=False,
    )
    view = labels.get("view", "" if manifest.get("dim") == 2 else "x-z projection")
    ax.set_xlabel(labels.get("x", "x [m]") + (f" ({view})" if view else ""))

    iterations = stat("coherent_iterations")
    it = "?" if not np.isfinite(iterations) else f"{iterations:.0f}"
    settings = (manifest.get("settings") or {}).get("coherent") or {}
    how = settings.get("transform", "?")
    cval = settings.get("c")
    cval = f"{cval:.3g}" if isinstance(cval, int | float) else "?"
    captured = stat("captured_fraction")
    time_ = float(entry.get("time", np.nan))
    fig.suptitle(  # two lines: one was wider than the figure (its ends were cut off)
        f"{manifest.get('case', '')} part {part:04d}, t = {time_:.4g} s: coherent vorticity\n"
        f"{how}, c = {cval}, {it} iterations, high cut {high:.3g}, captured {captured:.3f}",
        fontsize=11,
    )
    png = Path(png) if png else out_dir / "plots" / f"coherent_{part:04d}.png"
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return png


# --- the paper's grid transform: the grid, its empty cells, the captured particles ---------


def plot_grid(out_dir: str | Path, part: int, png: str | Path | None = None) -> Path:
    """The grid of the ``grid`` transform on one part (the paper's figs 6 and 7).

    Top: the power-of-two grid over the fluid (cell edge ``grid_cell_size`` of the part's
    summary row, origin half a cell below the lowest fluid particle on each axis, as
    :mod:`dsph_post.wavelets.grid` bins them), its empty cells white, the cells holding a
    particle grey, with the fluid particles on it. Bottom: the captured particles (one per
    cell, ``coherent`` 0 or 1) and the uncaptured ones (``coherent = -1``), with the
    captured fraction. The arrays come from the part's .vtp.

    Returns
    -------
    Path
        The PNG written (default ``OUT/plots/grid_<part>.png``).

    Raises
    ------
    SettingsError
        The run's coherent stage did not use ``transform = "grid"``, or ``part`` is not in it.
    InputError
        The part's .vtp lacks the ``coherent`` array.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patches
    import matplotlib.pyplot as plt

    from .wavelets.grid import bin_particles

    out_dir = Path(out_dir)
    folder = open_output(out_dir)
    if folder.settings().coherent.transform != "grid":
        raise SettingsError(
            f"{out_dir}: the run's coherent stage used transform = "
            f"{folder.settings().coherent.transform!r}; 'plot grid' needs "
            '[coherent] transform = "grid"'
        )
    if part not in folder.numbers:
        have = folder.numbers
        listed = f"{have[0]}..{have[-1]}" if have else "none"
        raise SettingsError(f"{out_dir}: part {part} is not in this output (parts: {listed})")
    row = folder.record(part).get("summary") or {}
    size = row.get("grid_cell_size")
    if not isinstance(size, int | float) or not np.isfinite(size) or size <= 0:
        raise InputError(out_dir, f"part {part} has no grid_cell_size in its summary row")
    path = folder.vtp(part)
    arrays = folder.arrays(part)
    if "coherent" not in arrays:
        raise InputError(path, "no point array 'coherent'")
    points = np.asarray(arrays["Pos"], dtype=np.float64)
    label = np.asarray(arrays["coherent"])
    fluid = np.asarray(arrays["Type"]) == FLUID if "Type" in arrays else label != -1
    col = 2 if np.ptp(points[:, 2]) > 0 else 1
    xz = points[fluid][:, [0, col]]
    if xz.shape[0] == 0:
        raise InputError(path, "no fluid particles to draw")
    binning = bin_particles(xz, float(size))
    captured = label[fluid] != -1
    occupied = np.zeros(int(np.prod(binning.shape)), dtype=bool)
    occupied[binning.cell] = True
    occupied = occupied.reshape(binning.shape)
    nx, nz = binning.shape
    xe = binning.origin[0] + size * np.arange(nx + 1)
    ze = binning.origin[1] + size * np.arange(nz + 1)
    empty = int(occupied.size - occupied.sum())
    frac = float(np.mean(captured))
    # a window of about 40 x 16 cells around the fluid's centre, where cells can be seen
    centre = np.median(xz, axis=0)
    half = size * np.array([20.0, 8.0])
    lo, hi = centre - half, centre + half
    fig = plt.figure(figsize=(13, 10), constrained_layout=True)
    grid = fig.add_gridspec(3, 1, height_ratios=[1.0, 1.6, 1.0])
    ax = fig.add_subplot(grid[0])
    ax.pcolormesh(xe, ze, occupied.T.astype(float), cmap="Greys", vmin=0, vmax=1.6)
    ax.add_patch(matplotlib.patches.Rectangle(lo, *(hi - lo), fill=False, ec="tab:red", lw=1.2))
    ax.set_title(
        f"part {part:04d}: {nx} x {nz} cells of {size:.4g} m, {empty} of {occupied.size} "
        "empty (white), occupied grey; red: the window below"
    )
    ax = fig.add_subplot(grid[1])
    ix = (xe >= lo[0] - size) & (xe <= hi[0] + size)
    iz = (ze >= lo[1] - size) & (ze <= hi[1] + size)
    sub = occupied[np.flatnonzero(ix)[:-1]][:, np.flatnonzero(iz)[:-1]]
    ax.pcolormesh(xe[ix], ze[iz], sub.T.astype(float), cmap="Greys", vmin=0, vmax=4)
    ax.vlines(xe[ix], ze[iz][0], ze[iz][-1], colors="0.6", lw=0.4)
    ax.hlines(ze[iz], xe[ix][0], xe[ix][-1], colors="0.6", lw=0.4)
    inside = np.all((xz >= lo - size) & (xz <= hi + size), axis=1)
    ax.scatter(*xz[inside & captured].T, s=9, c="tab:blue", label="captured (its cell's one)")
    if (inside & ~captured).any():
        ax.scatter(*xz[inside & ~captured].T, s=9, c="tab:red", label="uncaptured")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.set_title("the window: cell edges, empty cells white, the particles")
    ax = fig.add_subplot(grid[2])
    ax.scatter(*xz[captured].T, s=0.3, c="tab:blue", label="captured")
    if (~captured).any():
        ax.scatter(*xz[~captured].T, s=0.3, c="tab:red", label="uncaptured")
    ax.set_title(f"captured {captured.sum()} of {captured.size} fluid particles ({frac:.3f})")
    # beside the panel, not over the particles
    ax.legend(
        fontsize=8, markerscale=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False
    )
    for ax in fig.axes:
        ax.set_aspect("equal")
        ax.set_ylabel("z [m]" if col == 2 else "y [m]")
        ax.set_xlabel("x [m]")
    return _save_png(fig, Path(png) if png else out_dir / "plots" / f"grid_{part:04d}.png")
