"""Discontinuity detectors on distance-ordered sequences: the ``step`` method (METHOD.md 3.1).

The paper's coif1 + FDR detector (METHOD.md 3.2) stays in :mod:`dsph_post.wavelets.fdr`.
"""

from __future__ import annotations

import numpy as np


class FlagCounts:
    """What every detector's result answers from its ``seq_len`` and ``disc_count`` arrays."""

    seq_len: np.ndarray
    disc_count: np.ndarray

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
