"""The console script handles SIGINT / SIGTERM before it imports the CLI (issue 27, item 5).

Importing the CLI (click, the commands) is most of a command's start-up; a Ctrl-C then
gave Python's ``KeyboardInterrupt`` traceback through the imports (11 of 30 signals sent
0.08-0.2 s after the start). Each test runs the console script as ``pyproject.toml`` names
it, in a process of its own, with a signal sent as a given module is imported.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = """
import importlib, os, signal, sys
class SignalOnImport:
    def find_spec(self, name, path=None, target=None):
        if name == {module!r}:
            os.kill(os.getpid(), getattr(signal, {signal!r}))
        return None
sys.meta_path.insert(0, SignalOnImport())
module, func = {entry!r}.split(":")
sys.argv = ["dsph-post", *{args!r}]
getattr(importlib.import_module(module), func)()
"""


def console_script() -> str:
    data = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    return data["project"]["scripts"]["dsph-post"]


def run_script(module: str, name: str, args: list[str]) -> subprocess.CompletedProcess:
    code = SCRIPT.format(module=module, signal=name, entry=console_script(), args=args)
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120
    )


@pytest.mark.parametrize(("name", "code"), [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_while_the_cli_is_imported_gives_one_line(name: str, code: int):
    done = run_script("click", name, ["info", "sample_data/CaseSloshing_out"])
    assert done.returncode == code, done.stderr
    assert done.stderr == f"dsph-post: interrupted ({name})\n"


def test_a_command_runs_behind_the_handlers_and_its_exit_code_stands():
    done = run_script("not imported", "SIGINT", ["info", "sample_data/CaseSloshing_out"])
    assert done.returncode == 0, done.stderr
    assert "CaseSloshing" in done.stdout
    code = (
        "import signal, sys\n"
        "from dsph_post._entry import main\n"
        "sys.argv = ['dsph-post', '--version']\n"
        "try:\n    main()\nexcept SystemExit as exc:\n"
        "    print(exc.code, signal.getsignal(signal.SIGINT) is signal.SIG_IGN,\n"
        "          signal.getsignal(signal.SIGTERM) is signal.SIG_IGN)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert done.stdout.splitlines()[-1] == "0 True True", done.stdout + done.stderr
