"""Figures like the paper's: one particle's sequence with its breaks and its DWT (figs 2, 3)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pywt

from .errors import InputError, SettingsError
from .frame import FLUID
from .io.atomic import atomic_path
from .io.discover import discover
from .outputs import open_output
from .pipeline import process_part
from .stages import plan
from .wavelets.fdr import STATUS_NAMES, WAVELET, inside_range, support_start


def plot_sequence(out_dir: str | Path, part: int, idp: int, png: str | Path | None = None) -> Path:
    """Draw particle ``idp``'s sequence (paper eqn 3), its breaks and its coif1 details.

    The part is re-read from the run recorded in ``out_dir``'s manifest and processed with
    the same settings, so the figure shows exactly what the run computed.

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
    settings = folder.settings()
    run = discover(
        folder.input,
        source=settings.input.source or None,
        merge_extra=settings.input.merge_extra,
        case=settings.input.case or None,
    )
    entries = [p for p in run.parts if p.number == part]
    if not entries:
        raise SettingsError(f"part {part} is not in {run.root}")
    ctx = process_part(run, entries[0], settings, plan(["discontinuities"]))
    frame = ctx.frame
    i = int(np.searchsorted(frame.idp, idp))
    if i >= frame.n or frame.idp[i] != idp:
        raise SettingsError(f"no particle with Idp {idp} in part {part}")
    if frame.ptype[i] != FLUID:
        raise SettingsError(f"Idp {idp} is not a fluid particle: it has no sequence")
    neigh = ctx.results["neighbours"]
    res = ctx.results["discontinuities"]
    c = int(np.searchsorted(neigh.centres, i))
    seq = ctx.results["sequences"][neigh.offsets[c] : neigh.offsets[c + 1]]
    length = seq.size
    breaks = res.breaks_of(c)
    status = STATUS_NAMES[int(res.disc_status[c])]

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 6.5), constrained_layout=True)
    k_idx = np.arange(1, length + 1)
    ax1.plot(k_idx, seq, "o-", color="0.2", ms=4, lw=1)
    for b in breaks:
        ax1.axvline(b + 0.5, color="red", lw=1.5)
    ax1.set_xlabel("neighbour index (1 = closest)")
    ax1.set_ylabel(r"$s_{ij} = m_j (p_j + p_i) / (\rho_j \rho_i)$")
    ax1.set_title(
        f"part {part:04d}, Idp {idp}: L = {length}, {len(breaks)} break(s), status {status}"
    )
    if length >= 8:
        n = 1 << int(np.ceil(np.log2(length)))
        padded = np.concatenate([seq, np.full(n - length, seq[-1])])
        _, detail = pywt.dwt(padded, WAVELET, mode="periodization")
        flen = pywt.Wavelet(WAVELET).dec_len
        k_all = np.arange(detail.size)
        centre = support_start(k_all, flen) + flen / 2 - 0.5 + 1  # 1-based sample position
        if settings.discontinuities.coefficients == "inside":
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
        ax2.legend(fontsize=8)
    else:
        ax2.text(0.5, 0.5, f"L = {length} < 8: too short to test", ha="center")
    png = Path(png) if png else out_dir / "plots" / f"sequence_{part:04d}_{idp}.png"
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return png
