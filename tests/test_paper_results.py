"""Issue 23: settings of the paper's comparison, no median over parts of two dt, plot grid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dsph_post.batch import run_pipeline
from dsph_post.cli import EXIT_BAD_INPUT, _closing_medians, main
from dsph_post.errors import SettingsError
from dsph_post.settings import Settings
from dsph_post.stages.movement import dt_groups
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import SCENES


def test_cell_setting_takes_a_number_or_auto():
    assert Settings().coherent.cell == 1.0
    assert Settings().update({"coherent": {"cell": 1.3}}).validate().coherent.cell == 1.3
    assert Settings().update({"coherent": {"cell": "auto"}}).validate().coherent.cell == "auto"
    for bad, words in (("big", "coherent.cell"), (-1.0, "coherent.cell"), (True, "number")):
        with pytest.raises(SettingsError, match=words):
            Settings().update({"coherent": {"cell": bad}}).validate()


def test_dt_groups_never_mix_two_dt():
    rows = {0: {"movement_dt": 0.01}, 1: {"movement_dt": 0.0100012}, 2: {"movement_dt": 0.1},
            3: {"movement_dt": float("nan")}, 4: {}, 5: {"movement_dt": 0.1}}  # fmt: skip
    groups = dt_groups(rows)
    assert list(groups.values()) == [[0, 1], [2, 5]]
    assert all(
        max(rows[n]["movement_dt"] for n in g) / min(rows[n]["movement_dt"] for n in g) < 1.05
        for g in groups.values()
    )


def test_dt_groups_and_the_closing_line_do_not_depend_on_the_order_of_the_parts():
    """A -j 2 batch hands its rows over in the order its parts finish: the same groups, keys
    and closing line (the key was the first row's dt: 0.01006 against 0.009965 s on the 3D
    dam break, serial against -j 2)."""
    import random

    dts = [0.009965, 0.01006, 0.0100, 0.00998, 0.1, 0.1004, 0.09995]
    rows = [{"movement_dt": dt, "movement_rel_median": 0.1 * (i + 1)} for i, dt in enumerate(dts)]
    lines, keys = set(), set()
    for seed in range(8):
        order = list(range(len(rows)))
        random.Random(seed).shuffle(order)
        shuffled = {i: rows[i] for i in order}
        keys.add(tuple(dt_groups(shuffled)))
        assert [sorted(g) for g in dt_groups(shuffled).values()] == [[0, 1, 2, 3], [4, 5, 6]]
        lines.add(_closing_medians([rows[i] for i in order]))
    assert len(keys) == 1 and len(lines) == 1
    assert keys.pop() == pytest.approx((0.00999, 0.1))  # the medians of the two groups
    assert "at dt 0.00999 s (4 parts" in lines.pop()


def test_dt_groups_keep_one_series_of_a_real_run_together(run2d):
    """CaseOpenFtMove's intervals jitter by up to two solver steps (1.7%): one dt group."""
    from dsph_post.io.discover import discover

    run = discover(run2d, source="bi4")
    times = [p.time for p in run.parts]
    rows = {
        k: {"movement_dt": b - a}
        for k, (a, b) in enumerate(zip(times[:-1], times[1:], strict=True))
    }
    assert list(dt_groups(rows).values()) == [sorted(rows)]
    rows[len(rows)] = {"movement_dt": 0.02}  # another series (twice the interval)
    assert len(dt_groups(rows)) == 2


def test_the_closing_line_gives_one_movement_median_per_dt():
    rows = [{"movement_dt": 0.01, "movement_rel_median": 0.2, "movement_rel_ratio_lower": 1.5,
             "movement_rel_ratio_upper": 1.1} for _ in range(3)]  # fmt: skip
    rows += [{"movement_dt": 0.1, "movement_rel_median": 4.0} for _ in range(2)]
    line = _closing_medians(rows)
    assert "20% of the step's movement at dt 0.01 s (3 parts; lower/upper 1.50/1.10" in line
    assert "400% of the step's movement at dt 0.1 s (2 parts; lower/upper n/a/n/a" in line
    assert "420%" not in line and line.count("movement change") == 2  # never the pooled 4.0/0.2
    lone = _closing_medians([{"movement_dt": 0.1, "movement_rel_median": 4.0}])
    assert "(1 part; lower/upper" in lone


@pytest.fixture(scope="module")
def two_dt(tmp_path_factory) -> Path:
    """A grid-transform run whose parts are 0.01 s, then 0.1 s apart."""
    root = tmp_path_factory.mktemp("twodt")
    scene = SCENES["sloshing"](dp=0.008, parts=4)
    for frame, t in zip(scene.frames, (0.0, 0.01, 0.02, 0.12), strict=True):
        frame.time = t
    run = write_run(scene, root / "run", formats=("bi4",))
    settings = root / "s.toml"
    # the movement figures need flags: the scene's are the paper detector's
    settings.write_text(
        '[coherent]\ntransform = "grid"\ncell = 1.3\n[discontinuities]\nmethod = "paper"\n'
    )
    result = CliRunner().invoke(
        main, ["run", str(run), "-o", str(root / "out"), "--settings", str(settings)]
    )
    assert result.exit_code == 0, result.output
    return root / "out", result.output


def test_a_run_of_two_dt_reports_each_and_plots_each(two_dt, monkeypatch):
    out, output = two_dt
    assert "at dt 0.01 s (2 parts" in output and "at dt 0.1 s (2 parts" in output
    import matplotlib.axes

    drawn = []
    real = matplotlib.axes.Axes.stairs

    def spy(self, values, edges, **kw):
        drawn.append((self, kw.get("label", "")))
        return real(self, values, edges, **kw)

    monkeypatch.setattr(matplotlib.axes.Axes, "stairs", spy)
    from dsph_post.outputs import open_output
    from dsph_post.plots import plot_movement

    png = plot_movement(out, png=out / "plots" / "two.png")
    assert png.is_file()
    folder = open_output(out)
    sel = {n: int(np.sum(folder.arrays(n)["region"] == 0)) for n in folder.numbers}
    titles = {ax.get_title() for ax, _ in drawn}
    assert any("dt = 0.01 s" in t for t in titles) and any("dt = 0.1 s" in t for t in titles)
    for ax, label in drawn:
        if label.startswith("lower") and "dt = 0.01 s" in ax.get_title():
            assert label.startswith(f"lower: {sel[0] + sel[1]} selected")
        if label.startswith("lower") and "dt = 0.1 s" in ax.get_title():
            assert label.startswith(f"lower: {sel[2] + sel[3]} selected")


def test_plot_grid_draws_the_cells_and_the_captured(two_dt):
    out, _ = two_dt
    result = CliRunner().invoke(main, ["plot", "grid", str(out), "--part", "1"])
    assert result.exit_code == 0, result.output
    path = Path(result.output.strip())
    assert path == out / "plots" / "grid_0001.png" and path.stat().st_size > 10_000
    import matplotlib.image

    pixels = matplotlib.image.imread(path)[..., :3]
    assert np.abs(pixels[..., 0] - pixels[..., 2]).max() > 0.3  # red and blue particles


def test_plot_grid_refuses_a_scattered_run(tmp_path):
    scene = SCENES["sloshing"](dp=0.008, parts=2)
    run = write_run(scene, tmp_path / "run", formats=("bi4",))
    run_pipeline(run, tmp_path / "out", requests=["coherent"])
    result = CliRunner().invoke(main, ["plot", "grid", str(tmp_path / "out"), "--part", "0"])
    assert result.exit_code == EXIT_BAD_INPUT or result.exit_code != 0
    assert "transform" in result.output and "Traceback" not in result.output


def test_paper_table_says_none_beyond_the_cut_when_the_control_moves_more():
    from benchmarks.paper_table import beyond_cut

    assert beyond_cut(5.83) == "83%"
    assert beyond_cut(0.87) == "none (ratio 0.87)"  # was "-15%"
