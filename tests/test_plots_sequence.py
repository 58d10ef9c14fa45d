"""``plot sequence`` draws what the run's detector tested (issue 22 follow-up).

``method = "step"`` (METHOD.md 3.1): the residuals in rank order with the spikes, the
standardised statistic against the split with its critical value, the break and the
p-value; ``method = "paper"`` (3.2): the coif1 details with the noise level and the FDR
threshold. The method is the part's ``disc_method`` in the manifest.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import dsph_post as dp
from dsph_post.frame import FLUID
from dsph_post.plots import _row_lists, plot_sequence, sequence_of, step_profile

CASE = "CaseOpenFtMove"
PART = 1  # t = 0.01 s: the start-up transient, 9% flagged (parts 2-3: 0.1%)


@pytest.fixture(scope="module")
def one_part(run2d: Path, tmp_path_factory) -> Path:
    dst = tmp_path_factory.mktemp("seq") / f"{CASE}_out"
    (dst / "data").mkdir(parents=True)
    shutil.copy(run2d / f"{CASE}.xml", dst)
    shutil.copy(run2d / "data" / f"Part_{PART:04d}.bi4", dst / "data")
    return dst


@pytest.fixture(scope="module")
def analysed(one_part: Path):
    return dp.analyse(one_part, ["discontinuities"], part=PART)


def test_the_profile_is_what_the_detector_tested(analysed):
    """The figure's curve recomputes the statistic: its maximum is the detector's disc_stat.

    If the step statistic changes (detector/step.py), this fails until the figure follows.
    """
    res = analysed.results["discontinuities"]
    ctx = type("Ctx", (), {})()
    ctx.results, ctx.frame = analysed.results, analysed.part.frame
    tested = np.flatnonzero(res.disc_status == 0)
    flagged = np.flatnonzero(res.disc_count > 0)
    assert tested.size > 1000 and flagged.size > 20
    rows = np.unique(np.r_[tested[:: max(1, tested.size // 150)], flagged[:60]])
    starts = np.r_[0, np.cumsum(res.seq_len)]
    spiked = 0
    for c in rows:  # a test-only loop over a sample of particles
        seq = sequence_of(ctx, int(c))
        indices, disp = _row_lists(ctx, int(c))
        spike = res.spike[starts[c] : starts[c + 1]]
        spiked += bool(spike.any())
        prof = step_profile(seq, disp, ctx.frame.ptype[indices] == FLUID, spike)
        assert prof["stat"].max() == pytest.approx(res.disc_stat[c], rel=1e-9, abs=1e-12)
        if res.disc_count[c]:
            assert prof["split"][int(np.argmax(prof["stat"]))] == res.disc_first[c]
            assert prof["residual"][spike].size == res.disc_spikes[c]
    assert spiked > 0  # the sample holds sequences with spikes


def _figure(monkeypatch, out: Path, idp: int, tmp_path: Path):
    import matplotlib.pyplot as plt

    figs = []
    close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: figs.append(fig))
    png = plot_sequence(out, PART, idp, tmp_path / f"s{idp}.png")
    monkeypatch.setattr(plt, "close", close)
    assert png.is_file()
    (fig,) = figs
    return fig


@pytest.mark.slow
@pytest.mark.parametrize("method", ["step", "paper"])
def test_the_panels_follow_the_runs_method(method, one_part: Path, tmp_path: Path, monkeypatch):
    out = tmp_path / "out"
    settings = tmp_path / "s.toml"
    settings.write_text(f'[discontinuities]\nmethod = "{method}"\n', encoding="utf-8")
    dp.run(one_part, out, stages=["discontinuities"], settings=settings)
    table = dp.open_output(out).table(PART, "flagged")
    idp = int(table["Idp"].iloc[0])
    fig = _figure(monkeypatch, out, idp, tmp_path)
    ylabels = [ax.get_ylabel() for ax in fig.axes]
    assert f"(method {method})" in fig.axes[0].get_title()
    if method == "step":
        assert len(fig.axes) == 3 and ylabels[2] == "$T_k$"
        assert ylabels[1].startswith("residual of")
        legend = " ".join(t.get_text() for t in fig.axes[2].get_legend().get_texts())
        assert "critical value at level 0.01" in legend and "p = " in legend
        assert fig.axes[2].get_title() == "the test: flagged"
        break_x = [ln.get_xdata()[0] for ln in fig.axes[0].lines if ln.get_color() == "red"]
        assert break_x == [int(table["disc_first"].iloc[0]) + 0.5]
    else:
        assert len(fig.axes) == 2 and ylabels[1].startswith("|detail coefficient|")
    # the method is the manifest's: a folder says paper, the panels are the paper's
    if method == "step":
        manifest = json.loads((out / "manifest.json").read_text())
        manifest["settings"]["discontinuities"]["method"] = "paper"
        for p in manifest["parts"]:
            p["summary"]["disc_method"] = "paper"
        (out / "manifest.json").write_text(json.dumps(manifest))
        fig = _figure(monkeypatch, out, idp, tmp_path)
        assert len(fig.axes) == 2 and "(method paper)" in fig.axes[0].get_title()
