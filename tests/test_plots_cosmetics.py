"""What a demanding user saw in the figures (issue 27): counts that say what they count,
"1 part", whole-number ticks on axes of counts, legends beside the data, titles that fit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import dsph_post as dp
from dsph_post import plots
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import scene_sloshing


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> dict[str, Path]:
    """A small sloshing run (walls and fluid) into a folder of 3 parts and one of 1 part."""
    root = tmp_path_factory.mktemp("cosmetics")
    run = write_run(scene_sloshing(dp=0.01, parts=3, seed=1), root / "run", formats=("bi4",))
    paper = {"discontinuities": {"method": "paper"}}  # many flags on this scene
    out = {}
    for name, parts in (("three", "0-2"), ("one", "1")):
        dp.run(run, root / name, parts=parts, **paper)
        out[name] = root / name
    return out


def _figure(monkeypatch, draw):
    import matplotlib.pyplot as plt

    figs = []
    monkeypatch.setattr(plt, "close", lambda fig=None: figs.append(fig))
    draw()
    monkeypatch.undo()
    (fig,) = figs  # as saved: drawing it again lets the layout settle differently
    return fig


def _fluid(folder: Path) -> tuple[int, int]:
    arrays = dp.open_output(folder).arrays(max(dp.open_output(folder).numbers))
    return int(np.count_nonzero(arrays["Type"] == 3)), int(arrays["Type"].size)


def test_plural():
    assert plots.plural(1, "part") == "1 part" and plots.plural(3, "part") == "3 parts"
    assert plots.plural(0, "part") == "0 parts"


@pytest.mark.slow  # 2-3 s a figure quiet, 10 s at load 8
@pytest.mark.parametrize("name, parts", [("three", "3 parts"), ("one", "1 part")])
def test_tracks_counts_fluid_particles_in_whole_numbers(name, parts, folders, monkeypatch):
    folder = folders[name]
    fig = _figure(monkeypatch, lambda: plots.plot_tracks(folder, folder / "t.png"))
    n_fluid, n_all = _fluid(folder)
    assert n_fluid < n_all  # the scene has walls: the count must not include them
    assert fig.axes[0].patches  # some particles were flagged: the histogram has bars
    title = fig.axes[0].get_title()
    assert title.endswith(f"of {n_fluid} fluid particles discontinuous at least once ({parts})")
    for ax in fig.axes[:2]:
        assert ax.get_ylabel() == "fluid particles"
        ticks = [t for t in ax.get_xticks() if ax.get_xlim()[0] <= t <= ax.get_xlim()[1]]
        assert ticks and all(float(t).is_integer() for t in ticks), ticks
    colourbar = fig.axes[-1]
    assert colourbar.get_ylabel() == "disc_parts up to this part"
    ticks = [
        t for t in colourbar.get_yticks() if colourbar.get_ylim()[0] <= t <= colourbar.get_ylim()[1]
    ]
    assert ticks and all(float(t).is_integer() for t in ticks), ticks


def _inside(fig, ax, artist) -> bool:
    """Does ``artist``'s box overlap the axes' box (on the drawn figure)?"""
    renderer = fig.canvas.get_renderer()
    a, b = artist.get_window_extent(renderer), ax.get_window_extent(renderer)
    return a.overlaps(b)


@pytest.mark.slow
def test_coherent_legend_beside_the_data_and_the_title_inside_the_figure(folders, monkeypatch):
    folder = folders["three"]
    fig = _figure(monkeypatch, lambda: plots.plot_coherent(folder, 1, folder / "c.png"))
    ax = [a for a in fig.axes if a.get_legend() is not None][-1]
    assert not _inside(fig, ax, ax.get_legend())
    fig.set_dpi(110)  # plot coherent's PNG
    renderer = fig.canvas.get_renderer()
    title = fig._suptitle.get_window_extent(renderer)
    assert 0 <= title.x0 and title.x1 <= renderer.width  # not cut off at either end
    assert_labels_inside(fig)


def assert_labels_inside(fig, dpi: float = 110) -> None:
    """Every axis label and tick label of the figure lies within it (none clipped)."""
    fig.set_dpi(dpi)  # the PNG's: the layout made when it was saved, measured at its dpi
    renderer = fig.canvas.get_renderer()
    width = renderer.width
    for ax in fig.axes:
        texts = [ax.yaxis.label, ax.xaxis.label, *ax.get_yticklabels()]
        for text in texts:
            if not text.get_text() or not text.get_visible():
                continue
            extent = text.get_window_extent(renderer)
            assert -1 <= extent.x0 and extent.x1 <= width + 1, text.get_text()


@pytest.mark.slow
def test_movement_title_says_parts(folders, monkeypatch):
    folder = folders["three"]
    fig = _figure(monkeypatch, lambda: plots.plot_movement(folder, None, folder / "m.png"))
    assert "part(s)" not in fig.axes[0].get_title()
    assert " parts " in fig.axes[0].get_title() or " part " in fig.axes[0].get_title()


@pytest.mark.slow
def test_tracks_without_flags_warns_nothing(tmp_path: Path, monkeypatch):
    """No flagged particle (a floor no step reaches): no log-scale warning."""
    import warnings

    run = write_run(scene_sloshing(dp=0.02, parts=1, seed=1), tmp_path / "run", formats=("bi4",))
    dp.run(run, tmp_path / "out", stages=["discontinuities"], discontinuities={"floor_factor": 1e6})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = _figure(monkeypatch, lambda: plots.plot_tracks(tmp_path / "out", tmp_path / "t.png"))
    assert fig.axes[0].get_title().startswith("0 of ")
    assert fig.axes[0].get_yscale() == "linear"
