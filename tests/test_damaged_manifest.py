"""A hand-damaged manifest gives a clear message, never a traceback (issue 27, defect 6).

Before: a record without ``summary``, ``outputs`` or ``settings`` given as strings, a part
number as a string, a ``vtp`` as a number and a deeply nested array ended in KeyError,
TypeError, AttributeError or RecursionError tracebacks in ``run``, ``plot`` and
``dp.open_output``; a record added twice listed one ``.vtp`` twice in the ``.pvd``.
"""

from __future__ import annotations

import copy
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

import dsph_post as dp
from dsph_post.cli import EXIT_BAD_INPUT, main
from dsph_post.errors import DsphPostError

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data" / "CaseSloshing_out"
RUN = ["--parts", "0-1", "--stages", "discontinuities"]


def _record(change):
    def mutate(d):
        change(d["parts"][0])
        return d

    return mutate


def _top(key, value):
    def mutate(d):
        d[key] = value
        return d

    return mutate


def _twice(d):
    d["parts"].append(copy.deepcopy(d["parts"][0]))
    return d


MUTATIONS = {
    "no summary": _record(lambda r: r.pop("summary")),
    "summary a string": _record(lambda r: r.__setitem__("summary", "x")),
    "outputs a string": _record(lambda r: r.__setitem__("outputs", "x")),
    "settings a string": _top("settings", "x"),
    "a settings section a string": lambda d: (d["settings"].__setitem__("output", "x"), d)[1],
    "part a string": _record(lambda r: r.__setitem__("part", "1")),
    "time a string": _record(lambda r: r.__setitem__("time", "x")),
    "vtp a number": _record(lambda r: r.__setitem__("vtp", 3)),
    "vtp outside the folder": _record(lambda r: r.__setitem__("vtp", "/etc/passwd")),
    "case a path": _top("case", "../../x"),
    "a record twice": _twice,
    # found re-testing the issue: run's summary.csv ended in pandas' "unhashable type"
    "a summary value a table": _record(lambda r: r["summary"].__setitem__("flagged", {"a": 1})),
    "a summary value a list": _record(lambda r: r["summary"].__setitem__("flagged", [1])),
}


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("manifest") / "base"
    res = CliRunner().invoke(main, ["run", str(SAMPLE), "-o", str(out), *RUN])
    assert res.exit_code == 0, res.output
    return out


def damaged(base: Path, tmp_path: Path, text: str) -> Path:
    out = tmp_path / "out"
    shutil.copytree(base, out)
    (out / "manifest.json").write_text(text, encoding="utf-8")
    return out


def no_traceback(args: list[str]) -> str:
    res = CliRunner().invoke(main, args)
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    assert res.exit_code in (0, EXIT_BAD_INPUT), res.output
    return res.output


@pytest.mark.slow
@pytest.mark.parametrize("name", list(MUTATIONS))
def test_a_damaged_manifest_is_named_in_every_reader(base: Path, tmp_path: Path, name: str):
    data = MUTATIONS[name](json.loads((base / "manifest.json").read_text()))
    out = damaged(base, tmp_path, json.dumps(data))
    try:
        folder = dp.open_output(out)
        folder.summary(), folder.settings()
        for rec in folder.parts:
            folder.arrays(rec["part"])
        assert name == "no summary", "opened"  # readers do not need a record's summary
    except DsphPostError as exc:
        assert "manifest.json: damaged manifest: " in str(exc)
    no_traceback(["plot", "tracks", str(out), "--png", str(tmp_path / "t.png")])
    no_traceback(["plot", "sequence", str(out), "--part", "0", "--idp", "2000"])
    said = no_traceback(["run", str(SAMPLE), "-o", str(out), *RUN])
    assert "damaged manifest" in said, said


def test_a_deeply_nested_manifest_is_named(base: Path, tmp_path: Path):
    out = damaged(base, tmp_path, '{"parts": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(DsphPostError, match="JSON nested too deeply"):
        dp.open_output(out)


def test_a_damaged_manifest_is_refused_without_a_word_of_recomputing(base: Path, tmp_path: Path):
    # found re-testing the issue: the warning said "every part is recomputed", then the
    # batch refused the folder ("no readable manifest.json ... Give --force")
    data = MUTATIONS["no summary"](json.loads((base / "manifest.json").read_text()))
    out = damaged(base, tmp_path, json.dumps(data))
    said = no_traceback(["run", str(SAMPLE), "-o", str(out), *RUN])
    assert "parts[0] (a finished part) has no 'summary'" in said, said
    assert "recomputed" not in said and "a damaged manifest.json" in said, said
    assert "Give --force" in said, said
    said = no_traceback(["run", str(SAMPLE), "-o", str(out), *RUN, "--force"])
    assert "2 part(s) processed" in said, said


def _cli(args: list[str]) -> subprocess.CompletedProcess:
    """The console script in a process of its own (VTK writes its errors to fd 2)."""
    code = "from dsph_post._entry import main; main()"
    return subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT, timeout=120
    )


@pytest.mark.slow
def test_a_damaged_output_is_named_with_what_to_do_in_every_reader(base: Path, tmp_path: Path):
    """Found re-testing the issue (deliverable 3): a cut ``.vtp`` gave ``paraview`` "point
    array 'disc_count' missing (present in the first part)" and the other readers "not a
    readable VTK XML PolyData file", none saying what to do, below some 20 lines of VTK's
    own errors; a cut ``.pvd`` let ``paraview`` write a script that opens it."""
    out = tmp_path / "out"
    shutil.copytree(base, out)
    vtp = out / "vtp" / "CaseSloshing_0001.vtp"
    vtp.write_bytes(vtp.read_bytes()[:3000])
    for args in (["paraview", str(out)], ["export", str(out), "-o", str(tmp_path / "x")]):
        done = _cli(args)
        assert done.returncode == EXIT_BAD_INPUT, done.stderr
        assert done.stderr.count("\n") == 1 and "ERR|" not in done.stderr, done.stderr
        assert f"{vtp}: not a readable VTK XML PolyData file" in done.stderr, done.stderr
        assert "the same `dsph-post run` command repairs the folder" in done.stderr
    with pytest.raises(DsphPostError, match="the same `dsph-post run` command repairs"):
        dp.open_output(out).arrays(1)
    shutil.rmtree(out)
    shutil.copytree(base, out)
    (out / "CaseSloshing.pvd").write_text("<?xml", encoding="utf-8")
    done = _cli(["paraview", str(out)])
    assert done.returncode == EXIT_BAD_INPUT, done.stderr
    assert "CaseSloshing.pvd: does not list the manifest's parts (damaged?)" in done.stderr
    assert not list(out.glob("view_*.py"))
