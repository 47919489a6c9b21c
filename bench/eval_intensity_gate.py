"""The intensity gate learned with no flag on the two real recordings, against the hand-set thresholds.

    python -m bench.eval_intensity_gate [--data ../shared/data]

- Skoltech Eurobot 2018 (Hokuyo, ``skoltech-eurobot-2018/laser_scans1.npy``): the learned gate and its
  statistics (the localization itself is in ``bench.eval_skoltech``);
- SICK NAV350 (``nav350-crob-lab/jarvis_circular_path_fast.bag``, ``/driver_laser_navigation/laser_scan``,
  204 scans; no reflector map ships with it): the learned gate, and per scan how many of the 6 reflectors
  the detector finds (9 cm cylinders, R = 45 mm) with it, with ``--min-intensity 3`` (the user's) and with
  no gate. A detection counts as a reflector when it lies within 0.15 m of one the NAV350 itself reported
  on ``/driver_laser_navigation/beacons_scan`` (PointCloud, laser frame) for the nearest stamp; the rest
  are false detections.

Prints a table; reads the recordings from ``--data`` and skips one that is absent.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from beaconloc.io.sources import lidar_for, read_recording
from beaconloc.pipeline.detect import DetectorConfig, detect
from beaconloc.pipeline.intensity import LEARN_SCANS, estimate_intensity_gate

NAV_BAG = "nav350-crob-lab/jarvis_circular_path_fast.bag"
NAV_TOPIC = "/driver_laser_navigation/laser_scan"
NAV_BEACONS = "/driver_laser_navigation/beacons_scan"
NAV_RADIUS = 0.045
MATCH = 0.15


def nav_reflectors(bag: Path) -> tuple[np.ndarray, list]:
    """The NAV350's own reflector detections: stamps (M,) and per stamp an (k, 2) array (laser frame, m)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    stamps, points = [], []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS1_NOETIC)) as r:
        conns = [c for c in r.connections if c.topic == NAV_BEACONS]
        for c, _, raw in r.messages(connections=conns):
            m = r.deserialize(raw, c.msgtype)
            stamps.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec)
            points.append(np.array([[p.x, p.y] for p in m.points], float).reshape(-1, 2))
    return np.array(stamps), points


def nav350(data: Path) -> list[str]:
    bag = data / NAV_BAG
    if not bag.exists():
        return [f"NAV350: {bag} not found, skipped"]
    src = read_recording(bag, NAV_TOPIC)
    scans = list(src.scans())
    gate = estimate_intensity_gate(iter(scans), LEARN_SCANS)
    model = lidar_for(scans[0])
    ref_t, ref_p = nav_reflectors(bag)
    lines = [f"NAV350 ({len(scans)} scans): learned gate {gate.describe()}; valley {gate.valley:.2f}, "
             f"clustered {gate.clustered:.3f}, from {gate.n_scans} scans / {gate.n_returns} returns"]
    lines.append(f"{'gate':28s}{'reflectors/scan (NAV350: ' + format(np.mean([len(p) for p in ref_p]), '.2f') + ')':>34s}"
                 f"{'min':>5s}{'false/scan':>12s}{'scans with >= 3':>17s}")
    for name, t in ((f"auto {gate.min_intensity:.3g}", gate.min_intensity), ("--min-intensity 3", 3.0),
                    ("off (geometry only)", 0.0)):
        cfg = DetectorConfig.for_lidar(model, NAV_RADIUS, max_range=8.0, min_intensity=t)
        hits, false = [], []
        for s in scans:
            d = detect(s, config=cfg)
            ref = ref_p[int(np.argmin(np.abs(ref_t - s.stamp)))]
            xy = np.c_[d.x, d.y]
            if len(ref) and len(xy):
                dist = np.hypot(xy[:, None, 0] - ref[None, :, 0], xy[:, None, 1] - ref[None, :, 1])
                found = int((dist.min(axis=0) < MATCH).sum())
                extra = int((dist.min(axis=1) >= MATCH).sum())
            else:
                found, extra = 0, len(xy)
            hits.append(found)
            false.append(extra)
        hits, false = np.array(hits), np.array(false)
        lines.append(f"{name:28s}{hits.mean():34.2f}{hits.min():5d}{false.mean():12.2f}{int((hits >= 3).sum()):17d}")
    return lines


def skoltech(data: Path) -> list[str]:
    p = data / "skoltech-eurobot-2018/laser_scans1.npy"
    if not p.exists():
        return [f"Skoltech: {p} not found, skipped"]
    g = estimate_intensity_gate(read_recording(p).scans(), LEARN_SCANS)
    return [f"Skoltech ({p.name}): learned gate {g.describe()}; valley {g.valley:.2f}, clustered "
            f"{g.clustered:.3f}, from {g.n_scans} scans / {g.n_returns} returns (hand-set: 3500)"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data")
    a = ap.parse_args(argv)
    print("\n".join(skoltech(a.data) + [""] + nav350(a.data)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
