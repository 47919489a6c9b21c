"""``beaconloc demo``: the main job on the built-in default, end to end.

World: the Robot@Factory Lite field (``robot-at-factory-lite``: 1.7 m x 1.2 m, four cylinders of
radius 5 cm at the corners). Robot: the thesis's differential drive with the odometry errors of
``simulate.REALISTIC_ODOMETRY`` (5 mm of slip per metre per wheel, wheel base 1 % long, left wheel
0.3 % large). LiDAR: the ``simtwo`` preset (360 rays over a full turn at 5 Hz, range noise
sigma(d) = 0.001524 exp(1.3103 d)) - the sensor of the thesis this project grew from, and the one a
Robot@Factory team develops against in SimTwo; at 5 Hz a scan is smeared over 0.2 s, so deskew
matters. Drive (``demo_path``): a closed tour of about a minute past all four corners (within ~0.25 m
of the beacons), across the centre and with two half-turns that the controller makes on the spot.

Methods compared at every scan stamp (T_map_base against the simulator's truth):
    odometry      the wheel odometry alone (started at the true start pose)
    single scan, twin picked by the truth   every hypothesis of the single-scan global identification, the
                  one nearest the truth kept: single-scan accuracy with its ambiguity resolved by an oracle
                  (the baseline of the EKF's accuracy targets)
    single scan + deskew, twin picked by the truth   the same on scans deskewed by the odometry as the EKF
                  does: what the filter adds beyond deskewing
    single scan   ``Localizer.localize_sequence`` (``localize --tracker prior``): each scan alone, the
                  previous fix as prior for the association, no odometry; the fix deskewed by the
                  velocity of the previous fixes (``VelocityEstimate``)
    EKF           ``tracker.track_recording`` (``localize --tracker ekf``) with the odometry, deskew on
    CRLB          the Cramer-Rao bound of one scan from every beacon ray at the true pose
                  (``bounds.ray_crlb``): the floor of any single-scan estimator (RMS over the scans)
The EKF and the single scan start from the known start pose (a competition robot starts in its start
area; the rectangle's half-turned twin would otherwise be an equally good answer, see ``tracker``).

Outputs in ``out_dir``: TRUTH.csv, POSES_odometry.csv, POSES_single_scan.csv, POSES_ekf.csv (DESIGN.md
columns; the EKF's with ``n_hypotheses,event``), results.json, trajectory.png (truth, estimates,
beacons, 3-sigma covariance ellipses of the EKF), errors.png (position and heading error over time)
and, when ``rerun-sdk`` is importable, demo.rrd.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from beaconloc.io.formats import PosesWriter, write_truth
from beaconloc.jobs.evaluate import CHI2_3DOF_999, evaluate
from beaconloc.model.maps import Map, load_map
from beaconloc.model.sensors import LidarModel, lidar_preset
from beaconloc.pipeline.bounds import ray_crlb
from beaconloc.pipeline.localizer import Localizer
from beaconloc.pipeline.tracker import (
    TRACK_EXTRA_COLUMNS,
    TrackerSettings,
    track_recording,
)
from beaconloc.sim.robot import DiffDriveRobot
from beaconloc.sim.scenarios import PathFollow, SimRun, run
from beaconloc.sim.simulate import REALISTIC_ODOMETRY
from beaconloc.sim.simulator import World

__all__ = ["DemoResult", "MethodResult", "run_demo", "print_demo_table", "demo_path", "simulate_demo", "odometry6",
           "single_scan_oracle",
           "DEMO_MAP", "DEMO_LIDAR"]

DEMO_MAP = "robot-at-factory-lite"
DEMO_LIDAR = "simtwo"


def demo_path(speed: float = 0.25) -> PathFollow:
    """The demo's closed tour in the Robot@Factory Lite field (see the module docstring)."""
    pts = np.array([
        [0.0, 0.0], [0.68, 0.45],            # out to the B1 corner...
        [0.2, 0.12],                         # ...half-turn on the spot, back towards the centre
        [-0.68, 0.45], [-0.68, -0.45],       # B2, B3 corners
        [0.68, -0.45], [0.68, 0.0],          # B4 corner, up the right side
        [-0.3, 0.0],                         # across the centre
        [0.1, -0.2],                         # half-turn on the spot
        [0.0, 0.0],
    ])
    return PathFollow(pts, closed=True, speed=speed, lookahead=0.12, start=(0.0, 0.0, math.atan2(0.45, 0.68)))


@dataclass
class MethodResult:
    name: str
    n_scans: int
    n_with_pose: int
    position_rmse: float
    position_max: float
    heading_rmse: float
    heading_max: float
    nees_mean: float = math.nan
    outside: float = math.nan     # share of the rows with a covariance outside their 99.9 % ellipse (NEES > 16.27)


@dataclass
class DemoResult:
    out_dir: Path
    seconds: float
    seed: int
    n_scans: int
    methods: list
    crlb_position_rmse: float
    crlb_heading_rmse: float
    files: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    events: dict = field(default_factory=dict)

    def method(self, name: str) -> MethodResult:
        for m in self.methods:
            if m.name == name:
                return m
        raise KeyError(name)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["out_dir"] = str(self.out_dir)
        d["files"] = [str(f) for f in self.files]
        return d


def simulate_demo(seconds: float = 60.0, seed: int = 0, m: Optional[Map] = None,
                  lidar: Optional[LidarModel] = None, speed: float = 0.25) -> SimRun:
    """The demo's simulated drive (scans, truth, odometry)."""
    m = m or load_map(DEMO_MAP)
    lidar = lidar or lidar_preset(DEMO_LIDAR)
    robot = DiffDriveRobot(errors=REALISTIC_ODOMETRY)
    return run(World.from_map(m), lidar, robot, demo_path(speed), seconds=seconds, seed=seed)


def odometry6(sim: SimRun) -> np.ndarray:
    """(M, 6) [stamp, x, y, theta, v, omega] of a SimRun (the layout of ``Recording.odometry()``)."""
    return np.ascontiguousarray(sim.odometry[:, [0, 3, 4, 5, 6, 7]])


def _stats(name, rows_pose, truth, var=None) -> MethodResult:
    P = np.asarray(rows_pose, float)
    has = np.all(np.isfinite(P), axis=1)
    e = np.hypot(P[:, 0] - truth[:, 0], P[:, 1] - truth[:, 1])[has]
    eth = np.abs((P[:, 2] - truth[:, 2] + np.pi) % (2 * np.pi) - np.pi)[has]
    nees = outside = math.nan
    if var is not None:
        V = np.asarray(var, float)
        ok = has & np.all(np.isfinite(V), axis=(1, 2))
        d = np.column_stack([P[:, 0] - truth[:, 0], P[:, 1] - truth[:, 1],
                             (P[:, 2] - truth[:, 2] + np.pi) % (2 * np.pi) - np.pi])[ok]
        Vi = V[ok]
        q = np.array([di @ np.linalg.solve(c, di) for di, c in zip(d, Vi)])
        if q.size:
            nees, outside = float(np.mean(q)), float(np.mean(q > CHI2_3DOF_999))
    f = (lambda a: float(np.sqrt(np.mean(a ** 2))) if a.size else math.nan)
    g = (lambda a: float(a.max()) if a.size else math.nan)
    return MethodResult(name, len(P), int(has.sum()), f(e), g(e), f(eth), g(eth), nees, outside)


def single_scan_oracle(sim: SimRun, m: Map, lidar: LidarModel, loc: Optional[Localizer] = None,
                       odometry=None):
    """Per scan: every hypothesis of the global identification (the single-scan localizer's detector
    and identification settings, no prior; deskewed like the tracker when ``odometry`` is given) and keep the one nearest the truth (position
    error + heading error in rad): the best a single scan can do once its ambiguity is resolved for it.
    Returns poses (K, 3) (NaN = no fix) and covariances (K, 3, 3)."""
    from beaconloc.pipeline.detect import detect
    from beaconloc.pipeline.identify import identify_global
    from beaconloc.pipeline.tracker import Tracker, scan_observations

    loc = loc or Localizer(m, lidar)
    tr = Tracker(m, lidar, odometry=odometry) if odometry is not None else None
    T_bl = np.asarray(lidar.T_base_laser, float)
    P = np.full((len(sim.scans), 3), np.nan)
    V = np.full((len(sim.scans), 3, 3), np.nan)
    for k, (scan, t) in enumerate(zip(sim.scans, sim.truth[:, 1:])):
        if tr is not None:
            obs = tr.detect(scan)[1]
        else:
            obs = scan_observations(detect(scan, config=loc.detector_config, full_circle=lidar.full_circle))
        hyps = identify_global(obs, m, T_bl, loc.identify_config) if len(obs) >= 2 else []
        if hyps:
            h = min(hyps, key=lambda h: math.hypot(h.pose[0] - t[0], h.pose[1] - t[1])
                    + abs((h.pose[2] - t[2] + math.pi) % (2 * math.pi) - math.pi))
            P[k], V[k] = h.pose, h.cov
    return P, V


def _progress(enabled: bool):
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                    TimeElapsedColumn(), console=Console(stderr=True), transient=True, disable=not enabled)


def run_demo(out_dir, seconds: float = 60.0, seed: int = 0, progress: bool = True,
             settings: Optional[TrackerSettings] = None) -> DemoResult:
    """Simulate the demo drive, localize it three ways, write poses, figures (and a Rerun recording
    when rerun-sdk is installed); see the module docstring."""
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be a positive number, got {seconds!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    m = load_map(DEMO_MAP)
    lidar = lidar_preset(DEMO_LIDAR)
    timings = {}
    with _progress(progress) as bar:
        t0 = time.perf_counter()
        task = bar.add_task("simulating", total=1)
        sim = simulate_demo(seconds, seed, m, lidar)
        bar.advance(task)
        timings["simulate_s"] = time.perf_counter() - t0
        truth = sim.truth[:, 1:]
        stamps = sim.truth[:, 0]
        n = len(sim.scans)
        start = truth[0]
        od = odometry6(sim)

        # odometry alone: its pose at each scan stamp
        th = np.unwrap(od[:, 3])
        P_odo = np.column_stack([np.interp(stamps, od[:, 0], od[:, 1]), np.interp(stamps, od[:, 0], od[:, 2]),
                                 (np.interp(stamps, od[:, 0], th) + np.pi) % (2 * np.pi) - np.pi])

        t0 = time.perf_counter()
        task = bar.add_task("single scan", total=n)
        loc = Localizer(m, lidar)
        fixes = []
        for fix in loc.localize_sequence(sim.scans, initial_pose=start):
            fixes.append(fix)
            bar.advance(task)
        timings["single_scan_s"] = time.perf_counter() - t0
        P_oracle, V_oracle = single_scan_oracle(sim, m, lidar, loc)
        P_oracle_d, V_oracle_d = single_scan_oracle(sim, m, lidar, loc, odometry=od)

        t0 = time.perf_counter()
        task = bar.add_task("EKF", total=n)
        rows = []
        for row in track_recording(sim.scans, od, m, lidar, settings, initial_pose=start):
            rows.append(row)
            bar.advance(task)
        timings["ekf_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        task = bar.add_task("bound, files, figures", total=4)
        radii = m.beacon_radii
        bounds = [ray_crlb(p, lidar, m.beacon_xy, radii) for p in truth]
        cp = np.array([b.pos_rmse for b in bounds])
        ch = np.array([b.theta_rmse for b in bounds])
        fin = np.isfinite(cp) & np.isfinite(ch)
        crlb_pos = float(np.sqrt(np.mean(cp[fin] ** 2))) if fin.any() else math.nan
        crlb_th = float(np.sqrt(np.mean(ch[fin] ** 2))) if fin.any() else math.nan
        bar.advance(task)

        files = []
        write_truth(out / "TRUTH.csv", sim.truth)
        files.append(out / "TRUTH.csv")
        with PosesWriter(out / "POSES_odometry.csv") as w:
            for t, p in zip(stamps, P_odo):
                w.write(t, *p, n_beacons=0, status="ok")
        with PosesWriter(out / "POSES_single_scan.csv", extra_columns=("n_hypotheses",)) as w:
            for f in fixes:
                w.write(f.stamp, *f.pose, *np.diag(f.cov), n_beacons=f.n_beacons, status=f.status,
                        n_hypotheses=f.n_hypotheses)
        with PosesWriter(out / "POSES_ekf.csv", extra_columns=TRACK_EXTRA_COLUMNS) as w:
            for r in rows:
                w.write(**r.as_poses_kwargs())
        files += [out / "POSES_odometry.csv", out / "POSES_single_scan.csv", out / "POSES_ekf.csv"]
        bar.advance(task)

        # only the rows the localizer vouches for: an ambiguous row holds one of the rectangle's twins
        P_single = np.array([f.pose if f.status == "ok" else np.full(3, np.nan) for f in fixes])
        V_single = np.array([f.cov if f.status == "ok" else np.full((3, 3), np.nan) for f in fixes])
        P_ekf = np.array([r.pose for r in rows])
        V_ekf = np.array([r.cov if r.status != "no_fix" else np.full((3, 3), np.nan) for r in rows])
        methods = [_stats("odometry", P_odo, truth), _stats("single scan (ok rows)", P_single, truth, V_single),
                   _stats("single scan, twin picked by the truth", P_oracle, truth, V_oracle),
                   _stats("single scan + deskew, twin picked by the truth", P_oracle_d, truth, V_oracle_d),
                   _stats("EKF", P_ekf, truth, V_ekf)]
        # cross-check with the evaluate module on the written file (the user's `beaconloc evaluate`)
        ev = evaluate(out / "POSES_ekf.csv", sim.truth, max_dt=1e-6)
        assert abs(ev.position.rmse - methods[-1].position_rmse) < 1e-9 or not math.isfinite(ev.position.rmse)
        events = {}
        for r in rows:
            for e in filter(None, r.event.split(";")):
                events[e] = events.get(e, 0) + 1
        bar.advance(task)

        files += _figures(out, m, sim, P_odo, P_single, P_ekf, V_ekf)
        rrd = _rerun(out / "demo.rrd", m, sim, P_single, P_ekf)
        if rrd is not None:
            files.append(rrd)
        bar.advance(task)
        timings["outputs_s"] = time.perf_counter() - t0

    result = DemoResult(out, float(seconds), int(seed), n, methods, crlb_pos, crlb_th, files, timings, events)
    (out / "results.json").write_text(json.dumps(result.to_dict(), indent=2))
    result.files.append(out / "results.json")
    return result


def _ellipse(cov2, k=3.0, n=40):
    w, v = np.linalg.eigh(0.5 * (cov2 + cov2.T))
    a = np.linspace(0, 2 * np.pi, n)
    return (v @ (k * np.sqrt(np.maximum(w, 0))[:, None] * np.vstack([np.cos(a), np.sin(a)]))).T


def _figures(out: Path, m: Map, sim: SimRun, P_odo, P_single, P_ekf, V_ekf) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    truth = sim.truth[:, 1:]
    t = sim.truth[:, 0]
    fig, ax = plt.subplots(figsize=(8, 6))
    if m.field is not None:
        poly = np.vstack([m.field.polygon, m.field.polygon[:1]])
        ax.plot(poly[:, 0], poly[:, 1], color="0.6", lw=1, label="field")
    ax.plot(truth[:, 0], truth[:, 1], "k-", lw=1.5, label="truth")
    ax.plot(P_odo[:, 0], P_odo[:, 1], color="tab:orange", lw=1, label="odometry")
    ax.plot(P_single[:, 0], P_single[:, 1], ".", color="tab:blue", ms=2, label="single scan")
    ax.plot(P_ekf[:, 0], P_ekf[:, 1], color="tab:green", lw=1, label="EKF")
    step = max(1, len(P_ekf) // 40)
    for k in range(0, len(P_ekf), step):
        if np.all(np.isfinite(V_ekf[k])) and np.all(np.isfinite(P_ekf[k])):
            e = _ellipse(V_ekf[k][:2, :2], k=3.0 * 20) + P_ekf[k, :2]
            ax.plot(e[:, 0], e[:, 1], color="tab:green", lw=0.5, alpha=0.6)
    for b in m.beacons:
        ax.add_patch(plt.Circle((b.x, b.y), max(b.radius, 0.02), color="tab:red"))
        ax.annotate(b.id, (b.x, b.y), textcoords="offset points", xytext=(6, 6))
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("beaconloc demo: trajectory (EKF 3-sigma ellipses drawn 20x)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    p1 = out / "trajectory.png"
    fig.savefig(p1, dpi=120, bbox_inches="tight")
    plt.close(fig)

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for P, lab, c in ((P_odo, "odometry", "tab:orange"), (P_single, "single scan", "tab:blue"),
                      (P_ekf, "EKF", "tab:green")):
        a1.plot(t, 1000 * np.hypot(P[:, 0] - truth[:, 0], P[:, 1] - truth[:, 1]), color=c, lw=1, label=lab)
        a2.plot(t, np.degrees(np.abs((P[:, 2] - truth[:, 2] + np.pi) % (2 * np.pi) - np.pi)), color=c, lw=1,
                label=lab)
    a1.set_yscale("log")
    a2.set_yscale("log")
    a1.set_ylabel("position error (mm)")
    a2.set_ylabel("heading error (deg)")
    a2.set_xlabel("time (s)")
    a1.legend(fontsize=8)
    p2 = out / "errors.png"
    fig.savefig(p2, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return [p1, p2]


def _rerun(path: Path, m: Map, sim: SimRun, P_single, P_ekf) -> Optional[Path]:
    """A Rerun recording (headless, saved to ``path``) when rerun-sdk is importable, else None."""
    try:
        import rerun as rr  # optional extra: pip install rerun-sdk
    except Exception:
        return None
    rec = rr.RecordingStream("beaconloc_demo")
    rec.save(str(path))
    rec.log("map/beacons", rr.Points2D(m.beacon_xy, radii=np.maximum(m.beacon_radii, 0.02)), static=True)
    rec.log("map/truth_path", rr.LineStrips2D([sim.truth[:, 1:3]]), static=True)
    for k, t in enumerate(sim.truth[:, 0]):
        if hasattr(rec, "set_time"):          # rerun-sdk >= 0.23
            rec.set_time("time", duration=float(t))
        else:
            rec.set_time_seconds("time", float(t))
        rec.log("robot/truth", rr.Points2D([sim.truth[k, 1:3]]))
        if np.all(np.isfinite(P_ekf[k])):
            rec.log("robot/ekf", rr.Points2D([P_ekf[k, :2]]))
        if np.all(np.isfinite(P_single[k])):
            rec.log("robot/single_scan", rr.Points2D([P_single[k, :2]]))
    if hasattr(rec, "flush"):
        rec.flush()
    return path


def print_demo_table(result: DemoResult, console=None) -> None:
    """The results table (stdout by default): position RMSE / max, heading RMSE / max per method, the CRLB."""
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    tab = Table(title=f"beaconloc demo: {DEMO_MAP}, {DEMO_LIDAR} LiDAR, {result.seconds:g} s, "
                      f"{result.n_scans} scans, seed {result.seed}")
    for c in ("method", "scans with pose", "pos RMSE (mm)", "pos max (mm)", "heading RMSE (deg)",
              "heading max (deg)", "NEES (3 = consistent)", "outside 99.9 % (0.1 %)"):
        tab.add_column(c, justify="right" if c != "method" else "left")
    for mr in result.methods:
        tab.add_row(mr.name, f"{mr.n_with_pose}/{mr.n_scans}", f"{1000 * mr.position_rmse:.2f}",
                    f"{1000 * mr.position_max:.2f}", f"{math.degrees(mr.heading_rmse):.3f}",
                    f"{math.degrees(mr.heading_max):.3f}", "" if math.isnan(mr.nees_mean) else f"{mr.nees_mean:.2f}",
                    "" if math.isnan(mr.outside) else f"{100 * mr.outside:.1f} %")
    tab.add_row("CRLB (one scan, every ray)", "", f"{1000 * result.crlb_position_rmse:.2f}", "",
                f"{math.degrees(result.crlb_heading_rmse):.3f}", "", "", "")
    console.print(tab)
    e = result.method("EKF")
    for name in ("single scan (ok rows)", "single scan, twin picked by the truth",
                 "single scan + deskew, twin picked by the truth"):
        s = result.method(name)
        console.print(f"EKF / {name}: position RMSE x{e.position_rmse / s.position_rmse:.2f}, "
                      f"heading RMSE x{e.heading_rmse / s.heading_rmse:.2f}", highlight=False)
    console.print(f"files in {result.out_dir}", highlight=False)
