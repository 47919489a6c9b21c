"""The ``beaconloc`` command line: one Typer app, one subcommand per job.

Progress bars and logs go to stderr; tables and results to stdout.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Localize mobile robots from beacons (2D LiDAR, UWB ranges, bearings).")


def _version_callback(value: bool):
    if value:
        from beaconloc import __version__, _core, core_version
        typer.echo(f"beaconloc {__version__} (core {core_version()}, {_core.simd_paths()})")
        raise typer.Exit()


@app.callback()
def _root(version: Optional[bool] = typer.Option(None, "--version", callback=_version_callback,
                                                 is_eager=True, help="Print the version; proves the compiled core loads.")):
    """beaconloc: beacon-based localization."""


@app.command()
def demo(out: Path = typer.Option(Path("out/demo"), "--out", help="Folder for the poses, TRUTH.csv and figures."),
         seconds: float = typer.Option(60.0, "--seconds", help="Length of the simulated drive (s)."),
         seed: int = typer.Option(0, "--seed", help="Random seed of the simulation.")):
    """The main job: a drive through the Robot@Factory Lite world, localized by odometry alone, by single
    scans and by the EKF; prints the accuracy table (with the Cramer-Rao bound) and writes poses and figures."""
    from rich.console import Console

    from beaconloc.jobs.demo import print_demo_table, run_demo

    if not (math.isfinite(seconds) and seconds > 0):
        _fail(f"--seconds must be a finite positive number, got {seconds}")
    import sys

    _out_folder(out)

    result = run_demo(out, seconds=seconds, seed=seed, progress=True)
    print_demo_table(result, Console(width=None if sys.stdout.isatty() else 150))
    Console(stderr=True, soft_wrap=True).print("wrote " + ", ".join(str(p) for p in result.files), highlight=False)


@app.command()
def evaluate(poses: Path = typer.Argument(..., help="POSES.csv written by `beaconloc localize`."),
             truth: Path = typer.Option(..., "--truth", help="TRUTH.csv with stamp,x,y,theta."),
             out: Optional[Path] = typer.Option(None, "--out", help="Folder for metrics.json, errors.csv "
                                                "and the figures (default: the folder of POSES.csv)."),
             max_dt: float = typer.Option(0.05, "--max-dt", help="Largest gap (s) from a row's stamp to "
                                          "the nearest truth stamp for the row to be evaluated."),
             json_out: bool = typer.Option(False, "--json", help="Print the metrics as JSON instead of a table."),
             align: str = typer.Option("none", "--align", help="none; offset: fit and remove one constant "
                                       "robot-frame offset T_ours_theirs (dx, dy, dtheta) - the truth's "
                                       "reference point relative to ours - before the errors; offset+time: "
                                       "and a constant time offset (the truth at stamp + tau)."),
             truth_sigma: Optional[str] = typer.Option(None, "--truth-sigma", help="S_XY,S_THETA,S_T: the "
                                                       "reference's own uncertainty (m, rad, s of timing: "
                                                       "S_T x its speed), added to each row's covariance "
                                                       "before the consistency figures.")):
    """Position and heading errors of POSES.csv against TRUTH.csv: table, metrics.json, errors.csv, plots."""
    import json as _json

    from rich.console import Console

    from beaconloc.io.formats import FormatError
    from beaconloc.jobs.evaluate import evaluate as _evaluate
    from beaconloc.jobs.evaluate import write_errors_csv, write_figures, write_metrics

    err = Console(stderr=True)
    ts = None
    if truth_sigma is not None:
        try:
            ts = tuple(float(v) for v in truth_sigma.split(","))
        except ValueError:
            ts = ()
        if len(ts) != 3 or not all(math.isfinite(v) and v >= 0 for v in ts):
            _fail(f"--truth-sigma: expected S_XY,S_THETA,S_T (three numbers >= 0: m, rad, s), got {truth_sigma!r}")
    try:
        result = _evaluate(poses, truth, max_dt=max_dt, align=align, truth_sigma=ts)
    except (FormatError, ValueError) as e:
        _fail(str(e))
    _check_overlap(result, poses, truth, max_dt)
    out_dir = _out_folder(out if out is not None else poses.parent)
    try:
        written = [write_metrics(result, out_dir / "metrics.json"), write_errors_csv(result, out_dir / "errors.csv")]
        written += write_figures(result, out_dir)
    except OSError as e:
        _fail(_os_error("--out", out_dir, e))
    if json_out:
        typer.echo(_json.dumps(result.to_dict(), indent=2))
    else:
        Console().print(result.format_table())
    err.print("wrote " + ", ".join(str(p) for p in written), highlight=False)


def _check_overlap(result, poses: Path, truth: Path, max_dt: float) -> None:
    """An evaluation that compares nothing is a mistake (wrong file, another clock), not a result:
    fail when POSES.csv or TRUTH.csv has no rows, or no row with a pose has truth within max_dt."""

    if result.n_rows == 0:
        _fail(f"{poses}: no rows to evaluate")
    if result.truth_track.shape[0] == 0:
        _fail(f"{truth}: no truth rows")
    has_pose = result.status != "no_fix"
    if has_pose.any() and not (result.matched & has_pose).any():
        s, t = result.stamp, result.truth_track[:, 0]
        _fail(f"no row of {poses} with a pose has a truth stamp within --max-dt {max_dt:g} s: its stamps span "
              f"{s.min():.6g}..{s.max():.6g} s, those of {truth} {t.min():.6g}..{t.max():.6g} s")


def _fail(message: str, code: int = 2):
    """Print an error on stderr and exit with ``code``. The message is printed as is: ``[x, y]`` in it
    is text, not rich markup; a multi-line message (a YAML parser's) is joined into one line."""
    from rich.console import Console
    from rich.markup import escape

    one_line = " ".join(part.strip() for part in str(message).splitlines() if part.strip())
    Console(stderr=True, soft_wrap=True).print(f"[red]error:[/red] {escape(one_line)}", highlight=False)
    raise typer.Exit(code)


def _os_error(what: str, path, e: OSError) -> str:
    """'--out PATH: Not a directory' from an OSError met while reading or writing ``path``."""
    return f"{what} {path}: {e.strerror or e}" + (f" ({e.filename})" if e.filename and str(e.filename) != str(path) else "")


def _out_folder(path: Path, what: str = "--out") -> Path:
    """Create the output folder ``path`` (and its parents) or fail with one line."""
    if path.exists() and not path.is_dir():
        _fail(f"{what} {path}: exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        _fail(_os_error(what, path, e))
    return path


def _out_file(path: Path, what: str = "--out") -> Path:
    """Check that the output file ``path`` can be written (not a folder; its folder creatable)."""
    if path.is_dir():
        _fail(f"{what} {path}: is a folder; give the path of a file")
    _out_folder(path.parent, what)
    return path


def _finite(value: float, what: str, minimum: float | None = None, positive: bool = False) -> float:
    """Fail unless ``value`` is finite (and > 0 with ``positive``, >= ``minimum`` with a minimum)."""
    if not math.isfinite(value) or (positive and not value > 0) or (minimum is not None and value < minimum):
        need = "a finite number" + (" > 0" if positive else "") + (f" >= {minimum:g}" if minimum is not None else "")
        _fail(f"{what}: expected {need}, got {value}")
    return value


def parse_cpus(text: Optional[str], what: str = "--cpu-affinity"):
    """'1', '2,3' or '0-2,5' (taskset's list) -> a tuple of CPU numbers; None passes through."""
    if text is None:
        return None
    out = []
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            a, b = int(lo), int(hi) if hi else int(lo)
            if a < 0 or b < a:
                raise ValueError
            out.extend(range(a, b + 1))
    except ValueError:
        _fail(f"{what}: expected CPU numbers such as 1, 2,3 or 0-2, got {text!r}")
    return tuple(dict.fromkeys(out))


def parse_triplet(text: Optional[str], what: str):
    """'X,Y,THETA' -> (x, y, theta) floats, all finite; None passes through."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    import math

    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        _fail(f"{what}: expected three finite numbers X,Y,THETA (metres, radians), got {text!r}")
    return vals


@app.command()
def simulate(map_name: str = typer.Option("robot-at-factory-lite", "--map", help="Built-in map name or YAML map file."),
             out: Path = typer.Option(..., "--out", help="Recording to write (a ROS 2 bag folder, MCAP storage); must not exist."),
             lidar: str = typer.Option("simtwo", "--lidar", help="LiDAR preset: simtwo, ydlidar-x4, hokuyo-270."),
             seconds: float = typer.Option(60.0, "--seconds", help="Simulated time (s)."),
             scan_period: Optional[float] = typer.Option(None, "--scan-period", help="Override the preset's "
                                                         "scan period (s), e.g. 0.1 for 10 Hz."),
             seed: int = typer.Option(0, "--seed", help="Random seed: the same seed gives the same recording."),
             scenario: str = typer.Option("figure-eight", "--scenario", help="figure-eight, random-waypoints or path."),
             path: Optional[Path] = typer.Option(None, "--path", help="CSV with x,y columns for --scenario path."),
             speed: float = typer.Option(0.25, "--speed", help="Driving speed (m/s)."),
             laser_mount: Optional[str] = typer.Option(None, "--laser-mount", help="T_base_laser X,Y,YAW (m, rad)."),
             noise: Optional[str] = typer.Option(None, "--noise", help="Range noise: none, simtwo, const:S, prop:K, "
                                                 "or const:S,prop:K (default: the preset's)."),
             walls: bool = typer.Option(False, "--walls/--no-walls", help="Let the LiDAR see the map's walls."),
             clutter: int = typer.Option(0, "--clutter", help="Random clutter objects placed in the field."),
             slip: float = typer.Option(2.5e-5, "--slip", help="Wheel slip variance per metre travelled (m)."),
             wheel_base_scale: float = typer.Option(1.01, "--wheel-base-scale", help="True / nominal wheel base."),
             radius_scale_left: float = typer.Option(1.003, "--radius-scale-left", help="True / nominal left wheel radius."),
             truth_csv: Optional[Path] = typer.Option(None, "--truth", help="Where to write TRUTH.csv "
                                                      "(default: TRUTH.csv beside the recording).")):
    """Simulate a drive and write a ROS 2 recording (/scan, /odom, /ground_truth) plus TRUTH.csv."""
    import time

    from rich.console import Console

    from beaconloc.io.recording import RecordingError
    from beaconloc.model.maps import MapError, load_map
    from beaconloc.sim.robot import OdometryErrors
    from beaconloc.sim.simulate import (
        SimulationSpec,
        drive_field,
        make_lidar,
        run_spec,
        write_recording,
    )

    err = Console(stderr=True)
    mount = parse_triplet(laser_mount, "--laser-mount")
    if clutter < 0:
        _fail(f"--clutter: expected a count >= 0, got {clutter}")
    truth_path = truth_csv if truth_csv is not None else out.parent / "TRUTH.csv"
    _out_file(truth_path, "--truth")
    try:
        m = load_map(map_name)
        model = make_lidar(lidar, mount, noise)
        if scan_period is not None:
            if not scan_period > 0:
                _fail(f"--scan-period must be positive, got {scan_period}")
            model = model.with_(scan_period=scan_period)
        errors = OdometryErrors(k_left=slip, k_right=slip, radius_scale_left=radius_scale_left,
                                wheel_base_scale=wheel_base_scale)
        spec = SimulationSpec(map=m, lidar=model, seconds=seconds, seed=seed, scenario=scenario, path_csv=path,
                              speed=speed, walls=walls, clutter=clutter, odometry_errors=errors)
        if out.exists():
            _fail(f"{out}: already exists; choose a new path for the recording")
        if m.field is None and (scenario in ("figure-eight", "random-waypoints") or clutter):
            x0, x1, y0, y1 = drive_field(m).bounds
            err.print(f"{m.source} has no field: driving inside its beacons' bounding box x {x0:g}..{x1:g}, "
                      f"y {y0:g}..{y1:g} m", highlight=False)
        t0 = time.perf_counter()
        with err.status(f"simulating {seconds:g} s on {m.name} with {model.name}"):
            sim = run_spec(spec)
        t1 = time.perf_counter()
        with err.status(f"writing {len(sim.scans)} scans to {out}"):
            write_recording(sim, out)
        t2 = time.perf_counter()
    except (MapError, RecordingError, ValueError) as e:
        _fail(str(e))
    try:
        sim.write_truth_csv(truth_path)
    except OSError as e:
        _fail(_os_error("--truth", truth_path, e))
    err.print(f"simulated {len(sim.scans)} scans and {len(sim.odometry)} odometry samples in {t1 - t0:.1f} s, "
              f"wrote {out} in {t2 - t1:.1f} s and {truth_path}", highlight=False)


def _parse_odom_noise(text: Optional[str]):
    """--odom-noise: 2 or 5 finite numbers >= 0 (``MotionNoise`` fields in order), else a one-line error."""
    if text is None:
        return None
    parts = [p.strip() for p in text.split(",")]
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) not in (2, 5) or not all(math.isfinite(v) and v >= 0 for v in vals):
        _fail(f"--odom-noise: expected SIGMA_V,SIGMA_OMEGA or SIGMA_V,SIGMA_OMEGA,K_D,K_THETA_D,K_THETA_A "
              f"(numbers >= 0), got {text!r}")
    return vals


@app.command()
def localize(source: Path = typer.Argument(..., help="ROS 2 bag folder, .mcap or ROS 1 .bag with sensor_msgs/LaserScan, "
                                          "an observations CSV (stamp,beacon,range,bearing) or a Skoltech scans .npy "
                                          "((N, 1081, 2) range mm, intensity)."),
             map_name: str = typer.Option(..., "--map", help="Built-in map name or YAML map file."),
             out: Path = typer.Option(..., "--out", help="POSES.csv to write (one row per scan)."),
             tracker: str = typer.Option("prior", "--tracker", help="prior: single scans, the previous ok fix "
                                         "as the next prior (the thesis's way), deskewed by the fixes' velocity; none: every scan on its own, "
                                         "nothing carried over; ekf: fuse wheel odometry."),
             initial_pose: Optional[str] = typer.Option(None, "--initial-pose", help="X,Y,THETA of the first scan "
                                                        "(m, rad): resolves symmetric layouts."),
             laser_mount: Optional[str] = typer.Option(None, "--laser-mount", help="T_base_laser X,Y,YAW (m, rad)."),
             range_sigma: Optional[float] = typer.Option(None, "--range-sigma", help="Range noise (m) per ray."),
             bearing_sigma: Optional[float] = typer.Option(None, "--bearing-sigma", help="Bearing noise (rad) of "
                                                           "observations CSV rows without a bearing_sigma."),
             lidar: Optional[str] = typer.Option(None, "--lidar", help="LiDAR preset whose noise model to use."),
             min_intensity: Optional[float] = typer.Option(None, "--min-intensity", help="Keep beacons whose mean "
                                                           "intensity reaches this (retro-reflectors); 0 = geometry "
                                                           "only. Default: learned from the first 20 scans when "
                                                           "their intensities fall into two classes, else off."),
             scan_topic: Optional[str] = typer.Option(None, "--scan-topic", help="LaserScan topic (default: the only one)."),
             odom_topic: Optional[str] = typer.Option(None, "--odom-topic", help="nav_msgs/Odometry topic for --tracker ekf."),
             odom_csv: Optional[Path] = typer.Option(None, "--odom", help="Odometry CSV (stamp,v,omega) for --tracker ekf."),
             base_frame: Optional[str] = typer.Option(None, "--base-frame", help="Robot base frame in the recording's "
                                                      "/tf (default base_link, else base_footprint): the mount is "
                                                      "base -> the scan's frame_id."),
             odom_frame: Optional[str] = typer.Option(None, "--odom-frame", help="Odometry frame in /tf (default "
                                                      "odom): odom -> base is the odometry when there is no "
                                                      "Odometry topic."),
             scan_period: Optional[float] = typer.Option(None, "--scan-period", help="Time between scans (s) for "
                                                         "sources without stamps (Skoltech .npy: default 0.1)."),
             odom_error: float = typer.Option(0.01, "--odom-error", help="--tracker ekf: the odometry's systematic "
                                              "error as a share of each step's distance and turn (0.01 = 1 %; a "
                                              "slipping robot needs more)."),
             smooth: bool = typer.Option(True, "--smooth/--no-smooth", help="Observations CSV with --tracker ekf: "
                                         "after the causal filter, smooth the whole drive (robust pose graph, noise "
                                         "scales estimated); --no-smooth writes the causal filter's rows."),
             lag: float = typer.Option(0.0, "--lag", help="Observations CSV with --tracker ekf --no-smooth: write "
                                       "each epoch's row from the fixed-lag window once LAG seconds of later "
                                       "epochs were seen (0: the live row)."),
             odom_noise: Optional[str] = typer.Option(None, "--odom-noise", help="Observations CSV with --tracker "
                                                      "ekf: odometry noise SIGMA_V,SIGMA_OMEGA[,K_D,K_THETA_D,"
                                                      "K_THETA_A] (m/sqrt s, rad/sqrt s, m^2/m, rad^2/m, rad^2/rad; "
                                                      "default 0.02,0.02)."),
             max_speed: float = typer.Option(0.5, "--max-speed", help="--tracker none / prior: the robot's speed "
                                             "bound (m/s) during a scan whose velocity is unknown; its scan skew "
                                             "goes into the covariance (0: the robot stands still)."),
             max_omega: float = typer.Option(1.0, "--max-omega", help="--tracker none / prior: the turn-rate bound "
                                             "(rad/s), as --max-speed."),
             scan_stamp: str = typer.Option("first", "--scan-stamp", help="What a scan's stamp marks: first (the "
                                            "first ray, LaserScan's convention), last (the last ray) or auto "
                                            "(the offset to the odometry estimated from the scans' fixes)."),):
    """Localize every scan of a recording and write POSES.csv (stamp,x,y,theta,var_x,var_y,var_theta,n_beacons,status)."""
    from beaconloc.io.recording import RecordingError
    from beaconloc.jobs.localize import LocalizeJob, run_localize

    if min_intensity is not None and not (math.isfinite(min_intensity) and min_intensity >= 0):
        _fail(f"--min-intensity: expected a finite number >= 0 (0 = geometry only), got {min_intensity}")
    for name, v in (("--max-speed", max_speed), ("--max-omega", max_omega)):
        if not (math.isfinite(v) and v >= 0):
            _fail(f"{name}: expected a finite number >= 0 (0 = the robot stands still), got {v}")
    _out_file(out)
    for name, p in (("SOURCE", source), ("--odom", odom_csv), ("--map", Path(map_name))):
        if p is not None and p.exists() and out.resolve() == p.resolve():
            _fail(f"--out {out} is the {name} file: writing POSES.csv there would overwrite it")
    job = LocalizeJob(source=source, map_name=map_name, out=out, tracker=tracker,
                      initial_pose=parse_triplet(initial_pose, "--initial-pose"),
                      laser_mount=parse_triplet(laser_mount, "--laser-mount"), base_frame=base_frame, odom_frame=odom_frame,
                      range_sigma=range_sigma, bearing_sigma=bearing_sigma, lidar=lidar, min_intensity=min_intensity, scan_topic=scan_topic,
                      odom_topic=odom_topic, odom_csv=odom_csv, scan_period=scan_period,
                      odom_error=odom_error, smooth=smooth, lag=lag, odom_noise=_parse_odom_noise(odom_noise),
                      max_speed=max_speed, max_omega=max_omega, scan_stamp=scan_stamp)
    try:
        summary = run_localize(job)
    except (ValueError, RecordingError) as e:  # MapError, SourceError, FormatError; a corrupt message mid-recording
        _fail(str(e))
    except OSError as e:
        _fail(f"{e.filename or out}: {e.strerror or e}")
    typer.echo(summary)


@app.command()
def survey(source: Path = typer.Argument(..., help="ROS 2 bag folder, .mcap or ROS 1 .bag with sensor_msgs/LaserScan and "
                                        "wheel odometry (nav_msgs/Odometry), or a Skoltech scans .npy with its odometry."),
           radius: float = typer.Option(..., "--radius", help="Beacon radius R (m); 0 = flat reflectors (needs "
                                        "--min-intensity)."),
           out: Path = typer.Option(..., "--out", help="MAP.yaml to write (survey.png beside it)."),
           initial_pose: Optional[str] = typer.Option(None, "--initial-pose", help="X,Y,THETA of the robot at the "
                                                      "first scan (m, rad): fixes the map frame."),
           map_name: Optional[str] = typer.Option(None, "--map", help="Known map (YAML or built-in) whose beacons "
                                                  "anchor the frame; moved, missing and new beacons are reported."),
           laser_mount: Optional[str] = typer.Option(None, "--laser-mount", help="T_base_laser X,Y,YAW (m, rad)."),
           range_sigma: Optional[float] = typer.Option(None, "--range-sigma", help="Range noise (m) per ray."),
           min_intensity: Optional[float] = typer.Option(None, "--min-intensity", help="Keep beacons whose mean "
                                                         "intensity reaches this (retro-reflectors); 0 = geometry only; "
                                                         "default: learned from the first scans."),
           max_range: Optional[float] = typer.Option(None, "--max-range", help="Farthest detection used (m; default: "
                                                     "where a beacon spans 5 rays, 2 with an intensity gate)."),
           base_frame: Optional[str] = typer.Option(None, "--base-frame", help="The robot's base frame in /tf "
                                                    "(default base_link, else base_footprint)."),
           odom_frame: Optional[str] = typer.Option(None, "--odom-frame", help="The odometry frame in /tf (default "
                                                    "odom), used when the recording has no Odometry topic."),
           scan_topic: Optional[str] = typer.Option(None, "--scan-topic", help="LaserScan topic (default: the only one)."),
           odom_topic: Optional[str] = typer.Option(None, "--odom-topic", help="nav_msgs/Odometry topic."),
           scan_period: Optional[float] = typer.Option(None, "--scan-period", help="Time between scans (s) for "
                                                       "sources without stamps (Skoltech .npy: default 0.1)."),
           odom_error: float = typer.Option(0.02, "--odom-error", help="The odometry's systematic error as a share of "
                                            "each step's distance and turn (0.02 = 2 %)."),
           no_plot: bool = typer.Option(False, "--no-plot", help="Do not write survey.png.")):
    """Build (or update) a beacon map from a drive with odometry: MAP.yaml with each beacon's covariance and sightings."""
    from beaconloc.io.recording import RecordingError
    from beaconloc.jobs.survey import SurveyJob, run_survey

    _finite(radius, "--radius", minimum=0.0)
    if min_intensity is not None:
        _finite(min_intensity, "--min-intensity", minimum=0.0)
    _finite(odom_error, "--odom-error", minimum=0.0)
    if max_range is not None:
        _finite(max_range, "--max-range", positive=True)
    if range_sigma is not None:
        _finite(range_sigma, "--range-sigma", positive=True)
    _out_file(out)
    for name, p in (("SOURCE", source), ("--map", Path(map_name) if map_name else None)):
        if p is not None and p.exists() and out.resolve() == p.resolve():
            _fail(f"--out {out} is the {name} file: writing the survey there would overwrite it")
    job = SurveyJob(source=source, radius=radius, out=out, initial_pose=parse_triplet(initial_pose, "--initial-pose"),
                    known_map=map_name, laser_mount=parse_triplet(laser_mount, "--laser-mount"),
                    base_frame=base_frame, odom_frame=odom_frame,
                    range_sigma=range_sigma, min_intensity=min_intensity, max_range=max_range, scan_topic=scan_topic,
                    odom_topic=odom_topic, scan_period=scan_period, odom_error=odom_error, plot=not no_plot)
    try:
        summary = run_survey(job)
    except (ValueError, RecordingError, RuntimeError) as e:  # MapError, SourceError; GTSAM missing
        _fail(str(e))
    except OSError as e:
        _fail(f"{e.filename or out}: {e.strerror or e}")
    typer.echo(summary)


@app.command()
def thesis(out: Path = typer.Option(Path("out/thesis"), "--out", help="Folder for the CSV tables and the figure."),
           trials: int = typer.Option(200, "--trials", help="Monte-Carlo scans per pose for the noisy runs."),
           seed: int = typer.Option(0, "--seed", help="Random seed of the Monte-Carlo.")):
    """The seed thesis's experiments (Tables 4.1-4.5) in the simulated SimTwo world, beside its numbers."""
    import json

    from rich.console import Console
    from rich.progress import Progress

    from beaconloc.jobs.thesis import format_report, run_thesis, summary, write_thesis

    if trials < 1:
        _fail("--trials must be at least 1")
    _out_folder(out)
    err = Console(stderr=True)
    with Progress(console=err, transient=True) as bar:
        task = bar.add_task("Monte-Carlo over the 8 poses", total=8)
        res = run_thesis(trials=trials, seed=seed, progress=lambda k, n: bar.update(task, completed=k))
    written = write_thesis(res, out)
    con = Console()
    for t in format_report(res):
        con.print(t)
    s = summary(res)
    (out / "summary.json").write_text(json.dumps(s, indent=2))
    con.print(f"noise-free: max position error {s['noise_free_max_pos'] * 1000:.2e} mm, max heading error "
              f"{s['noise_free_max_theta'] * 180 / 3.141592653589793:.2e} deg (thesis: RMSE {s['thesis_rmse_pos'] * 1000:.1f} mm, "
              "heading copied from the ground truth)")
    con.print(f"simtwo noise, pooled over the 8 poses: position RMSE {s['noisy_rmse_pos'] * 1000:.3f} mm "
              f"(reference {s['oracle_rmse_pos'] * 1000:.3f}, ratio {s['noisy_rmse_pos'] / s['oracle_rmse_pos']:.3f}; "
              f"CRLB {s['crlb_pos'] * 1000:.3f}), heading RMSE {s['noisy_rmse_theta'] * 180 / 3.141592653589793:.4f} deg "
              f"(reference {s['oracle_rmse_theta'] * 180 / 3.141592653589793:.4f}, ratio "
              f"{s['noisy_rmse_theta'] / s['oracle_rmse_theta']:.3f}; CRLB {s['crlb_theta'] * 180 / 3.141592653589793:.4f}); "
              f"ok rows outside their 99.9 % ellipse: {100 * s['noisy_outside']:.2f} % (consistent: 0.1 %)")
    err.print("wrote " + ", ".join(str(p) for p in written + [out / "summary.json"]), highlight=False)


#: ``beaconloc layout``: largest grid (cells x headings) it evaluates (~1 ms each).
LAYOUT_MAX_EVALUATIONS = 2_000_000


@app.command()
def layout(map_name: str = typer.Argument(..., help="Built-in map name or YAML map file."),
           lidar: str = typer.Option("simtwo", "--lidar", help="LiDAR preset (its fan, range and noise)."),
           laser_mount: Optional[str] = typer.Option(None, "--laser-mount", help="T_base_laser X,Y,YAW (m, rad)."),
           step: float = typer.Option(0.05, "--step", help="Grid step (m)."),
           headings: int = typer.Option(8, "--headings", help="Headings per cell (the worst is mapped)."),
           out: Path = typer.Option(Path("out/layout"), "--out", help="Folder for layout.csv and layout.png.")):
    """Accuracy map of a beacon layout: Cramer-Rao position/heading RMSE over the field, and where
    global identification is ambiguous."""
    from rich.console import Console

    from beaconloc.jobs.layout import (
        ambiguity_counter,
        grid_shape,
        plot_layout,
        study_bounds,
        study_layout,
        write_layout_csv,
    )
    from beaconloc.model.maps import MapError, load_map
    from beaconloc.sim.simulate import make_lidar

    if not (math.isfinite(step) and step > 0) or headings < 1:
        _fail(f"--step must be a finite positive length and --headings at least 1, got {step} and {headings}")
    try:
        m = load_map(map_name)
        model = make_lidar(lidar, parse_triplet(laser_mount, "--laser-mount"))
        identify = ambiguity_counter(m, model)
    except (MapError, ValueError) as e:
        _fail(str(e))
    x0, x1, y0, y1 = study_bounds(m)
    where = "its field" if m.field is not None else "its beacons' bounding box (the map has no field)"
    n_x, n_y = grid_shape(m, step)
    if n_x == 0 or n_y == 0:
        _fail(f"{m.source}: {where} x {x0:g}..{x1:g}, y {y0:g}..{y1:g} m holds no grid cell of --step {step:g} m")
    if n_x * n_y * headings > LAYOUT_MAX_EVALUATIONS:
        _fail(f"{m.source}: {n_x} x {n_y} cells x {headings} headings over {where} is too many "
              f"(at most {LAYOUT_MAX_EVALUATIONS:,}); use a larger --step or fewer --headings")
    _out_folder(out)
    err = Console(stderr=True)
    with err.status("computing the bound over the field"):
        study = study_layout(m, model, step=step, n_headings=headings, identify=identify)
    try:
        write_layout_csv(study, out / "layout.csv")
        plot_layout(study, m, out / "layout.png")
    except OSError as e:
        _fail(_os_error("--out", out, e))
    import numpy as np

    inside = study.inside & np.isfinite(study.pos_rmse)
    amb = (study.n_hypotheses > 1) & study.inside
    if inside.any():
        bound = (f"CRLB position RMSE (worst heading) median {np.median(study.pos_rmse[inside]) * 1000:.2f} mm, "
                 f"max {study.pos_rmse[inside].max() * 1000:.2f} mm; "
                 f"heading median {np.degrees(np.median(study.theta_rmse[inside])):.3f} deg")
    else:
        bound = ("CRLB: the pose is not observable in any cell (no cell sees enough beacons: out of range, "
                 "outside the fan or too small to hit)")
    typer.echo(f"{m.name} with {model.name}: {bound}; ambiguous cells {amb.sum()} of {study.inside.sum()}")
    err.print(f"wrote {out / 'layout.csv'}, {out / 'layout.png'}", highlight=False)


@app.command()
def simtwo(listen: str = typer.Option("127.0.0.1:9810", "--listen", help="HOST:PORT to receive SimTwo's sweep packets on."),
           reply: Optional[str] = typer.Option(None, "--reply", help="HOST:PORT to send the pose lines to "
                                               "(default: the address each packet came from)."),
           fmt: str = typer.Option("thesis", "--format", help="Packet format: thesis, lines or binary (docs/simtwo.md)."),
           fields: Optional[str] = typer.Option(None, "--fields", help="Lines of a 'lines' packet, comma-separated "
                                                "(from header,ranges,encoders,truth,trailer)."),
           lidar: str = typer.Option("simtwo", "--lidar", help="LiDAR preset (fan, range, noise)."),
           rays: Optional[int] = typer.Option(None, "--rays", help="Rays per sweep (a ranger2d with another count)."),
           angle_min: Optional[float] = typer.Option(None, "--angle-min", help="Angle of ray 0 in the laser frame (rad)."),
           angle_increment: Optional[float] = typer.Option(None, "--angle-increment", help="Angle between rays (rad)."),
           laser_mount: Optional[str] = typer.Option(None, "--laser-mount", help="T_base_laser X,Y,YAW (m, rad); "
                                                     "default 0,0,pi: the thesis's ray 0 along the robot's +x."),
           map_name: str = typer.Option("robot-at-factory-lite", "--map", help="Built-in map name or YAML map file."),
           initial_pose: Optional[str] = typer.Option(None, "--initial-pose", help="X,Y,THETA of the first sweep (m, rad)."),
           range_sigma: Optional[float] = typer.Option(None, "--range-sigma", help="Range noise (m) per ray "
                                                       "(default: the preset's model)."),
           out: Optional[Path] = typer.Option(None, "--out", help="POSES.csv to write (one row per answered sweep)."),
           max_packets: Optional[int] = typer.Option(None, "--max-packets", help="Stop after N packets (good or bad)."),
           timeout: Optional[float] = typer.Option(None, "--timeout", help="Stop after S seconds without a packet."),
           status: bool = typer.Option(True, "--status/--no-status", help="Live status line on stderr."),
           tracker: str = typer.Option("auto", "--tracker", help="auto: the EKF fed by the wheel encoders when the "
                                       "packet format carries them, else prior; ekf; prior: single scans with the "
                                       "previous fix as prior; none: every sweep on its own."),
           clock: str = typer.Option("receive", "--clock", help="Sweep stamps: receive (host clock at arrival, "
                                     "minus one scan period) or sweeps (packet count x scan period: a simulator "
                                     "running faster or slower than real time)."),
           odom_error: float = typer.Option(0.01, "--odom-error", help="EKF: systematic odometry error share."),
           wheel_radius: float = typer.Option(0.06884 / 2, "--wheel-radius", help="Encoders: wheel radius (m; "
                                              "default the thesis AGV's)."),
           wheel_base: float = typer.Option(0.186, "--wheel-base", help="Encoders: distance between the wheels (m)."),
           ticks_per_rev: int = typer.Option(3840, "--ticks-per-rev", help="Encoders: counts per wheel turn."),
           encoder_channels: str = typer.Option("0,1", "--encoder-channels", help="Encoders: LEFT,RIGHT positions "
                                                "of the two wheels' counts in the encoder line (from 0)."),
           counter_bits: Optional[int] = typer.Option(None, "--counter-bits", help="Encoders: counters wrap at "
                                                      "2^BITS (default: they do not wrap).")):
    """UDP bridge to SimTwo: localize each sweep packet and reply `x y theta status n_beacons`."""
    from beaconloc.live.run import (
        EncoderOdometry,
        parse_host_port,
        run_simtwo,
        simtwo_lidar,
    )
    from beaconloc.live.simtwo import TEXT_FIELDS, packet_format
    from beaconloc.pipeline.ekf import DiffDrive
    from beaconloc.pipeline.localizer import LocalizerSettings

    if out is not None:
        _out_file(out)
    try:
        try:
            channels = [int(v) for v in encoder_channels.split(",")]
        except ValueError:
            channels = []
        if len(channels) != 2 or min(channels) < 0 or channels[0] == channels[1]:
            _fail(f"--encoder-channels: expected LEFT,RIGHT as two different indices >= 0, got {encoder_channels!r}")
        if counter_bits is not None and not 1 <= counter_bits <= 64:
            _fail(f"--counter-bits: expected 1..64, got {counter_bits}")
        for name, v in (("--wheel-radius", wheel_radius), ("--wheel-base", wheel_base)):
            if not (math.isfinite(v) and v > 0):
                _fail(f"{name}: expected a length > 0 (m), got {v}")
        if ticks_per_rev < 1:
            _fail(f"--ticks-per-rev: expected a count >= 1, got {ticks_per_rev}")
        encoders = EncoderOdometry(DiffDrive(wheel_radius, wheel_radius, wheel_base, ticks_per_rev),
                                   channels[0], channels[1], counter_bits)
        model = simtwo_lidar(lidar, parse_triplet(laser_mount, "--laser-mount"), rays, angle_min, angle_increment)
        kw = {}
        if fields is not None:
            kw["fields"] = tuple(f.strip() for f in fields.split(",") if f.strip())
            if any(f not in TEXT_FIELDS for f in kw["fields"]):
                _fail(f"--fields: expected names from {', '.join(TEXT_FIELDS)}, got {fields!r}")
        pf = packet_format(fmt, n_rays=model.n_rays, **kw)
        res = run_simtwo(map_name, model, pf, parse_host_port(listen, "--listen"),
                         parse_host_port(reply, "--reply") if reply else None,
                         parse_triplet(initial_pose, "--initial-pose"), out, max_packets, timeout,
                         LocalizerSettings(range_sigma=range_sigma), status=status, tracker_mode=tracker,
                         clock=clock, odom_error=odom_error, encoders=encoders)
    except OSError as e:
        _fail(f"--listen {listen}: {e}")
    except ValueError as e:
        _fail(str(e))
    typer.echo(res.summary)


@app.command()
def x4(port: str = typer.Option(..., "--port", help="Serial device of the YDLIDAR X4 (e.g. /dev/ttyUSB0) or a pyserial URL."),
       map_name: str = typer.Option("robot-at-factory-lite", "--map", help="Built-in map name or YAML map file."),
       out: Optional[Path] = typer.Option(None, "--out", help="POSES.csv to write (one row per revolution)."),
       record: Optional[Path] = typer.Option(None, "--record", help="Record the scans (/scan) to this new .mcap "
                                             "(replay with `beaconloc localize`)."),
       laser_mount: Optional[str] = typer.Option(None, "--laser-mount", help="T_base_laser X,Y,YAW (m, rad)."),
       initial_pose: Optional[str] = typer.Option(None, "--initial-pose", help="X,Y,THETA of the first scan (m, rad)."),
       angle_offset: float = typer.Option(0.0, "--angle-offset", help="Added to the X4's angles (rad): pi flips "
                                          "it like the vendor driver's reversion."),
       range_sigma: Optional[float] = typer.Option(None, "--range-sigma", help="Range noise (m) per ray."),
       max_scans: Optional[int] = typer.Option(None, "--max-scans", help="Stop after N scans."),
       idle_timeout: float = typer.Option(2.0, "--idle-timeout", help="Give up after S seconds without data."),
       status: bool = typer.Option(True, "--status/--no-status", help="Live status line on stderr.")):
    """Live localization from a YDLIDAR X4: each revolution -> pose, printed and written."""
    from beaconloc.live.run import run_x4
    from beaconloc.pipeline.localizer import LocalizerSettings

    _finite(angle_offset, "--angle-offset")
    _finite(idle_timeout, "--idle-timeout", positive=True)
    if out is not None:
        _out_file(out)
    if record is not None:
        _out_folder(record.parent, "--record")
    try:
        res = run_x4(port, map_name, out, record, parse_triplet(laser_mount, "--laser-mount") or (0.0, 0.0, 0.0),
                     parse_triplet(initial_pose, "--initial-pose"), max_scans, angle_offset, idle_timeout,
                     LocalizerSettings(range_sigma=range_sigma), status=status)
    except ValueError as e:
        _fail(str(e))
    typer.echo(res.summary)


@app.command()
def ros2(map_name: Optional[str] = typer.Option(None, "--map", help="Built-in map name or YAML map file "
                                                "(default robot-at-factory-lite)."),
         domain_id: Optional[int] = typer.Option(None, "--domain-id", help="ROS_DOMAIN_ID, 0..232 (default: "
                                                 "$ROS_DOMAIN_ID, else 0)."),
         scan_topic: Optional[str] = typer.Option(None, "--scan-topic", help="sensor_msgs/LaserScan in (default /scan)."),
         odom_topic: Optional[str] = typer.Option(None, "--odom-topic", help="nav_msgs/Odometry in (default /odom)."),
         pose_topic: Optional[str] = typer.Option(None, "--pose-topic", help="PoseWithCovarianceStamped out "
                                                  "(default /beaconloc/pose)."),
         base_frame: Optional[str] = typer.Option(None, "--base-frame", help="Robot frame (default base_link)."),
         odom_frame: Optional[str] = typer.Option(None, "--odom-frame", help="Odometry frame (default odom)."),
         map_frame: Optional[str] = typer.Option(None, "--map-frame", help="Map frame (default map)."),
         tracker: Optional[str] = typer.Option(None, "--tracker", help="ekf: the EKF on the odometry; prior: "
                                               "single scans, the previous fix as prior; none: every scan on its "
                                               "own (default: ekf once odometry arrives, else prior)."),
         initial_pose: Optional[str] = typer.Option(None, "--initial-pose", help="X,Y,YAW in the map frame (m, rad)."),
         laser_mount: Optional[str] = typer.Option(None, "--laser-mount", help="T_base_laser X,Y,YAW (m, rad) when "
                                                   "/tf has no base_frame -> scan frame."),
         transform_tolerance: Optional[float] = typer.Option(None, "--transform-tolerance", help="map -> odom is "
                                                             "future-dated by this (s; default 1.0, as AMCL)."),
         params: Optional[Path] = typer.Option(None, "--params", help="ROS 2 parameter YAML with AMCL's names "
                                               "(e.g. nav2_params.yaml; its amcl section). Options win over it."),
         interface: Optional[str] = typer.Option(None, "--interface", help="Network interface name or address "
                                                 "(default: $CYCLONEDDS_URI if set, else loopback only)."),
         range_sigma: Optional[float] = typer.Option(None, "--range-sigma", help="Range noise (m) per ray."),
         node_name: Optional[str] = typer.Option(None, "--node-name", help="ROS node name announced on "
                                                 "ros_discovery_info, as ros2 node list shows it (default beaconloc)."),
         ros_distro: Optional[str] = typer.Option(None, "--ros-distro", help="The ROS 2 distribution of the peers "
                                                  "(humble and older: 24-byte Gids in ros_discovery_info; iron and "
                                                  "later: 16; default $ROS_DISTRO, else jazzy)."),
         scan_stamp: Optional[str] = typer.Option(None, "--scan-stamp", help="What a LaserScan's stamp marks: "
                                                  "first (its first ray, the ROS convention; default) or last."),
         scan_offset: Optional[float] = typer.Option(None, "--scan-offset", help="Seconds added to every scan "
                                                   "stamp after --scan-stamp: a driver's delay, e.g. the offset "
                                                   "localize --scan-stamp auto learned from a bag of it."),
         realtime_priority: Optional[int] = typer.Option(None, "--realtime-priority", help="Run the node's threads "
                                                         "under SCHED_FIFO at this priority (1..99, as chrt -f; "
                                                         "needs CAP_SYS_NICE or an rtprio limit)."),
         cpu_affinity: Optional[str] = typer.Option(None, "--cpu-affinity", help="Keep the node's threads on these "
                                                    "CPUs: 1, 2,3 or 2-3 (as taskset)."),
         max_scans: Optional[int] = typer.Option(None, "--max-scans", help="Stop after N scans."),
         timeout: Optional[float] = typer.Option(None, "--timeout", help="Stop after S seconds without a scan."),
         status: bool = typer.Option(True, "--status/--no-status", help="Live status line on stderr.")):
    """ROS 2 node over DDS (Cyclone): /scan, /odom, /tf -> /beaconloc/pose and map -> odom, like AMCL."""
    import os

    try:
        from beaconloc.live.ros2 import Ros2Config, load_params, run_ros2
    except ImportError as e:
        _fail(f"beaconloc ros2 needs the cyclonedds package: pip install 'beaconloc[ros2]' ({e})")
    values = {}
    try:
        if params is not None:
            values, ignored = load_params(params)
            if ignored:
                from rich.console import Console

                Console(stderr=True).print(f"--params {params}: ignored (no meaning for beacons): "
                                           f"{', '.join(ignored)}", highlight=False)
        if domain_id is None and "domain_id" not in values and os.environ.get("ROS_DOMAIN_ID", "").strip():
            try:
                values["domain_id"] = int(os.environ["ROS_DOMAIN_ID"])
            except ValueError:
                _fail(f"ROS_DOMAIN_ID: expected a number 0..232, got {os.environ['ROS_DOMAIN_ID']!r}")
        given = dict(map=map_name, domain_id=domain_id, scan_topic=scan_topic, odom_topic=odom_topic,
                     pose_topic=pose_topic, base_frame=base_frame, odom_frame=odom_frame, map_frame=map_frame,
                     tracker=tracker, initial_pose=parse_triplet(initial_pose, "--initial-pose"),
                     laser_mount=parse_triplet(laser_mount, "--laser-mount"),
                     transform_tolerance=transform_tolerance, interface=interface, range_sigma=range_sigma,
                     node_name=node_name, ros_distro=ros_distro, scan_stamp=scan_stamp, scan_offset=scan_offset,
                     realtime_priority=realtime_priority, cpu_affinity=parse_cpus(cpu_affinity))
        values.update({k: v for k, v in given.items() if v is not None})
        res = run_ros2(Ros2Config(**values), status=status, max_scans=max_scans, timeout=timeout)
    except ValueError as e:
        _fail(str(e))
    typer.echo(res.summary)


def main():  # console-script entry point
    app()


if __name__ == "__main__":
    main()
