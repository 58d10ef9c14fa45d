"""``dsph-post plot tracks`` and ``plot movement`` (issue 10): PNGs with content, clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dsph_post.batch import run_pipeline
from dsph_post.cli import EXIT_BAD_INPUT, main
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import SCENES


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("plotmove")
    scene = SCENES["sloshing"](dp=0.008, parts=4)
    run = write_run(scene, root / "run", formats=("bi4",))
    from dsph_post.settings import Settings

    # the scene's flags are the paper detector's (the step method finds about none in it)
    paper = Settings().update({"discontinuities": {"method": "paper"}})
    run_pipeline(run, root / "out", settings=paper)
    return root / "out"


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def assert_non_trivial_png(path: Path) -> None:
    import matplotlib.image

    assert path.is_file() and path.stat().st_size > 10_000
    pixels = matplotlib.image.imread(path)[..., :3]
    assert pixels.shape[0] > 300 and pixels.shape[1] > 600
    assert pixels.std() > 0.05  # not a blank image
    # colour in it (the data), not only black axes on white
    assert np.abs(pixels[..., 0] - pixels[..., 2]).max() > 0.3


def test_plot_tracks_writes_a_png_into_plots(out):
    result = invoke("plot", "tracks", out)
    assert result.exit_code == 0, result.output
    path = Path(result.output.strip())
    assert path == out / "plots" / "tracks.png"
    assert_non_trivial_png(path)


def test_plot_movement_over_all_parts_and_a_selection(out):
    result = invoke("plot", "movement", out)
    assert result.exit_code == 0, result.output
    path = Path(result.output.strip())
    assert path == out / "plots" / "movement.png"
    assert_non_trivial_png(path)
    chosen = invoke("plot", "movement", out, "--parts", "1-2")
    assert chosen.exit_code == 0, chosen.output
    sub = Path(chosen.output.strip())
    assert sub.name == "movement_1_2.png" and sub.read_bytes() != path.read_bytes()
    assert_non_trivial_png(sub)


def test_plot_movement_pools_the_delta_of_the_chosen_parts(out, monkeypatch):
    """What is drawn is the density of the chosen parts' pooled delta (caught at the stairs)."""
    import matplotlib.axes

    from dsph_post.outputs import open_output

    drawn = []
    real = matplotlib.axes.Axes.stairs

    def spy(self, values, edges, **kw):
        drawn.append((kw.get("label", ""), np.asarray(values), np.asarray(edges)))
        return real(self, values, edges, **kw)

    monkeypatch.setattr(matplotlib.axes.Axes, "stairs", spy)
    from dsph_post.plots import plot_movement

    plot_movement(out, parts="0,3", png=out / "plots" / "check.png")
    folder = open_output(out)
    deltas = [folder.arrays(k) for k in (0, 3)]
    every = np.concatenate([a["movement_delta"][a["region"] != -1] for a in deltas])
    lower = np.concatenate([a["movement_delta"][a["region"] == 0] for a in deltas])
    got = [d for d in drawn if d[0].startswith("lower")][0]
    # the default range holds the data: [0, p99] of the pooled delta
    assert got[2][0] == 0.0 and got[2][-1] == pytest.approx(np.percentile(every, 99))
    counts, _ = np.histogram(lower, bins=got[2])
    np.testing.assert_allclose(got[1] * lower.size * np.diff(got[2]), counts, atol=1e-9)
    over = int(np.sum(lower > got[2][-1]))
    assert got[0].startswith(f"lower: {lower.size} selected, {over} above")
    tail = [d for d in drawn if d[0].startswith("lower")][1]  # the real tail: p90 to max
    assert tail[2][0] == pytest.approx(np.percentile(every, 90))
    assert tail[2][-1] == pytest.approx(every.max())


@pytest.mark.parametrize("what", ["tracks", "movement"])
def test_bad_folders_get_one_line_naming_the_folder(out, tmp_path, what):
    missing = tmp_path / "nope"
    result = CliRunner().invoke(main, ["plot", what, str(missing)])
    assert result.exit_code == EXIT_BAD_INPUT
    assert str(missing) in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1
    plain = tmp_path / "plain"
    plain.mkdir()
    result = CliRunner().invoke(main, ["plot", what, str(plain)])
    assert result.exit_code == EXIT_BAD_INPUT and "no manifest.json" in result.output


def test_a_folder_without_movement_outputs_is_refused(out, tmp_path):
    scene = SCENES["sloshing"](dp=0.008, parts=2)
    run = write_run(scene, tmp_path / "run", formats=("bi4",))
    neigh = tmp_path / "neigh"
    run_pipeline(run, neigh, requests=["neighbours"])
    for what, words in (("movement", "no movement outputs"), ("tracks", "no tracks.csv")):
        result = CliRunner().invoke(main, ["plot", what, str(neigh)])
        assert result.exit_code == EXIT_BAD_INPUT, result.output
        assert words in result.output and str(neigh) in result.output
    result = CliRunner().invoke(main, ["plot", "movement", str(out), "--parts", "40-50"])
    assert result.exit_code == EXIT_BAD_INPUT and "--parts 40-50" in result.output
