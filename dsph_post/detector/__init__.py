"""Discontinuity detectors on distance-ordered sequences: the ``step`` method (METHOD.md 3.1).

The paper's coif1 + FDR detector (METHOD.md 3.2) stays in :mod:`dsph_post.wavelets.fdr`.
"""
