"""The run-time-against-error benchmark's functions on tiny scenes (no timings asserted)."""

from __future__ import annotations

import math

import numpy as np

from benchmarks.bench_tradeoffs import (
    COLUMNS,
    ERRORS,
    VARIANTS,
    Variant,
    as_float32,
    detector_error,
    plot,
    time_variants,
    timing_run,
    tradeoffs,
    write_csv,
)
from dsph_post.synth.scenes import SCENES


def test_rows_have_every_column_and_plausible_errors(tmp_path):
    chosen = (
        VARIANTS[0],
        Variant("sigma pooled", {"discontinuities": {"method": "paper", "sigma": "pooled"}}),
    )
    rows = tradeoffs(chosen, dp_time=0.01, dp_error=0.02, repeats=1)
    assert all(tuple(r)[: len(COLUMNS)] == COLUMNS for r in rows)
    assert {"seconds_neighbours", "seconds_discontinuities", "seconds_coherent"} <= set(rows[0])
    assert rows[0]["time_ratio"] == 1.0
    for r in rows:
        assert r["seconds"] > 0 and 0 <= r["recall"] <= 1 and 0 <= r["false_alarm"] <= 1
        assert r["vorticity_error"] < 0.1 and -1 <= r["coherent_corr"] <= 1
        assert all(math.isfinite(r[c]) for c, _ in ERRORS)
    # pooled sigma changes the detector's answer, not the vorticity's
    assert rows[0]["recall"] != rows[1]["recall"]
    assert rows[0]["vorticity_error"] == rows[1]["vorticity_error"]
    csv = write_csv(rows, tmp_path / "t.csv")
    assert csv.read_text().splitlines()[0].startswith(",".join(COLUMNS) + ",seconds_")
    png = plot(rows, tmp_path / "t.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_detector_error_sees_the_step():
    """Pooled sigma finds most of the noisy step (docs/detector.md: 0.95 at L = 22)."""
    pooled = Variant("p", {"discontinuities": {"method": "paper", "sigma": "pooled"}})
    err = detector_error(pooled, dp=0.01)
    assert err["recall"] > 0.8 and err["false_alarm"] < 0.05


def test_float32_rounding_and_the_timing_run(tmp_path):
    frame = SCENES["pressure-step"](dp=0.02, parts=1).frames[0]
    r = as_float32(frame)
    assert r.press.dtype == np.float64
    np.testing.assert_array_equal(r.press, frame.press.astype(np.float32))
    run = timing_run(0.01, tmp_path)
    secs = time_variants(VARIANTS[:2], run, repeats=1)
    assert set(secs) == {v.name for v in VARIANTS[:2]}
    assert all(t["seconds"] > 0 and t["spread"] >= 1 for t in secs.values())
    assert all(t["seconds"] >= t["seconds_movement"] > 0 for t in secs.values())
