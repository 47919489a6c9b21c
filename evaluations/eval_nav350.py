"""The SICK NAV350 recording (``/work/shared/data/nav350-crob-lab``): localize from the raw LaserScan with
the mount and the odometry taken from the bag's ``/tf``, and compare with the NAV350's own pose.

No reflector map ships with the bag. :func:`derive_map` builds one from the NAV350's own detections:
each point of ``/driver_laser_navigation/beacons_scan`` (laser frame) placed in the map by the unit's
pose of the same stamp (``/pose_ground_truth`` = T_map_base) and the laser mount T_base_laser from
``/tf``, p_map = T_map_base T_base_laser p_laser; the points clustered (greedy, 0.3 m), clusters seen in
fewer than a fifth of the scans dropped, each reflector the mean of its cluster (radius 0.045 m: 9 cm
reflectors). :func:`export_truth` writes ``/pose_ground_truth`` as TRUTH.csv.

    python -m evaluations.eval_nav350 [--bag BAG] [--out out/nav350] [--scan-stamp auto|first|last]

runs ``localize`` (``--min-intensity 3``, ``--scan-stamp auto`` by default: the driver stamps each scan
about 0.17 s after its first ray; ``--tracker ekf``, ``prior`` and ``none``, mount and odometry from /tf) and ``evaluate`` with no alignment, ``--align offset`` and ``--align offset+time`` (a constant
time offset too: the NAV350 stamps its pose at another point of its sweep than the LaserScan), and
prints the numbers with the share of ``ok`` rows outside their 99.9 % ellipse. The NAV350's pose is an
estimate, not the truth: the comparison adds its covariance (``--truth-sigma``, :data:`REFERENCE_SIGMA`:
4 mm and 0.1 deg standing, the unit's datasheet figures, and a timing uncertainty of T / sqrt(12) =
36 ms for a pose fixed somewhere within its 0.125 s sweep, centimetres at the drive's speed). ``--max-dt
0.07``: the truth is at 8 Hz, so a shifted stamp lies up to 62.5 ms from its nearest sample. The derived map
and the TRUTH.csv are written under ``--out`` only (never committed: they are data of the recording).
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from beaconloc.io.formats import write_truth
from beaconloc.io.recording import open_recording
from beaconloc.io.tf import compose, laser_mount_from_tf

BAG = Path("/work/shared/data/nav350-crob-lab/jarvis_circular_path_fast.bag")
SCAN_TOPIC = "/driver_laser_navigation/laser_scan"
BEACONS_TOPIC = "/driver_laser_navigation/beacons_scan"
TRUTH_TOPIC = "/pose_ground_truth"
REFLECTOR_RADIUS = 0.045  # m: 9 cm diameter reflectors (the dataset's README)
#: (s_xy m, s_theta rad, s_t s) of the NAV350's own pose (module docstring).
REFERENCE_SIGMA = (0.004, math.radians(0.1), 0.125 / math.sqrt(12.0))
ALIGNS = ("none", "offset", "offset+time")


def export_truth(bag, path) -> np.ndarray:
    """``/pose_ground_truth`` (the NAV350's pose of base_footprint in map) as TRUTH.csv; returns (M, 4)."""
    with open_recording(bag) as rec:
        truth = rec.ground_truth(TRUTH_TOPIC)
    write_truth(path, truth)
    return truth


def derive_map(bag, path, cluster_radius: float = 0.3, min_share: float = 0.2) -> np.ndarray:
    """A map YAML of the reflectors the NAV350 saw, placed by its own pose (module docstring);
    returns the (K, 2) reflector centres."""
    from rosbags.highlevel import AnyReader

    with open_recording(bag) as rec:
        truth = rec.ground_truth(TRUTH_TOPIC)
        buf = rec.transforms()
    mount = None
    pts, n_scans = [], 0
    with AnyReader([Path(bag)]) as rd:
        conns = [c for c in rd.connections if c.topic == BEACONS_TOPIC]
        for conn, _t, raw in rd.messages(connections=conns):
            m = rd.deserialize(raw, conn.msgtype)
            if mount is None:
                mount = laser_mount_from_tf(buf, "base_footprint", m.header.frame_id)
            s = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
            j = int(np.argmin(np.abs(truth[:, 0] - s)))
            if abs(truth[j, 0] - s) > 0.01:
                continue
            n_scans += 1
            T_map_laser = compose(truth[j, 1:], mount)
            for q in m.points:
                pts.append(compose(T_map_laser, [q.x, q.y, 0.0])[:2])
    clusters: list = []
    for q in pts:
        for c in clusters:
            if math.hypot(*(q - c[0] / c[1])) < cluster_radius:
                c[0] += q
                c[1] += 1
                break
        else:
            clusters.append([q.copy(), 1])
    centres = np.array([c[0] / c[1] for c in clusters if c[1] >= min_share * n_scans])
    lines = ["name: nav350-crob-lab (derived from the NAV350's own beacons)", "beacons:"]
    for k, (x, y) in enumerate(centres):
        lines.append(f"  - {{id: {k + 1}, x: {x:.4f}, y: {y:.4f}, radius: {REFLECTOR_RADIUS}}}")
    Path(path).write_text("\n".join(lines) + "\n")
    return centres


def run(bag=BAG, out=Path("out/nav350"), scan_stamp: str = "auto") -> dict:
    """Map, truth, localize (ekf, prior and none), evaluate with each alignment; a dict of results."""
    from typer.testing import CliRunner

    from beaconloc.jobs.cli import app

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    map_path, truth_path = out / "map.yaml", out / "TRUTH.csv"
    derive_map(bag, map_path)
    export_truth(bag, truth_path)
    runner = CliRunner()
    results = {}
    for tracker in ("ekf", "prior", "none"):
        poses = out / f"POSES_{tracker}.csv"
        r = runner.invoke(app, ["localize", str(bag), "--map", str(map_path), "--scan-topic", SCAN_TOPIC,
                                "--min-intensity", "3", "--tracker", tracker, "--scan-stamp", scan_stamp,
                                "--out", str(poses)])
        if r.exit_code != 0:
            raise RuntimeError(r.output)
        res = {"summary": r.output.strip().splitlines()[-1],
               "config": json.loads(poses.with_suffix(".config.json").read_text())}
        for align in ALIGNS:
            for ref in (False, True):
                ev = out / f"eval_{tracker}_{align}{'_ref' if ref else ''}"
                args = ["evaluate", str(poses), "--truth", str(truth_path), "--out", str(ev), "--align", align,
                        "--max-dt", "0.07", "--json"]
                if ref:
                    args += ["--truth-sigma", ",".join(f"{v:.6g}" for v in REFERENCE_SIGMA)]
                r = runner.invoke(app, args)
                if r.exit_code != 0:
                    raise RuntimeError(r.output)
                res[align + ("+ref" if ref else "")] = json.loads((ev / "metrics.json").read_text())
        results[tracker] = res
    return results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", type=Path, default=BAG)
    ap.add_argument("--out", type=Path, default=Path("out/nav350"))
    ap.add_argument("--scan-stamp", default="auto", choices=("first", "last", "auto"),
                    help="localize --scan-stamp (auto: the driver stamps near the end of the sweep)")
    a = ap.parse_args(argv)
    if not a.bag.exists():
        print(f"{a.bag}: not found")
        return 2
    res = run(a.bag, a.out, a.scan_stamp)
    for tracker, r in res.items():
        c = r["config"]
        print(f"--tracker {tracker}: {r['summary']}")
        print(f"  mount {c['laser_mount']} ({c['laser_mount_source']}), odometry: {c['odometry_source']}, "
              f"scan stamp: {c['scan_stamp']}")
        for align in ALIGNS:
            m = r[align]
            ok = m["by_status"].get("ok", {})
            pos, hd = ok.get("position_m", m["position_m"]), ok.get("heading_rad", m["heading_rad"])
            out_own = m["consistency"]["share_outside_999_pose"]
            out_ref = r[align + "+ref"]["consistency"]["share_outside_999_pose"]
            line = (f"  align {align}: ok rows position RMSE {1e3 * pos['rmse']:.1f} mm, median "
                    f"{1e3 * pos['median']:.1f} mm, max {1e3 * pos['max']:.1f} mm; heading RMSE "
                    f"{math.degrees(hd['rmse']):.2f} deg; outside 99.9 %: {100 * (out_own or 0):.1f} % "
                    f"(with the reference's covariance {100 * (out_ref or 0):.1f} %)")
            if "alignment" in m:
                al = m["alignment"]
                line += (f"; offset T_ours_theirs dx {1e3 * al['dx']:.1f} mm, dy {1e3 * al['dy']:.1f} mm, "
                         f"dtheta {math.degrees(al['dtheta']):.3f} deg ({al['n']} rows)")
                if "time_offset" in al:
                    line += f", time offset {1e3 * al['time_offset']:.1f} ms"
            print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
