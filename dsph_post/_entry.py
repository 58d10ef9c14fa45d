"""The ``dsph-post`` console script: SIGINT / SIGTERM said from its first line on.

Importing the CLI (click, the commands) takes about 0.14 s of the 0.23 s a command needs
to start; a Ctrl-C then gave Python's ``KeyboardInterrupt`` traceback through the imports
(11 of 30 signals sent 0.08-0.2 s after the start: issue 27, deliverable 2). Here the
handlers go in before that import: a signal while the CLI loads, nothing written yet,
prints one line and exits 130 / 143. The CLI's own handlers (``cli._Main``, the batch's)
replace them while a command runs. Once the command is over, a signal while Python ends
is ignored, so the exit code stays the command's (a second Ctrl-C after a batch's
closing line gave -2, a death by SIGINT, instead of the 143 of the SIGTERM that stopped
it). Only Python's own start-up (about 0.08 s, before this module runs) is left.
"""

from __future__ import annotations

import os
import signal

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _early(signum: int, frame) -> None:
    os.write(2, f"dsph-post: interrupted ({signal.Signals(signum).name})\n".encode())
    os._exit(128 + signum)


def install() -> None:
    """The handlers of the import: one line, then exit 130 / 143 (nothing to save yet)."""
    for signum in SIGNALS:
        signal.signal(signum, _early)


def main() -> None:
    """The console script (``pyproject.toml``): :func:`dsph_post.cli.main` behind the handlers."""
    install()
    try:
        from .cli import main as cli

        cli()
    finally:
        for signum in SIGNALS:  # the command is over: its exit code stands
            signal.signal(signum, signal.SIG_IGN)
