"""A stage registered from outside the package plugs in: its arrays reach the .vtp, its
statistics the summary and the closing line, its labels the viewer, its track field
tracks.csv (docs/extending.md: the template there is this stage)."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from dsph_post.cli import main
from dsph_post.errors import SettingsError
from dsph_post.io.vtp import read_vtp
from dsph_post.stages import (
    PartContext,
    Stage,
    StageOutput,
    TrackField,
    fluid_fill,
    labels,
    register,
    registry,
    unregister,
)


@dataclass
class ToyOptions:
    """Section ``[toy]``: a speed above ``fast`` [m/s] is fast."""

    fast: float = 0.05

    def validate(self) -> None:
        if not self.fast > 0:
            raise SettingsError(f"toy.fast must be > 0, got {self.fast!r}")


def run(ctx: PartContext) -> StageOutput:
    """Each fluid particle's speed, and whether it is fast (-1 off the fluid)."""
    frame, fast = ctx.frame, ctx.settings.toy.fast
    fluid = np.flatnonzero(frame.fluid)
    speed = np.linalg.norm(frame.vel[fluid], axis=1)
    is_fast = (speed > fast).astype(np.int32)
    return StageOutput(
        arrays={
            "toy_speed": fluid_fill(frame.n, fluid, speed, np.nan),
            "toy_fast": fluid_fill(frame.n, fluid, is_fast, -1),
        },
        stats={"toy_pct_fast": 100.0 * float(is_fast.mean()) if fluid.size else float("nan")},
    )


def fastest_part(rows: list[dict]) -> list[str]:
    """A closing phrase that is not one median: the part with the most fast particles."""
    rates = [(r["toy_pct_fast"], r["part"]) for r in rows if "toy_pct_fast" in r]
    return [f"most fast in part {max(rates)[1]}"] if rates else []


def fast_flag(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """The track field: the part's fast particles."""
    return arrays["toy_fast"] == 1


TOY = Stage(
    name="toy",
    needs=(),
    arrays=("toy_speed", "toy_fast"),
    run=run,
    options=ToyOptions,
    stats=("toy_pct_fast",),
    doc="fluid speed and the fast particles (a template)",
    labels=(
        ("toy_fast", -1, "not fluid", (0.6, 0.6, 0.6)),
        ("toy_fast", 0, "slow", (0.2, 0.4, 0.8)),
        ("toy_fast", 1, "fast", (0.9, 0.1, 0.1)),
    ),
    closing=(("toy_pct_fast", "{:.1f}% fast"), fastest_part),
    track=(TrackField("toy_fast", ("toy_fast",), fast_flag, "count", "fast_parts"),),
)


@pytest.fixture()
def toy():
    register(TOY)
    try:
        yield TOY
    finally:
        unregister(TOY.name)
    assert "toy" not in registry()


@pytest.fixture()
def two_parts(run2d: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "CaseOpenFtMove_out"
    (dst / "data").mkdir(parents=True)
    shutil.copy(run2d / "CaseOpenFtMove.xml", dst)
    for k in range(2):
        shutil.copy(run2d / "data" / f"Part_{k:04d}.bi4", dst / "data")
    return dst


def test_a_stage_registered_from_outside_plugs_in(toy, two_parts: Path, tmp_path: Path):
    out = tmp_path / "out"
    settings = tmp_path / "toy.toml"
    settings.write_text("[toy]\nfast = 0.02\n")
    res = CliRunner().invoke(
        main,
        ["run", str(two_parts), "-o", str(out), "--stages", "toy,discontinuities",
         "--settings", str(settings)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    stages = res.output.split(", stages ")[1].split(",")[0].split("+")
    assert sorted(stages) == ["discontinuities", "neighbours", "sequences", "toy"]
    summary = pd.read_csv(out / "summary.csv")
    assert summary["toy_pct_fast"].notna().all() and "seconds_toy" in summary.columns
    pct = float(summary["toy_pct_fast"].median())
    top = max(zip(summary["toy_pct_fast"], summary["part"], strict=True))[1]
    assert f"{pct:.1f}% fast, most fast in part {top} (medians over parts)" in res.output
    for part in range(2):
        _, arrays, _ = read_vtp(out / "vtp" / f"CaseOpenFtMove_{part:04d}.vtp")
        fluid = arrays["Type"] == 3
        speed = np.linalg.norm(arrays["Vel"][fluid], axis=1)
        np.testing.assert_allclose(arrays["toy_speed"][fluid], speed, rtol=1e-6)
        np.testing.assert_array_equal(arrays["toy_fast"][fluid], (speed > 0.02).astype(np.int32))
        assert np.all(arrays["toy_fast"][~fluid] == -1)
        row = summary[summary["part"] == part].iloc[0]
        assert row["toy_pct_fast"] == pytest.approx(100 * np.mean(speed > 0.02), rel=1e-6)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["arrays"]["toy"] == ["toy_speed", "toy_fast"]
    assert manifest["settings"]["toy"] == {"fast": 0.02}
    tracks = pd.read_csv(out / "tracks.csv")
    assert (
        list(tracks.columns).index("fast_parts") == list(tracks.columns).index("selected_parts") + 1
    )
    fast = {}
    for part in range(2):
        _, arrays, _ = read_vtp(out / "vtp" / f"CaseOpenFtMove_{part:04d}.vtp")
        for idp, flag in zip(arrays["Idp"], arrays["toy_fast"], strict=True):
            fast[int(idp)] = fast.get(int(idp), 0) + int(flag == 1)
    got = dict(zip(tracks["idp"].tolist(), tracks["fast_parts"].tolist(), strict=True))
    assert got == fast
    assert labels()["toy_fast"] == {
        -1: ("not fluid", (0.6, 0.6, 0.6)),
        0: ("slow", (0.2, 0.4, 0.8)),
        1: ("fast", (0.9, 0.1, 0.1)),
    }


def test_the_viewer_colours_a_plugged_stage_by_its_labels(toy, two_parts: Path, tmp_path: Path):
    from dsph_post.batch import run_pipeline
    from dsph_post.outputs import open_output
    from dsph_post.paraview import color_spec

    out = tmp_path / "out"
    run_pipeline(two_parts, out, requests=["toy"])
    spec = color_spec(open_output(out), "toy_fast", None)
    assert spec.kind == "categorical" and (spec.vmin, spec.vmax) == (-1.0, 1.0)
    assert [a[1] for a in spec.annotations] == ["not fluid", "slow", "fast"]


def test_a_plugged_stage_may_not_take_another_stage_s_names(toy):
    with pytest.raises(SettingsError, match="exists already"):
        register(TOY)
    import dataclasses

    clash = dataclasses.replace(TOY, name="toy2", arrays=("disc_count",), stats=())
    with pytest.raises(SettingsError, match="disc_count belong"):
        register(clash)
