"""The ``beaconloc`` command line: one Typer app, one subcommand per job.

Progress bars and logs go to stderr; tables and results to stdout.
"""
from __future__ import annotations

from pathlib import Path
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


@app.command()
def evaluate(poses: Path = typer.Argument(..., help="POSES.csv written by `beaconloc localize`."),
             truth: Path = typer.Option(..., "--truth", help="TRUTH.csv with stamp,x,y,theta."),
             out: Optional[Path] = typer.Option(None, "--out", help="Folder for metrics.json, errors.csv "
                                                "and the figures (default: the folder of POSES.csv)."),
             max_dt: float = typer.Option(0.05, "--max-dt", help="Largest gap (s) from a row's stamp to "
                                          "the nearest truth stamp for the row to be evaluated."),
             json_out: bool = typer.Option(False, "--json", help="Print the metrics as JSON instead of a table.")):
    """Position and heading errors of POSES.csv against TRUTH.csv: table, metrics.json, errors.csv, plots."""
    import json as _json

    from rich.console import Console

    from beaconloc.evaluate import evaluate as _evaluate, write_errors_csv, write_figures, write_metrics
    from beaconloc.formats import FormatError

    err = Console(stderr=True)
    try:
        result = _evaluate(poses, truth, max_dt=max_dt)
    except (FormatError, ValueError) as e:
        err.print(f"[red]error:[/red] {e}", highlight=False)
        raise typer.Exit(2)
    out_dir = out if out is not None else poses.parent
    written = [write_metrics(result, out_dir / "metrics.json"), write_errors_csv(result, out_dir / "errors.csv")]
    written += write_figures(result, out_dir)
    if json_out:
        typer.echo(_json.dumps(result.to_dict(), indent=2))
    else:
        Console().print(result.format_table())
    err.print("wrote " + ", ".join(str(p) for p in written), highlight=False)


def main():  # console-script entry point
    app()


if __name__ == "__main__":
    main()
