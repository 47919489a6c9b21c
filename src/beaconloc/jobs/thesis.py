"""The seed thesis's experiments, reproduced in the simulated SimTwo world and beaten.

World: the Robot@Factory Lite field with the thesis's four beacons B1..B4 at (+-0.90, +-0.65),
radius 0.05 m; the 360-ray SimTwo ranger at the robot's centre with ray 0 along the robot's +x
(SimTwo's fan -180..+180 deg in steps of 360/359 deg, turned 180 deg: ``T_base_laser = (0, 0, pi)``),
6 m range, -1 = no return.

- Tables 4.1-4.4: from the origin at headings 0, 90, 180, 270 deg, the four beacons' world
  coordinates as the localizer sees them (detected centres through the estimated pose), in the order
  they are found counter-clockwise from ray 0; err = true - estimate, as the thesis.
- Table 4.5: the eight ground-truth poses of ``thesis_table_4_5.csv``.
- (a) noise-free scans (as SimTwo ran them); (b) the "simtwo" noise model sigma(d) = 0.001524 e^(1.3103 d)
  as a Monte-Carlo RMSE over ``trials`` scans per pose, beside the reference estimator (every beacon
  ray, true association, started at the truth: ``bounds.oracle_pose_fit``) and the ray-level
  Cramer-Rao bound (``bounds.ray_crlb``).
Like the thesis, the localizer is given the known previous pose as a prior (here: the true pose with
0.25 m / 0.5 rad uncertainty) because the rectangle is symmetric; the status it reports with no prior
(``ambiguous``, 2 hypotheses) is written too. The heading always comes from the measurements.
The seed's own method (``seed_method``) runs on the same noise-free scans for comparison.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from beaconloc.jobs.evaluate import CHI2_3DOF_999
from beaconloc.model.maps import load_map
from beaconloc.model.scan import Scan, normalize_ranges
from beaconloc.model.sensors import THESIS_T_BASE_LASER, RangeNoise, lidar_preset
from beaconloc.pipeline.bounds import oracle_pose_fit, ray_crlb
from beaconloc.pipeline.localizer import Localizer
from beaconloc.pipeline.seed_method import seed_localize
from beaconloc.sim.simulator import World, measure

THESIS_MAP = "robot-at-factory-lite"
HEADINGS_DEG = (0, 90, 180, 270)


def thesis_lidar(noise: RangeNoise | None = None):
    """The thesis's ranger: SimTwo geometry, ray 0 along the robot's +x."""
    lid = lidar_preset("simtwo").with_(T_base_laser=THESIS_T_BASE_LASER)
    return lid if noise is None else lid.with_(noise=noise)


def load_thesis_tables() -> tuple[list[dict], list[dict]]:
    """(Table 4.5 rows, Tables 4.1-4.4 rows) from the packaged copy of the thesis's numbers."""
    base = resources.files("beaconloc") / "data" / "thesis"
    t45 = list(csv.DictReader((base / "thesis_table_4_5.csv").read_text().splitlines()))
    t41 = list(csv.DictReader((base / "thesis_tables_4_1_to_4_4.csv").read_text().splitlines()))
    return t45, t41


@dataclass
class ThesisResult:
    beacons: list = field(default_factory=list)        # rows of beacons.csv
    positions: list = field(default_factory=list)      # rows of positions.csv
    noisy: list = field(default_factory=list)          # rows of positions_noisy.csv
    seed: list = field(default_factory=list)           # seed method per pose: (i, err_pos)
    global_status: list = field(default_factory=list)  # (i, status with no prior, n_hypotheses)
    thesis45: list = field(default_factory=list)
    thesis41: list = field(default_factory=list)


def _found_order(fix, lidar) -> np.ndarray:
    """Detections sorted counter-clockwise from ray 0, as the thesis numbers them."""
    d = fix.detections
    key = np.mod(d.bearing - lidar.angle_min, 2 * math.pi)
    key[key > 2 * math.pi - 0.1] -= 2 * math.pi  # a run straddling ray 0 is found first
    return np.argsort(key)


def _world_xy(fix, lidar, k) -> np.ndarray:
    x, y, th = fix.pose
    mx, my, myaw = lidar.T_base_laser
    c, s = math.cos(th), math.sin(th)
    lx, ly, lth = x + c * mx - s * my, y + s * mx + c * my, th + myaw
    px, py = fix.detections.x[k], fix.detections.y[k]
    return np.array([lx + math.cos(lth) * px - math.sin(lth) * py, ly + math.sin(lth) * px + math.cos(lth) * py])


def run_thesis(trials: int = 200, seed: int = 0, progress=None) -> ThesisResult:
    """Run every experiment; ``progress(k, total)`` is called as Monte-Carlo poses complete."""
    m = load_map(THESIS_MAP)
    world = World.from_map(m)
    lid0 = thesis_lidar(RangeNoise())
    lidn = thesis_lidar(RangeNoise.simtwo())
    loc0, locn = Localizer(m, lid0), Localizer(m, lidn)
    t45, t41 = load_thesis_tables()
    res = ThesisResult(thesis45=t45, thesis41=t41)
    # (a) Tables 4.1-4.4
    table_of = {0: "4.1", 90: "4.2", 180: "4.3", 270: "4.4"}
    for h in HEADINGS_DEG:
        pose = np.array([0.0, 0.0, math.radians(h)])
        scan = _scan(world, lid0, pose, np.random.default_rng(0))
        fix = loc0.localize(scan, prior=pose)
        for n, k in enumerate(_found_order(fix, lid0), start=1):
            est = _world_xy(fix, lid0, k)
            j = fix.beacon_of_detection[k]
            true = m.beacon_xy[j] if j >= 0 else np.full(2, np.nan)
            res.beacons.append(dict(table=table_of[h], heading_deg=h, found=n, x=est[0], err_x=true[0] - est[0],
                                    y=est[1], err_y=true[1] - est[1], beacon_id=m.ids[j] if j >= 0 else ""))
    # (a) Table 4.5, noise-free, and the seed's method on the same scans
    truths = np.array([[float(r["x_true"]), float(r["y_true"]), float(r["theta_true"])] for r in t45])
    for i, pose in enumerate(truths, start=1):
        scan = _scan(world, lid0, pose, np.random.default_rng(0))
        fix = loc0.localize(scan, prior=pose)
        g = loc0.localize(scan)
        res.global_status.append((i, g.status, g.n_hypotheses))
        e = pose - fix.pose
        e[2] = math.remainder(e[2], 2 * math.pi)
        res.positions.append(dict(i=i, x_est=fix.pose[0], x_true=pose[0], err_x=e[0], y_est=fix.pose[1],
                                  y_true=pose[1], err_y=e[1], theta_est=fix.pose[2], theta_true=pose[2],
                                  err_theta=e[2], status=fix.status, n_beacons=fix.n_beacons))
        s = seed_localize(scan.ranges, pose[2], prev_xy=pose[:2])
        res.seed.append((i, math.hypot(*(s[0][:2] - pose[:2])) if s is not None else math.nan))
    # (b) Monte-Carlo with the simtwo noise model
    rng = np.random.default_rng(seed)
    for i, pose in enumerate(truths, start=1):
        true_r, tags = world.cast_scans(pose[None], lidn)
        ranges, _, tg = measure(lidn, np.repeat(true_r, trials, axis=0), np.repeat(tags, trials, axis=0), rng)
        err, err_o = [], []
        n_ok = n_out = 0
        ray_idx = np.nonzero(tags[0] >= 0)[0]
        for k in range(trials):
            fix = locn.localize(Scan.from_model(lidn, 0.0, ranges[k]), prior=pose)
            if fix.has_pose:
                if fix.status == "ok":
                    n_ok += 1
                    n_out += _outside_999(fix.pose, fix.cov, pose)
                err.append(_pose_err(fix.pose, pose))
            else:
                err.append((math.nan, math.nan))
            z = normalize_ranges(ranges[k], lidn.range_min, lidn.range_max)
            o = oracle_pose_fit(z, ray_idx, tags[0][ray_idx], pose, lidn, m.beacon_xy, m.beacon_radii)
            err_o.append(_pose_err(o, pose))
        err, err_o = np.array(err), np.array(err_o)
        bound = ray_crlb(pose, lidn, m.beacon_xy, m.beacon_radii)
        res.noisy.append(dict(i=i, trials=trials, rmse_pos=_rmse(err[:, 0]), rmse_theta=_rmse(err[:, 1]),
                              crlb_pos=bound.pos_rmse, crlb_theta=bound.theta_rmse,
                              oracle_rmse_pos=_rmse(err_o[:, 0]), oracle_rmse_theta=_rmse(err_o[:, 1]),
                              n_ok=n_ok, n_no_fix=int(np.isnan(err[:, 0]).sum()), n_outside=n_out,
                              outside=n_out / n_ok if n_ok else math.nan))
        if progress:
            progress(i, len(truths))
    return res


def _scan(world, lidar, pose, rng) -> Scan:
    true_r, tags = world.cast_scans(np.asarray(pose, float)[None], lidar)
    ranges, _, _ = measure(lidar, true_r[0], tags[0], rng)
    return Scan.from_model(lidar, 0.0, ranges)


def _outside_999(est, cov, truth) -> bool:
    """Whether the truth lies outside the estimate's 99.9 % pose ellipsoid: e^T cov^-1 e > chi2(3)
    99.9 % = 16.27, e = truth - est (heading wrapped)."""
    e = np.asarray(truth, float) - np.asarray(est, float)
    e[2] = math.remainder(e[2], 2 * math.pi)
    return bool(e @ np.linalg.solve(np.asarray(cov, float), e) > CHI2_3DOF_999)


def _pose_err(est, truth) -> tuple[float, float]:
    return (math.hypot(est[0] - truth[0], est[1] - truth[1]), abs(math.remainder(est[2] - truth[2], 2 * math.pi)))


def _rmse(e) -> float:
    e = np.asarray(e, float)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e ** 2))) if e.size else math.nan


def write_thesis(res: ThesisResult, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []

    def dump(name, rows, cols):
        p = out / name
        with open(p, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow({k: (f"{v:.9g}" if isinstance(v, float) else v) for k, v in r.items()})
        written.append(p)

    dump("beacons.csv", res.beacons, ["table", "heading_deg", "found", "x", "err_x", "y", "err_y", "beacon_id"])
    dump("positions.csv", res.positions, ["i", "x_est", "x_true", "err_x", "y_est", "y_true", "err_y", "theta_est",
                                          "theta_true", "err_theta", "status", "n_beacons"])
    dump("positions_noisy.csv", res.noisy, ["i", "trials", "rmse_pos", "rmse_theta", "crlb_pos", "crlb_theta",
                                            "oracle_rmse_pos", "oracle_rmse_theta", "n_ok", "n_no_fix",
                                            "n_outside", "outside"])
    written.append(plot_thesis(res, out / "positions.png"))
    return written


def plot_thesis(res: ThesisResult, path: Path) -> Path:
    """Like the thesis's Figure 4.5: real vs estimated positions on the field (thesis and beaconloc)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = load_map(THESIS_MAP)
    fig, ax = plt.subplots(figsize=(8, 6), constrained_layout=True)
    p = np.vstack([m.field.polygon, m.field.polygon[:1]])
    ax.plot(p[:, 0], p[:, 1], "k-", lw=1, label="field")
    ax.scatter(m.beacon_xy[:, 0], m.beacon_xy[:, 1], s=120, c="orange", edgecolors="k", label="beacons", zorder=3)
    tx = np.array([float(r["x_true"]) for r in res.thesis45])
    ty = np.array([float(r["y_true"]) for r in res.thesis45])
    ax.scatter(tx, ty, s=80, facecolors="none", edgecolors="k", label="real position", zorder=4)
    ax.scatter([float(r["x_est"]) for r in res.thesis45], [float(r["y_est"]) for r in res.thesis45], marker="x",
               c="tab:red", s=60, label="thesis estimate (RMSE 19.6 mm)", zorder=5)
    ax.scatter([r["x_est"] for r in res.positions], [r["y_est"] for r in res.positions], marker="+", c="tab:blue",
               s=120, label="beaconloc estimate (noise-free)", zorder=6)
    for r in res.positions:
        ax.annotate(str(r["i"]), (r["x_true"], r["y_true"]), textcoords="offset points", xytext=(6, 6))
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Real vs estimated robot positions (thesis Table 4.5 poses)")
    ax.legend(loc="lower right", fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def format_report(res: ThesisResult):
    """Rich tables: beaconloc beside the thesis's numbers and the bound."""
    from rich.table import Table

    tables = []
    t = Table(title="Tables 4.1-4.4: beacons seen from the origin (mm, err = true - estimate)")
    for c in ("table", "found", "beacon", "thesis err_x", "thesis err_y", "beaconloc err_x", "beaconloc err_y"):
        t.add_column(c, justify="right")
    thesis = {(r["table"], int(r["found"])): r for r in res.thesis41}
    for r in res.beacons:
        th = thesis.get((r["table"], r["found"]), {})
        t.add_row(r["table"], str(r["found"]), f"B{r['beacon_id']}",
                  f"{1000 * float(th.get('err_x', 'nan')):.2f}", f"{1000 * float(th.get('err_y', 'nan')):.2f}",
                  f"{1000 * r['err_x']:.4f}", f"{1000 * r['err_y']:.4f}")
    tables.append(t)
    t = Table(title="Table 4.5, noise-free (as SimTwo ran it): position and heading error")
    for c in ("pose", "thesis pos (mm)", "seed method here (mm)", "beaconloc pos (mm)", "thesis theta",
              "beaconloc theta (deg)", "no prior: status"):
        t.add_column(c, justify="right")
    for r, th, (_, se), (_, st, nh) in zip(res.positions, res.thesis45, res.seed, res.global_status):
        t.add_row(str(r["i"]), f"{1000 * math.hypot(float(th['err_x']), float(th['err_y'])):.1f}", f"{1000 * se:.1f}",
                  f"{1000 * math.hypot(r['err_x'], r['err_y']):.4f}", "copied from truth",
                  f"{math.degrees(abs(r['err_theta'])):.5f}", f"{st} ({nh})")
    tables.append(t)
    t = Table(title="Table 4.5 with the simtwo noise model: Monte-Carlo RMSE vs reference and bound")
    for c in ("pose", "trials", "beaconloc pos (mm)", "reference pos (mm)", "CRLB pos (mm)", "beaconloc theta (deg)",
              "reference theta (deg)", "CRLB theta (deg)", "ok outside 99.9 %"):
        t.add_column(c, justify="right")
    for r in res.noisy:
        t.add_row(str(r["i"]), str(r["trials"]), f"{1000 * r['rmse_pos']:.3f}", f"{1000 * r['oracle_rmse_pos']:.3f}",
                  f"{1000 * r['crlb_pos']:.3f}", f"{math.degrees(r['rmse_theta']):.4f}",
                  f"{math.degrees(r['oracle_rmse_theta']):.4f}", f"{math.degrees(r['crlb_theta']):.4f}",
                  f"{100 * r['outside']:.1f} %")
    tables.append(t)
    return tables


def summary(res: ThesisResult) -> dict:
    pos = np.array([math.hypot(r["err_x"], r["err_y"]) for r in res.positions])
    th = np.array([abs(r["err_theta"]) for r in res.positions])
    thesis = np.array([math.hypot(float(r["err_x"]), float(r["err_y"])) for r in res.thesis45])

    def pooled(key):
        return float(np.sqrt(np.mean([r[key] ** 2 for r in res.noisy])))

    return dict(noise_free_max_pos=float(pos.max()), noise_free_max_theta=float(th.max()),
                thesis_rmse_pos=float(np.sqrt(np.mean(thesis ** 2))),
                noisy_rmse_pos=pooled("rmse_pos"), noisy_rmse_theta=pooled("rmse_theta"),
                oracle_rmse_pos=pooled("oracle_rmse_pos"), oracle_rmse_theta=pooled("oracle_rmse_theta"),
                crlb_pos=pooled("crlb_pos"), crlb_theta=pooled("crlb_theta"),
                noisy_outside=sum(r["n_outside"] for r in res.noisy) / max(sum(r["n_ok"] for r in res.noisy), 1))
