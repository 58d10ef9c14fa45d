"""Every ``plot`` command of the ParaView branch on the shared 3D run (the v5.4 dam break).

``plot coherent`` used to end in a traceback on every 3D output (the 3D coefficients have
three components); ``plot tracks`` and ``plot sequence`` must draw a 3D run too. Projections
on a plane, slices through one, and a component of the vectors.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from dsph_post.cli import EXIT_BAD_INPUT, main
from dsph_post.plots import plane_view

DAMBREAK = "v5.4-CaseDambreak3D_dp0.02_out"


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def _image(path: Path) -> np.ndarray:
    import matplotlib.image as mpimg

    return mpimg.imread(path)[..., :3]


def _colours(image: np.ndarray) -> int:
    return len(np.unique((image * 255).astype(np.uint8).reshape(-1, 3), axis=0))


@pytest.fixture(scope="module")
def out3d(dsph_data: Path, tmp_path_factory) -> Path:
    """Parts 10 and 20 of the 3D dam break, every stage."""
    out = tmp_path_factory.mktemp("dam3d") / "out"
    result = invoke("run", dsph_data / DAMBREAK, "-o", out, "--parts", "10,20")
    assert result.exit_code == 0, result.output
    return out


def test_plane_view_projects_and_slices():
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 2.0], [2.0, 0.52, 1.0]])
    u, w, keep, caption = plane_view(pts, "xz")
    assert keep.all() and caption == "xz projection"
    np.testing.assert_array_equal(u, pts[:, 0])
    np.testing.assert_array_equal(w, pts[:, 2])
    u, w, keep, caption = plane_view(pts, "xz", slice_at=0.5, spacing=0.05)
    assert keep.tolist() == [False, True, True] and caption.startswith("slice y = 0.5")
    u, w, keep, _ = plane_view(pts, "yz", slice_at=1.0, spacing=0.1)
    assert keep.tolist() == [False, True, False]
    np.testing.assert_array_equal(u, pts[:, 1])


@pytest.mark.slow
@pytest.mark.realdata
def test_plot_coherent_3d_magnitude_projection(out3d: Path):
    result = invoke("plot", "coherent", out3d, "--part", "20")
    assert result.exit_code == 0, result.output
    png = out3d / "plots" / "coherent_0020.png"
    assert result.output.strip().splitlines()[-1] == str(png)
    image = _image(png)
    assert image.std() > 0.05 and _colours(image) > 200
    red = (image[..., 0] > 0.9) & (image[..., 1] < 0.1) & (image[..., 2] < 0.1)
    assert red.sum() > 200  # coherent particles with a discontinuity


@pytest.mark.slow
@pytest.mark.realdata
@pytest.mark.parametrize(
    "args", [["--component", "y", "--slice", "0.35"], ["--component", "x", "--plane", "xy"]]
)
def test_plot_coherent_3d_component_and_slice(out3d: Path, tmp_path: Path, args):
    png = tmp_path / "c.png"
    result = invoke("plot", "coherent", out3d, "--part", "20", "--png", png, *args)
    assert result.exit_code == 0, result.output
    image = _image(png)
    assert image.std() > 0.05 and _colours(image) > 100
    # a signed component gets the diverging map: its dark red and dark blue ends
    darkred = (image[..., 0] > 0.45) & (image[..., 1] < 0.1) & (image[..., 2] < 0.15)
    darkblue = (image[..., 2] > 0.3) & (image[..., 0] < 0.1) & (image[..., 1] < 0.25)
    assert darkred.sum() > 20 and darkblue.sum() > 20, (darkred.sum(), darkblue.sum())


@pytest.mark.slow
@pytest.mark.realdata
def test_plot_coherent_3d_bad_slice_is_one_line(out3d: Path):
    result = invoke("plot", "coherent", out3d, "--part", "20", "--slice", "5")
    assert result.exit_code == EXIT_BAD_INPUT
    assert "slice y = 5 m holds no particle" in result.output
    result = invoke("plot", "coherent", out3d, "--part", "20", "--plane", "xy", "--slice", "0.4")
    assert result.exit_code == EXIT_BAD_INPUT
    assert "holds no fluid particle" in result.output and "Traceback" not in result.output


@pytest.mark.slow
@pytest.mark.realdata
@pytest.mark.parametrize("args", [[], ["--plane", "xy", "--slice", "0.05"]])
def test_plot_tracks_3d(out3d: Path, tmp_path: Path, args):
    png = tmp_path / "t.png"
    result = invoke("plot", "tracks", out3d, "--png", png, *args)
    assert result.exit_code == 0, result.output
    image = _image(png)
    assert image.std() > 0.05 and _colours(image) > 100


@pytest.mark.slow
@pytest.mark.realdata
def test_plot_sequence_3d(out3d: Path, tmp_path: Path):
    flagged = pd.read_csv(out3d / "parts" / "CaseDambreak_0020_flagged.csv")
    idp = int(flagged["Idp"].iloc[0])
    png = tmp_path / "s.png"
    result = invoke("plot", "sequence", out3d, "--part", "20", "--idp", idp, "--png", png)
    assert result.exit_code == 0, result.output
    image = _image(png)
    assert image.std() > 0.05
    red = (image[..., 0] > 0.8) & (image[..., 1] < 0.2) & (image[..., 2] < 0.2)
    assert red.sum() > 50  # the break's line


@pytest.mark.slow
@pytest.mark.realdata
def test_plot_coherent_yz_keeps_its_axis_labels(out3d: Path, tmp_path: Path, monkeypatch):
    """The yz view of the dam break cut the z label and its ticks off (the figure's left)."""
    import matplotlib.pyplot as plt
    from test_plots_cosmetics import assert_labels_inside

    from dsph_post.plots import plot_coherent

    figs = []
    monkeypatch.setattr(plt, "close", lambda fig=None: figs.append(fig))
    plot_coherent(out3d, 20, tmp_path / "yz.png", plane="yz")
    monkeypatch.undo()
    (fig,) = figs  # as saved (drawing it again lets the layout settle differently)
    assert [ax.get_ylabel() for ax in fig.axes[:3]] == ["z [m]"] * 3
    assert_labels_inside(fig)
