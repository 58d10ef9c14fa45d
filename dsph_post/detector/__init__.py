"""Discontinuity detectors on distance-ordered sequences: the ``step`` method (METHOD.md 3.1).

The paper's coif1 + FDR detector (METHOD.md 3.2) stays in :mod:`dsph_post.wavelets.fdr`.
"""

from __future__ import annotations

import numpy as np

#: ``disc_status`` codes, the same for every detector (the step method's kernel and the
#: paper's, :mod:`dsph_post.wavelets.fdr`, which re-exports them).
OK, TOO_SHORT, DEGENERATE, ISOLATED = 0, 1, 2, 3
#: Code -> name of ``disc_status``.
STATUS_NAMES = {OK: "ok", TOO_SHORT: "too_short", DEGENERATE: "degenerate", ISOLATED: "isolated"}
#: Name -> code of ``disc_status``.
STATUS = {name: code for code, name in STATUS_NAMES.items()}


class FlagCounts:
    """What every detector's result answers from its per-particle arrays."""

    seq_len: np.ndarray
    disc_count: np.ndarray
    disc_status: np.ndarray

    @property
    def n(self) -> int:
        """Number of particles (sequences)."""
        return int(self.seq_len.shape[0])

    @property
    def flagged(self) -> np.ndarray:
        """Mask of the particles with at least one break."""
        return self.disc_count >= 1

    def fraction_flagged(self) -> float:
        """Fraction of the particles with at least one break."""
        return float(np.mean(self.flagged)) if self.n else 0.0

    def status_counts(self) -> dict[str, int]:
        """Count the particles per status name."""
        counts = np.bincount(self.disc_status, minlength=len(STATUS_NAMES))
        return {name: int(counts[code]) for code, name in STATUS_NAMES.items()}
