"""Statistics that were silently wrong, and inputs skipped without a word (issue 27, defect 14).

Before: the summaries and histograms of ``movement`` skipped infinite deltas (8 of 11
selected particles missing from the hostile tester's part); a density of 1e-30 passed
without a note; a 2D part's movement used y, which the note says is ignored; an empty,
binary or folder case XML was skipped without a word.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import dsph_post as dp
from dsph_post.frame import CaseConstants, RawPart, build_frame
from dsph_post.stages import quantile_stats, sorted_percentiles
from dsph_post.stages.movement import MovementOptions, _histograms, reference_movement

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data" / "CaseSloshing_out"
Q = {"median": 50, "p90": 90, "p99": 99, "max": 100}


def test_an_infinite_value_is_the_max_not_skipped():
    values = np.array([1.0, 2.0, 3.0, np.inf, np.nan])
    got = quantile_stats(values, "delta", Q)
    assert got["delta_max"] == np.inf and got["delta_p99"] == np.inf
    assert got["delta_median"] == 2.5  # the median of the four non-NaN values
    finite = np.array([1.0, 2.0, 3.0, 4.0, 10.0])  # unchanged where all are finite
    want = np.percentile(finite, list(Q.values()))
    assert list(quantile_stats(finite, "d", Q).values()) == [float(v) for v in want]


def test_sorted_percentiles_are_numpys_bit_for_bit():
    """One sort for every percentile (quantile_stats): np.percentile's values, as int64 views."""
    rng = np.random.default_rng(3)
    qsets = [[50], [50, 90, 99, 100], [90, 99, 100], [0, 100], list(rng.uniform(0, 100, 9))]
    for n in [*range(1, 40), 99, 100, 101, 989, 2751, 20_653]:
        for kind in ("uniform", "ties", "signed", "spread"):
            if kind == "uniform":
                v = rng.random(n)
            elif kind == "ties":
                v = rng.integers(0, 5, n).astype(float) * 0.1
            elif kind == "signed":
                v = rng.normal(0.0, 1.0, n)
            else:
                v = rng.random(n) * 10.0 ** rng.integers(-300, 300, n)
            for q in qsets:
                got = sorted_percentiles(np.sort(v), q)
                want = np.percentile(v, q)
                assert got.view(np.int64).tolist() == want.view(np.int64).tolist(), (n, kind, q)


def test_the_histograms_count_an_infinite_delta_in_the_overflow_row():
    delta = np.array([1e-5, np.inf, np.inf, 5e-5, np.nan, np.inf, 3e-4])
    region = np.array([0, 0, 0, 0, 0, 1, 1])
    table = _histograms(delta, region, MovementOptions())
    for name, want in (("lower", 4), ("upper", 2)):  # the NaN is not computed: not counted
        rows = table[(table.region == name) & (table.histogram == "all")]
        assert rows["count"].sum() == want, name
        assert rows[rows.delta_hi == np.inf]["count"].item() == want - (name == "lower") * 2


def consts(**kw) -> CaseConstants:
    base = dict(case_name="C", h=0.01, dp=0.01, b=1e5, gamma=7.0, rho0=1000.0,
                massfluid=0.1, massbound=0.1, casenfluid=4, data2d=True)  # fmt: skip
    base.update(kw)
    return CaseConstants(**base)


def raw(rho) -> RawPart:
    arrays = {
        "idp": np.arange(4),
        "pos": np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1], [1, 0, 1]], np.float32) * 0.01,
        "vel": np.zeros((4, 3), np.float32),
        "rho": np.asarray(rho, np.float32),
    }
    return RawPart(Path("Part_0003.bi4"), arrays)


def test_a_density_far_from_rho0_is_named():
    frame = build_frame(raw([1000, 1e-30, 1000, 1000]), consts())
    assert any(
        "1 particle(s) with a density outside [100, 10000] kg/m^3" in n and "Idp 1" in n
        for n in frame.notes
    ), frame.notes
    assert build_frame(raw([1000, 1030, 990, 1000]), consts()).notes == []


def test_movement_of_a_2d_part_ignores_y():
    pos = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    frame = SimpleNamespace(pos=pos, vel=np.zeros((2, 3)), idp=np.array([0, 1]))
    ctx = SimpleNamespace(frame=frame, constants=consts())
    moved = pos + np.array([[0.01, 5.0, 0.0], [0.0, -3.0, 0.02]])  # y jumps: not a movement
    got = reference_movement(ctx, np.array([0, 1]), 0.1, (np.array([0, 1]), moved))
    np.testing.assert_allclose(got, [0.01, 0.02])
    ctx3 = SimpleNamespace(frame=frame, constants=consts(data2d=False))
    got3 = reference_movement(ctx3, np.array([0, 1]), 0.1, (np.array([0, 1]), moved))
    np.testing.assert_allclose(got3, np.hypot([0.01, 0.02], [5.0, 3.0]))


@pytest.mark.parametrize(
    ("damage", "why"),
    [("empty", "empty"), ("binary", "not a case XML (binary"), ("folder", "a folder")],
)
@pytest.mark.parametrize("folder", ["CaseSloshing_out", "my run"])
def test_a_damaged_case_xml_is_named_not_skipped(
    tmp_path: Path, folder: str, damage: str, why: str
):
    # "my run": found re-testing the issue: in a run folder not named <case>_out the
    # damaged XML was skipped without a word (the constants then came from Part_Head.ibi4)
    run = tmp_path / folder
    shutil.copytree(SAMPLE, run)
    xml = run / "CaseSloshing.xml"
    xml.unlink()
    if damage == "empty":
        xml.write_bytes(b"")
    elif damage == "binary":
        xml.write_bytes(bytes(range(256)) * 4)
    else:
        xml.mkdir()
    warnings = dp.open_run(run).warnings
    assert any(w.startswith(f"{xml}: skipped as the case XML: {why}") for w in warnings), warnings


def test_another_xml_file_of_a_run_folder_is_not_named(tmp_path: Path):
    run = tmp_path / "my run"
    shutil.copytree(SAMPLE, run)
    (run / "gauges.xml").write_text("<?xml version='1.0'?><gauges/>")
    assert not any("gauges.xml" in w for w in dp.open_run(run).warnings)
