"""The ``beaconloc`` command line: one Typer app, one subcommand per job.

Progress bars and logs go to stderr; tables and results to stdout.
"""
from __future__ import annotations

from typing import Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Localize mobile robots from beacons (2D LiDAR, UWB ranges, bearings).")


def _version_callback(value: bool):
    if value:
        from beaconloc import __version__, core_version
        typer.echo(f"beaconloc {__version__} (core {core_version()})")
        raise typer.Exit()


@app.callback()
def _root(version: Optional[bool] = typer.Option(None, "--version", callback=_version_callback,
                                                 is_eager=True, help="Print the version; proves the compiled core loads.")):
    """beaconloc: beacon-based localization."""


def main():  # console-script entry point
    app()


if __name__ == "__main__":
    main()
