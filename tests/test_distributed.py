"""Parts on a dask.distributed cluster (``--scheduler``, issue 12 item 5).

A ``LocalCluster`` on loopback (two worker processes) must give the outputs of the serial
run, the workers writing the parts and the main process the series; a scheduler that
cannot be reached, or dask not installed, is a clear error, never a traceback.
"""

from __future__ import annotations

import builtins
import json
import os
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from test_batch_run import assert_same_outputs
from test_batch_run import small_run as small_run  # the fixture: 4 parts of the real 2D run

from dsph_post.batch import DISTRIBUTED_MISSING, run_pipeline
from dsph_post.cli import main
from dsph_post.errors import SettingsError
from dsph_post.settings import Settings

try:  # the optional extra `distributed`, which `make venv` installs
    import distributed
except ImportError:
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        raise  # CI has it: a missing dask there is a failure, not a skip
    pytest.skip("dask.distributed is not installed", allow_module_level=True)


@pytest.fixture(scope="module")
def cluster():
    """Two worker processes, one thread each, all on 127.0.0.1."""
    environ = dict(os.environ)  # dask's nannies set their workers' variables here too
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
        memory_limit=0,
    ) as cluster:
        os.environ.clear()
        os.environ.update(environ)
        yield cluster


def worker_pids(address: str) -> set[int]:
    with distributed.Client(address) as client:
        return set(client.run(os.getpid).values())


@pytest.mark.slow
def test_a_local_cluster_gives_the_outputs_of_the_serial_run(
    small_run: Path, tmp_path: Path, cluster
):
    one = run_pipeline(small_run, tmp_path / "one", parts="0-2")
    settings = Settings()
    settings.run.scheduler = cluster.scheduler_address
    two = run_pipeline(small_run, tmp_path / "two", settings, parts="0-2")
    assert two.counts() == one.counts() == {"done": 3, "skipped": 0, "failed": 0}
    assert_same_outputs(tmp_path / "one", tmp_path / "two", parts=3)
    # the workers computed and wrote the parts; this process wrote the series
    manifest = json.loads((tmp_path / "two" / "manifest.json").read_text())
    made_by = {p["worker"]["pid"] for p in manifest["parts"]}
    assert made_by <= worker_pids(cluster.scheduler_address)
    assert os.getpid() not in made_by
    assert set(two.peak_rss_mib) == {
        f"{p['worker']['pid']}@{p['worker']['host']}" for p in manifest["parts"]
    }
    # how the parts ran is not part of the skip key
    again = run_pipeline(small_run, tmp_path / "one", settings, parts="0-2")
    assert again.counts()["skipped"] == 3


@pytest.mark.slow
def test_scheduler_local_from_the_cli(small_run: Path, tmp_path: Path):
    out = tmp_path / "out"
    environ = dict(os.environ)
    res = CliRunner().invoke(
        main,
        [
            "run",
            str(small_run),
            "-o",
            str(out),
            "--parts",
            "0-1",
            "--scheduler",
            "local",
            "-j",
            "2",
        ],
    )
    assert res.exit_code == 0, res.output
    assert dict(os.environ) == environ, "the cluster's worker variables are not left here"
    assert "2 part(s) processed" in res.output
    assert "peak RSS per worker" in res.output and "(2 workers)" in res.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["settings"]["run"]["scheduler"] == "local"
    assert os.getpid() not in {p["worker"]["pid"] for p in manifest["parts"]}


@pytest.mark.slow
def test_local_cluster_workers_run_numba_on_one_thread():
    """--scheduler local: like a --jobs worker, each runs its kernels on one thread."""
    import numba

    from dsph_post.batch.executors import part_executor

    environ = dict(os.environ)
    with part_executor("local", 2) as (executor, task, _):
        threads = [executor.submit(task, numba.get_num_threads) for _ in range(4)]
        assert [f.result() for f in threads] == [1, 1, 1, 1]
    assert dict(os.environ) == environ
    assert numba.get_num_threads() == numba.config.NUMBA_NUM_THREADS


def test_an_unreachable_scheduler_is_a_clear_error(small_run: Path, tmp_path: Path):
    import dask

    settings = Settings()
    settings.run.scheduler = "tcp://127.0.0.1:9"  # the discard port: nothing listens
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        with pytest.raises(SettingsError, match="cannot reach the dask scheduler at tcp://"):
            run_pipeline(small_run, tmp_path / "out", settings, parts="0")
        res = CliRunner().invoke(
            main,
            [
                "run",
                str(small_run),
                "-o",
                str(tmp_path / "cli"),
                "--parts",
                "0",
                "--scheduler",
                "tcp://127.0.0.1:9",
            ],
        )
    assert res.exit_code != 0
    assert "cannot reach the dask scheduler at tcp://127.0.0.1:9" in res.output
    assert "dask scheduler" in res.output and "Traceback" not in res.output


def test_without_dask_the_error_says_what_to_install(small_run: Path, tmp_path: Path, monkeypatch):
    import importlib.util

    find_spec = importlib.util.find_spec
    real_import = builtins.__import__
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: None if name == "distributed" else find_spec(name, *a),
    )
    settings = Settings()
    settings.run.scheduler = "local"
    with pytest.raises(SettingsError, match=r"pip install 'dsph-post\[distributed\]'"):
        run_pipeline(small_run, tmp_path / "out", settings)
    assert not (tmp_path / "out").exists(), "refused before the output folder was made"
    res = CliRunner().invoke(
        main, ["run", str(small_run), "-o", str(tmp_path / "cli"), "--scheduler", "local"]
    )
    assert res.exit_code != 0 and DISTRIBUTED_MISSING in res.output
    # and where the module is found but cannot be imported
    monkeypatch.setattr(importlib.util, "find_spec", find_spec)

    def no_distributed(name, *args, **kwargs):
        if name == "distributed":
            raise ImportError("No module named 'distributed'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_distributed)
    monkeypatch.delitem(sys.modules, "distributed", raising=False)
    with pytest.raises(SettingsError, match=r"pip install 'dsph-post\[distributed\]'"):
        run_pipeline(small_run, tmp_path / "out2", settings, parts="0")
