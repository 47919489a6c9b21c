"""The survey on the real NAV350 drive beside the NAV350's own reflector detections: which is more self-consistent.

Two maps of the same 6 reflectors (9 cm), from the same 25 s drive
(``/work/shared/data/nav350-crob-lab/jarvis_circular_path_fast.bag``):
    surveyed  ``beaconloc survey`` on the raw LaserScan (mount and odometry from /tf, the intensity gate
              learned), the frame fixed by the NAV350's first pose (``--initial-pose``)
    NAV350    ``evaluations.eval_nav350.derive_map``: the unit's own detections (``beacons_scan``) placed
              by its own pose (``/pose_ground_truth``) and the mount, clustered
Self-consistency of each: every sighting of a reflector placed in the map by that map's own poses
(surveyed: the survey's solved pose of the scan, T_map_base T_base_laser, and the deskewed detection;
NAV350: its pose and its point), the distance of each sighting from its reflector's centre (the mean
of its sightings): the RMS per reflector and pooled. Also: the two maps after the best rigid alignment
(the NAV350's pose refers to its own reference point) and the surveyed beacons' own 1-sigma bound.

    python -m evaluations.eval_survey_nav350 [--bag BAG] [--out out/survey_nav350]
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from evaluations.eval_nav350 import BAG, BEACONS_TOPIC, REFLECTOR_RADIUS, SCAN_TOPIC, TRUTH_TOPIC, derive_map
from evaluations.eval_survey import _greedy, rigid_fit


def nav350_sightings(bag, centres: np.ndarray, tol: float = 0.3) -> list:
    """Per derived reflector: the (n, 2) map points of the NAV350's own detections within ``tol`` of it."""
    from rosbags.highlevel import AnyReader

    from beaconloc.io.recording import open_recording
    from beaconloc.io.tf import compose, laser_mount_from_tf

    with open_recording(bag) as rec:
        truth = rec.ground_truth(TRUTH_TOPIC)
        buf = rec.transforms()
    out = [[] for _ in centres]
    with AnyReader([Path(bag)]) as rd:
        conns = [c for c in rd.connections if c.topic == BEACONS_TOPIC]
        for conn, _t, raw in rd.messages(connections=conns):
            m = rd.deserialize(raw, conn.msgtype)
            mount = laser_mount_from_tf(buf, "base_footprint", m.header.frame_id)
            s = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
            j = int(np.argmin(np.abs(truth[:, 0] - s)))
            if abs(truth[j, 0] - s) > 0.01:
                continue
            T = compose(truth[j, 1:], mount)
            for q in m.points:
                p = compose(T, [q.x, q.y, 0.0])[:2]
                d = np.hypot(*(centres - p).T)
                if d.min() < tol:
                    out[int(d.argmin())].append(p)
    return [np.array(v).reshape(-1, 2) for v in out]


def survey_sightings(bag, result, settings, lidar, odometry, tol: float = 0.3) -> list:
    """Per surveyed beacon: the (n, 2) map points of the survey's own detections in its key scans, each
    placed by the survey's solved pose of its scan (deskewed as the survey does)."""
    from beaconloc.io.sources import read_recording
    from beaconloc.pipeline.survey import _compose, _FrontEnd
    from beaconloc.pipeline.tracker import OdometryTrack

    fe = _FrontEnd(lidar, settings, OdometryTrack(odometry), result.poses[0, 1:], None, None, None)
    xy = np.array([[b.x, b.y] for b in result.beacons])
    out = [[] for _ in result.beacons]
    src = read_recording(bag, SCAN_TOPIC)
    for k, scan in enumerate(src.scans()):
        if not result.solved[k]:
            continue
        L = _compose(result.poses[k, 1:], fe.T_bl)
        for o in fe._deskewed(scan):
            p = L[:2] + o[0] * np.array([math.cos(L[2] + o[1]), math.sin(L[2] + o[1])])
            d = np.hypot(*(xy - p).T)
            if d.min() < tol:
                out[int(d.argmin())].append(p)
    return [np.array(v).reshape(-1, 2) for v in out]


def spread(points: np.ndarray) -> float:
    """RMS distance (m) of points (n, 2) from their mean."""
    return float(np.sqrt(np.mean(np.sum((points - points.mean(0)) ** 2, 1)))) if len(points) > 1 else math.nan


def run(bag=BAG, out=Path("out/survey_nav350")) -> dict:
    from beaconloc.io.sources import lidar_for, read_recording
    from beaconloc.jobs.localize import resolve_frames, resolve_intensity_gate
    from beaconloc.pipeline.survey import SurveySettings, survey

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    centres = derive_map(bag, out / "nav350_map.yaml")
    src = read_recording(bag, SCAN_TOPIC)
    frames = resolve_frames(src)
    lidar = lidar_for(src.first, frames.laser_mount, None, None, src.noise)
    gate = resolve_intensity_gate(None, src.scans)
    st = SurveySettings(radius=REFLECTOR_RADIUS, min_intensity=float(gate["min_intensity"] or 0.0))
    from beaconloc.io.recording import open_recording

    with open_recording(bag) as rec:
        truth = rec.ground_truth(TRUTH_TOPIC)
    j0 = int(np.argmin(np.abs(truth[:, 0] - src.first.stamp)))
    res = survey(src.scans(), frames.odometry, lidar, st, initial_pose=truth[j0, 1:])
    sxy = np.array([[b.x, b.y] for b in res.beacons])
    pairs = _greedy(sxy, centres, 0.5)
    R, t = rigid_fit(sxy[[a for a, _ in pairs]], centres[[i for _, i in pairs]])
    diff = (sxy[[a for a, _ in pairs]] @ R.T + t) - centres[[i for _, i in pairs]]
    nav_pts = nav350_sightings(bag, centres)
    sur_pts = survey_sightings(bag, res, st, lidar, frames.odometry)
    rows = []
    for a, i in sorted(pairs, key=lambda p: p[1]):
        b = res.beacons[a]
        rows.append(dict(reflector=i + 1, survey_id=b.id, survey_n=len(sur_pts[a]), survey_spread=spread(sur_pts[a]),
                         survey_sigma=math.sqrt(np.trace(b.cov_shape if b.cov_shape is not None else b.cov)),
                         nav_n=len(nav_pts[i]), nav_spread=spread(nav_pts[i])))

    def pooled(pts):
        d = np.concatenate([np.sum((p - p.mean(0)) ** 2, 1) for p in pts if len(p) > 1])
        return float(np.sqrt(np.mean(d)))

    matched = {a for a, _ in pairs}
    return dict(rows=rows, extra=[b for k, b in enumerate(res.beacons) if k not in matched],
                survey_pooled=pooled([sur_pts[a] for a, _ in pairs]), nav_pooled=pooled([nav_pts[i] for _, i in pairs]),
                aligned_rms=float(np.sqrt(np.mean(np.sum(diff ** 2, 1)))),
                rotation_deg=math.degrees(math.atan2(R[1, 0], R[0, 0])), translation=t, result=res,
                gate=gate, frames=frames)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", type=Path, default=BAG)
    ap.add_argument("--out", type=Path, default=Path("out/survey_nav350"))
    a = ap.parse_args(argv)
    if not a.bag.exists():
        print(f"{a.bag}: not found")
        return 2
    r = run(a.bag, a.out)
    res = r["result"]
    print(f"survey: {len(res.beacons)} beacons ({len(r['rows'])} matched to the NAV350's 6 reflectors), "
          f"{res.stats['key_scans']} key scans of {res.stats['scans']}, {res.stats['seconds']:.1f} s; mount "
          f"{r['frames'].laser_mount_source}, odometry {r['frames'].odometry_source}, gate {r['gate']['min_intensity']:.3g}")
    print("reflector survey-id  sightings spread(mm) sigma(mm) | NAV350 sightings spread(mm)")
    for w in r["rows"]:
        print(f"{w['reflector']:9d} {w['survey_id']:>9s} {w['survey_n']:10d} {1e3 * w['survey_spread']:10.1f} "
              f"{1e3 * w['survey_sigma']:9.1f} | {w['nav_n']:16d} {1e3 * w['nav_spread']:11.1f}")
    print(f"pooled spread: survey {1e3 * r['survey_pooled']:.1f} mm, NAV350 {1e3 * r['nav_pooled']:.1f} mm "
          f"(ratio NAV350 / survey {r['nav_pooled'] / r['survey_pooled']:.1f})")
    print(f"the two maps after the best rigid alignment: RMS {1e3 * r['aligned_rms']:.1f} mm (rotation "
          f"{r['rotation_deg']:.2f} deg, translation {1e3 * r['translation'][0]:.0f}, {1e3 * r['translation'][1]:.0f} mm)")
    for b in r["extra"]:
        print(f"not a NAV350 reflector: {b.id} at ({b.x:.3f}, {b.y:.3f}), {b.sightings} sightings, sigma "
              f"{1e3 * math.sqrt(np.trace(b.cov)):.0f} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
