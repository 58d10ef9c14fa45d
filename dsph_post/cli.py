"""The command line: ``dsph-post``. The only place that prints and sets exit codes."""

from __future__ import annotations

import click

from . import __version__


@click.group()
@click.version_option(__version__, prog_name="dsph-post")
def main() -> None:
    """Post-process DualSPHysics outputs: discontinuities, coherent vorticity, movement."""
