"""The 1D FDR discontinuity detector, the second-generation transform, the CVE threshold."""
