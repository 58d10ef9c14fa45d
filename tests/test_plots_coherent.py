"""``dsph-post plot coherent OUT --part N``: the paper's figs 4 and 5 from a run's outputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dsph_post.cli import EXIT_BAD_INPUT, main
from dsph_post.errors import InputError, SettingsError
from dsph_post.plots import plot_coherent


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def one_line_error(result, *needles: str) -> str:
    assert result.exit_code == EXIT_BAD_INPUT, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("dsph-post: error: "), result.output
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def coherent_out(run2d: Path, tmp_path_factory) -> Path:
    """Part 5 of the real 2D run with the coherent and discontinuities stages."""
    root = tmp_path_factory.mktemp("coh")
    out = root / "out"
    # the figure's red is coherent and discontinuous: the paper detector's flags (many more
    # in this 2D run than the step method's)
    paper = root / "paper.toml"
    paper.write_text('[discontinuities]\nmethod = "paper"\n')
    result = invoke(
        "run", run2d, "-o", out, "--parts", "5", "--stages", "coherent,disc_count",
        "--settings", paper,
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    return out


def _image(path: Path) -> np.ndarray:
    import matplotlib.image as mpimg

    return mpimg.imread(path)[..., :3]


@pytest.mark.realdata
@pytest.mark.slow
def test_plot_coherent_writes_a_non_blank_png(coherent_out: Path):
    result = invoke("plot", "coherent", coherent_out, "--part", "5")
    assert result.exit_code == 0, result.output
    png = coherent_out / "plots" / "coherent_0005.png"
    assert result.output.strip().splitlines()[-1] == str(png)
    image = _image(png)
    assert image.shape[0] > 600 and image.shape[1] > 800
    assert image.std() > 0.05  # not a blank page
    # the three things drawn: the red of the coherent particles with a discontinuity, the
    # blue of the other coherent ones, and the diverging map's colours of the vorticity
    red = (image[..., 0] > 0.9) & (image[..., 1] < 0.1) & (image[..., 2] < 0.1)
    blue = np.all(np.abs(image - np.array([0x4A, 0x90, 0xD9]) / 255) < 0.02, axis=-1)
    assert red.sum() > 200 and blue.sum() > 2000, (red.sum(), blue.sum())
    assert len(np.unique((image * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 200


@pytest.mark.realdata
def test_plot_coherent_png_option_and_counts(coherent_out: Path, tmp_path: Path):
    png = tmp_path / "fig" / "c.png"
    assert plot_coherent(coherent_out, 5, png) == png
    assert _image(png).std() > 0.05
    manifest = json.loads((coherent_out / "manifest.json").read_text())
    row = manifest["parts"][0]["summary"]
    assert row["low_cut"] < row["high_cut"]  # the cuts the figure reads exist


@pytest.mark.realdata
def test_plot_coherent_without_disc_count(run2d: Path, tmp_path: Path):
    out = tmp_path / "out"
    assert invoke("run", run2d, "-o", out, "--parts", "4", "--stages", "coherent").exit_code == 0
    assert _image(plot_coherent(out, 4)).std() > 0.05


@pytest.mark.realdata
def test_plot_coherent_bad_input(coherent_out: Path, run2d: Path, tmp_path: Path):
    one_line_error(invoke("plot", "coherent", tmp_path, "--part", "5"), str(tmp_path), "manifest")
    one_line_error(
        invoke("plot", "coherent", coherent_out, "--part", "7"),
        str(coherent_out),
        "part 7 is not in this output",
    )
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "manifest.json").write_text("{not json")
    one_line_error(invoke("plot", "coherent", broken, "--part", "5"), "manifest.json", "JSON")
    # a run without the coherent stage
    plain = tmp_path / "plain"
    assert invoke("run", run2d, "-o", plain, "--parts", "5", "--stages", "vorticity").exit_code == 0
    line = one_line_error(invoke("plot", "coherent", plain, "--part", "5"), str(plain))
    assert "wavelet_coeff" in line and "coherent" in line
    with pytest.raises(SettingsError, match="wavelet_coeff"):
        plot_coherent(plain, 5)
    # the part's .vtp gone
    gone = tmp_path / "gone"
    assert invoke("run", run2d, "-o", gone, "--parts", "5", "--stages", "coherent").exit_code == 0
    for vtp in (gone / "vtp").glob("*.vtp"):
        vtp.unlink()
    with pytest.raises(InputError, match="no such file"):
        plot_coherent(gone, 5)
