"""SimTwo bridge benchmark on 127.0.0.1: latency at 100 packets/s of 360-ray sweeps, and robustness
against 10,000 malformed packets interleaved with good ones.

    python -m bench.bench_simtwo [--format thesis|lines|binary] [--seconds 10] [--rate 100]
                                 [--malformed 10000] [--callback module:function] [--real]

Latency is measured at the bridge from ``recvfrom`` returning to ``sendto`` returning (packet-in to
reply-out), and also as the client's round trip.  ``--callback`` plugs a real localizer
(``localize(scan, encoders, truth) -> PoseReply``); the default is a fake one that does a little
numpy work on the scan.  ``--real`` runs the ``beaconloc simtwo`` command body itself
(``beaconloc.live.run.run_simtwo``: the real localizer with the previous fix as prior, POSES.csv written
to a temporary folder) on sweeps of a robot driving a figure eight, simulated by
``beaconloc.live.run.simulated_sweeps`` (the thesis's LiDAR and noise on the Robot@Factory Lite map), and
also reports the position error of the replies against the packets' ground truth.  The parse step is also timed against a plain numpy parser of the same
packet (``np.array(line.split(','), float)``, no validation), in the same run.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import platform
import time

import numpy as np

from beaconloc.live.simtwo import (
    PoseReply,
    ReplayClient,
    SimTwoBridge,
    Sweep,
    packet_format,
)


def fake_localize(scan, encoders, truth):
    r = scan.normalized_ranges()
    ok = np.isfinite(r)
    a = scan.angles()[ok]
    x = float(np.mean(r[ok] * np.cos(a))) if ok.any() else 0.0
    y = float(np.mean(r[ok] * np.sin(a))) if ok.any() else 0.0
    return PoseReply(x, y, 0.0, "ok", int(ok.sum()))


def load_callback(spec: str):
    mod, _, fn = spec.partition(":")
    return getattr(importlib.import_module(mod), fn)


def sweeps(n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        r = rng.uniform(0.2, 5.8, 360)
        r[rng.random(360) < 0.2] = np.nan
        out.append(Sweep(r, np.round(rng.normal(0, 1000, 4)), tuple(rng.normal(0, 0.5, 3))))
    return out


def pct(a, q):
    return float(np.percentile(np.asarray(a) * 1e3, q))


def malformed(rng, good: bytes, binary: bool) -> bytes:
    """A packet malformed for sure: junk, cut to under half, a corrupted ranges line (text: a '#')
    or magic (binary), or one byte / line too many."""
    k = int(rng.integers(0, 4))
    if k == 0:
        return b"#" + rng.integers(0, 256, int(rng.integers(0, 1500)), dtype=np.uint8).tobytes()
    if k == 1:
        return good[:int(rng.integers(0, len(good) // 2))]
    b = bytearray(good)
    if k == 2:
        if binary:
            b[int(rng.integers(0, 3))] ^= 0x20
        else:
            start = b.index(b"\n") + 1  # the ranges follow the header line in every text preset
            end = b.find(b"\n", start)    # inside the ranges line: a '#' in a lenient header/trailer is accepted
            end = len(b) if end < 0 else end
            b[int(rng.integers(start, min(start + 1500, end)))] = ord("#")
        return bytes(b)
    return bytes(b) + (b"\0" if binary else b"\n1")


def interleave(client, packets, args, rng):
    """``args.malformed`` malformed packets, ``args.bad_per_good`` before each good one (cycling through
    ``packets``), every good one waiting for its reply: (good sent, malformed sent, replies, seconds)."""
    n_good = n_bad = answered = 0
    t = time.perf_counter()
    while n_bad < args.malformed:
        good = packets[n_good % len(packets)]
        for _ in range(min(args.bad_per_good, args.malformed - n_bad)):
            client.send(malformed(rng, good, args.format == "binary"))
            n_bad += 1
        rep, _ = client.request(good)
        n_good += 1
        answered += rep is not None
    return n_good, n_bad, answered, time.perf_counter() - t


def parse_ratio(args, fmt, packets) -> None:
    """The parse step against a plain numpy parser of the same packets."""
    if args.format != "binary":
        sep = "," if args.format == "thesis" else None
        reps = 2000
        t = time.perf_counter()
        for i in range(reps):
            fmt.parse(packets[i % len(packets)])
        t_ours = (time.perf_counter() - t) / reps
        t = time.perf_counter()
        for i in range(reps):
            line = packets[i % len(packets)].decode().split("\r\n")[1]
            r = np.array(line.split(sep), dtype=float)
            r[r <= 0] = np.nan
        t_plain = (time.perf_counter() - t) / reps
        print(f"parse: {1e6 * t_ours:.1f} us/packet validated vs {1e6 * t_plain:.1f} us plain numpy "
              f"(ratio plain/ours = {t_plain / t_ours:.2f}x)")



# ---------------------------------------------------------------------------------------------------
# Plain-numpy twins of the EKF tracker's per-scan steps that now run in C++ (the tracker's code before they
# moved): the baseline of the ratio printed by --real, and the reference of tests/test_tracker_core.py.
# ---------------------------------------------------------------------------------------------------

def _np_wrap(a):
    return (np.asarray(a, float) + np.pi) % (2 * np.pi) - np.pi


def _np_relative(a, b):
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, b[..., 2] - a[..., 2]], axis=-1)


def numpy_pose_at(t_samples, cols, t):
    t = np.asarray(t, float)
    return np.stack([np.interp(t, t_samples, c) for c in cols], axis=-1)


def numpy_relative_poses(t_samples, cols, stamp, times):
    """T_odom_base(stamp)^-1 T_odom_base(t) (n, 3): np.interp per column, heading wrapped."""
    s = numpy_pose_at(t_samples, cols, np.array([stamp]))[0]
    rel = _np_relative(s[None], numpy_pose_at(t_samples, cols, np.asarray(times, float)))
    rel[:, 2] = _np_wrap(rel[:, 2])
    return np.ascontiguousarray(rel)


def numpy_segments(t_samples, cols, t0, t1):
    """(dt, delta (3,), spacing) per odometry segment between t0 and t1."""
    i0, i1 = np.searchsorted(t_samples, [t0, t1], side="right")
    knots = np.concatenate([[t0], t_samples[i0:i1], [t1]])
    knots = knots[np.concatenate([[True], np.diff(knots) > 0])]
    if knots.size < 2:
        return []
    P = numpy_pose_at(t_samples, cols, knots)
    rel = _np_relative(P[:-1], P[1:])
    mid = 0.5 * (knots[:-1] + knots[1:])
    j = np.clip(np.searchsorted(t_samples, mid, side="right"), 1, t_samples.size - 1)
    return list(zip(np.diff(knots), rel, t_samples[j] - t_samples[j - 1]))


def numpy_predict(ekfs, segments, s):
    """The tracker's odometry prediction of each beaconloc.pipeline.ekf.Ekf (settings s); returns the jumps."""
    import math

    b, jumps = s.robot.wheel_base, 0
    rw = np.diag([s.random_walk_position ** 2, s.random_walk_position ** 2, s.random_walk_heading ** 2])
    for dt, (dx, dy, dth), spacing in segments:
        gap = spacing > s.max_odom_gap
        chord = math.hypot(dx, dy)
        if chord / dt > s.max_speed or abs(dth) / dt > s.max_omega:
            jumps += 1
            for e in ekfs:
                e.reset(e.pose, e.cov + rw * dt)
            continue
        sgn = -1.0 if dx < 0 else 1.0
        half = 0.5 * dth
        d = sgn * chord * (half / math.sin(half) if abs(half) > 1e-9 else 1.0)
        dl, dr = d - 0.5 * dth * b, d + 0.5 * dth * b
        for e in ekfs:
            th = float(e.pose[2])
            e.predict_arcs(dl, dr, b)
            if s.systematic > 0 or gap:
                a = th + half
                ca, sa = math.cos(a), math.sin(a)
                qd, qth = (s.systematic * d) ** 2, (s.systematic * dth) ** 2
                g01, g11 = -0.5 * d * sa, 0.5 * d * ca
                q = np.array([[ca * ca * qd + g01 * g01 * qth, ca * sa * qd + g01 * g11 * qth, g01 * qth],
                              [ca * sa * qd + g01 * g11 * qth, sa * sa * qd + g11 * g11 * qth, g11 * qth],
                              [g01 * qth, g11 * qth, qth]])
                if gap:
                    q += rw * dt
                e.reset(e.pose, e.cov + q)
    return jumps


def numpy_refit(scan, z, rel_rays, first_ray, last_ray, T_base_laser, core_detector):
    """One detection refitted on its rays deskewed into the stamp laser frame, or None (numpy around the
    compiled single-run detector)."""
    from beaconloc import _core
    from beaconloc.pipeline.deskew import deskew_scan_poses
    from beaconloc.pipeline.detect import Detections

    n = scan.n_rays
    f, l = int(first_ray), int(last_ray)
    k = np.arange(f, f + (l - f) % n + 1)
    idx = k % n
    inc = scan.angle_increment
    ang = scan.angle_min + inc * k
    rel = np.ascontiguousarray(rel_rays[idx])
    if not np.all(np.isfinite(rel)):
        return None
    rz, ra = deskew_scan_poses(z[idx], ang, rel, T_base_laser)
    bad = ~np.isfinite(ra)
    ra = ra.copy()
    ra[bad] = ang[bad] + rel[bad, 2]
    ra = ang[0] + np.unwrap(ra - ang[0])
    step = np.diff(ra)
    if step.size and not (np.all(step > 0) if inc > 0 else np.all(step < 0)):
        return None
    rr = np.concatenate([[np.nan], rz, [np.nan]])
    aa = np.concatenate([[ra[0] - inc], ra, [ra[-1] + inc]])
    ii = np.concatenate([[0.0], scan.intensities[idx], [0.0]]) if scan.intensities.size == n else None
    d2 = Detections._from_core(_core.detect_beacons(np.ascontiguousarray(rr), np.ascontiguousarray(aa), ii,
                                                    None, False, core_detector))
    if len(d2) != 1:
        return None
    c = d2.cov[0]
    return np.array([d2.range[0], float(_np_wrap(d2.bearing[0])), c[0, 0], c[0, 1], c[1, 1]])


def tracker_steps_ratio(sw, model, truth, n_scans: int = 300) -> None:
    """The EKF tracker's scan step alone (LiveTracker with the packets' encoders, in this process), and its
    deskew + prediction pieces in C++ against their plain-numpy twins on the same scans, same run."""
    from beaconloc.live.run import LiveTracker
    from beaconloc.model.maps import load_map

    n_scans = min(n_scans, len(sw))
    lt = LiveTracker(load_map("robot-at-factory-lite"), model, None, tuple(truth[0, 1:4]))
    tr, period = lt.tracker, float(model.scan_period)
    steps, t_cpp, t_np = [], [], []
    for k in range(n_scans):
        scan = sw[k].to_scan(model, k * period)
        t = time.perf_counter()
        lt(scan, None, sw[k].encoders)
        steps.append(time.perf_counter() - t)
        # the per-scan pieces that moved to C++, timed on this scan after the step
        od = tr.odometry
        if len(od) < 2 or not od.covers(scan.stamp, scan.stamp + model.time_increment * scan.n_rays):
            continue
        z = scan.normalized_ranges()
        _, times = tr._fan(scan)
        det, _ = tr.detect(scan)
        t0, t1 = scan.stamp - period, scan.stamp
        ekfs_c = [tr._new_ekf(h.ekf.pose, h.ekf.cov) for h in tr.hyps]
        ekfs_n = [tr._new_ekf(h.ekf.pose, h.ekf.cov) for h in tr.hyps]
        t = time.perf_counter()
        rel_rays = od.relative_poses(scan.stamp, scan.stamp + times)
        tr._refit(scan, z, rel_rays, det)
        tr._predict_odometry(ekfs_c, t0, t1)
        t_cpp.append(time.perf_counter() - t)
        t = time.perf_counter()
        rel_np = numpy_relative_poses(od.t, od.columns(), scan.stamp, scan.stamp + times)
        for j in range(len(det)):
            numpy_refit(scan, z, rel_np, det.first_ray[j], det.last_ray[j], tr.T_base_laser, tr._core_detector)
        numpy_predict(ekfs_n, numpy_segments(od.t, od.columns(), t0, t1), tr.settings)
        t_np.append(time.perf_counter() - t)
    print(f"EKF tracker step alone (LiveTracker, encoders, 360 rays): p50 {pct(steps, 50):.3f} ms, "
          f"p99 {pct(steps, 99):.3f} ms")
    if t_cpp:
        print(f"  its deskew refit + ray poses + odometry prediction: {1e3 * np.median(t_cpp):.3f} ms/scan compiled vs "
              f"{1e3 * np.median(t_np):.3f} ms plain numpy (median, {len(t_cpp)} scans; ratio numpy/compiled = "
              f"{np.median(t_np) / np.median(t_cpp):.1f}x)")


def _serve_real(fmt, n_packets, initial_pose, out, q, tracker_mode="prior"):
    from beaconloc.live.run import run_simtwo

    logging.getLogger("beaconloc.live.simtwo").setLevel(logging.ERROR)  # 10,000 rejections are expected
    try:
        r = run_simtwo(fmt=fmt, listen=("127.0.0.1", 0), out=out, max_packets=n_packets, timeout=10.0,
                       initial_pose=initial_pose, status=False, on_ready=lambda addr: q.put(("ready", addr)),
                       tracker_mode=tracker_mode, clock="sweeps")
        q.put(("done", r))
    except BaseException as e:  # report, never hang the benchmark
        q.put(("error", repr(e)))


class _RealBridge:
    """``run_simtwo`` (the ``beaconloc simtwo`` body) in its own process, as SimTwo would talk to it:
    ``.address`` once serving, ``.result`` (a ``live.SimtwoResult``) after the last packet."""

    def __init__(self, fmt, n_packets: int, initial_pose, out, tracker_mode: str = "prior"):
        import multiprocessing as mp

        ctx = mp.get_context("fork")
        self._q = ctx.Queue()
        self._proc = ctx.Process(target=_serve_real, args=(fmt, n_packets, initial_pose, out, self._q, tracker_mode),
                                 daemon=True)
        self.result = None
        self.address = None

    def __enter__(self):
        self._proc.start()
        kind, val = self._q.get(timeout=60)
        if kind != "ready":
            raise RuntimeError(f"run_simtwo did not start: {val}")
        self.address = val
        return self

    def __exit__(self, *exc):
        kind, val = self._q.get(timeout=60)
        if kind != "done":
            raise RuntimeError(f"run_simtwo failed: {val}")
        self.result = val
        self._proc.join(10)


def main_real(args, fmt) -> int:
    import math
    import tempfile
    from pathlib import Path

    from beaconloc.live.run import simulated_sweeps

    n = int(args.seconds * args.rate)
    n_sim = n  # one drive, no jump back to its start
    sw, truth = simulated_sweeps(n_sim, seed=0, with_encoders="encoders" in getattr(fmt, "fields", ()))
    packets = [fmt.encode(s) for s in sw]
    print(f"machine: {platform.machine()} {platform.python_implementation()} {platform.python_version()}; "
          f"format {args.format}, {len(packets[0])} bytes/packet; REAL localizer (beaconloc simtwo body) on "
          f"{n_sim} simulated sweeps of a moving robot")
    parse_ratio(args, fmt, packets)
    # the localizer step alone, in this process (what the bridge adds on top is parse + UDP + the log)
    from beaconloc.live.run import LiveLocalizer, simtwo_lidar
    from beaconloc.model.maps import load_map
    from beaconloc.pipeline.localizer import Localizer

    model = simtwo_lidar()
    ll = LiveLocalizer(Localizer(load_map("robot-at-factory-lite"), model), tuple(truth[0, 1:4]))
    steps = []
    for k in range(min(n_sim, 1000)):
        scan = sw[k].to_scan(model, float(k))
        t = time.perf_counter()
        ll.step(scan)
        steps.append(time.perf_counter() - t)
    print(f"localizer step alone (360 rays, previous fix as prior): p50 {pct(steps, 50):.3f} ms, "
          f"p99 {pct(steps, 99):.3f} ms")
    if "encoders" in getattr(fmt, "fields", ()) and args.tracker not in ("none", "prior"):
        tracker_steps_ratio(sw, model, truth)
    tmp = Path(tempfile.mkdtemp(prefix="bench_simtwo_"))
    print(f"bridge localizer: --tracker {args.tracker} (auto = the EKF when the packets carry encoders), "
          "--clock sweeps")
    with _RealBridge(fmt, n, None if args.tracker == "none" else tuple(truth[0, 1:4]), tmp / "poses.csv", args.tracker) as rb, \
            ReplayClient(rb.address, timeout=1.0) as client:
        t = time.perf_counter()
        res = client.replay([packets[i % n_sim] for i in range(n)], rate_hz=args.rate)
        dt = time.perf_counter() - t
    r = rb.result
    rtts = [x for rep, x in res if rep is not None]
    answered = sum(rep is not None for rep, _ in res)
    err = [math.hypot(rep.x - sw[i % n_sim].truth[0], rep.y - sw[i % n_sim].truth[1])
           for i, (rep, _) in enumerate(res) if rep is not None and rep.status != "no_fix"]
    print(f"latency at {n / dt:.0f} packets/s achieved ({args.rate:.0f} asked), {n} sweeps: answered {answered}/{n}, "
          f"fixes {r.counters['fixes']}, no_fix {r.counters['no_fix']}")
    print(f"  bridge packet-in -> reply-out: p50 {r.latency_ms['p50']:.3f} ms, p99 {r.latency_ms['p99']:.3f} ms, "
          f"max {r.latency_ms['max']:.3f} ms (target p99 <= 2 ms)")
    print(f"  client round trip:             p50 {pct(rtts, 50):.3f} ms, p99 {pct(rtts, 99):.3f} ms")
    if err:
        print(f"  position error vs packet truth (the sweep's start): median {1e3 * np.median(err):.1f} mm, "
              f"max {1e3 * np.max(err):.1f} mm")
    p99 = r.latency_ms["p99"]

    rng = np.random.default_rng(1)
    n_good = -(-args.malformed // args.bad_per_good)
    with _RealBridge(fmt, n_good + args.malformed, tuple(truth[0, 1:4]), tmp / "poses_bad.csv") as rb, \
            ReplayClient(rb.address, timeout=2.0) as client:
        sent_good, n_bad, answered, dt = interleave(client, packets, args, rng)
    c = rb.result.counters
    ok = answered == sent_good and c["rejected"] == n_bad and c["packets"] == sent_good + n_bad
    print(f"robustness: {n_bad} malformed interleaved with {sent_good} good in {dt:.1f} s: "
          f"{answered}/{sent_good} good answered, {c['rejected']}/{n_bad} malformed counted, "
          f"{rb.result.rows} POSES rows -> {'PASS' if ok else 'FAIL'}")
    print(f"  {rb.result.summary}")
    return 0 if ok and p99 <= 2.0 else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--format", default="thesis", choices=["thesis", "lines", "binary"])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--malformed", type=int, default=10000)
    ap.add_argument("--bad-per-good", type=int, default=10)
    ap.add_argument("--callback", default=None, help="module:function localizer (default: a fake)")
    ap.add_argument("--tracker", default="auto", choices=["auto", "ekf", "prior", "none"],
                    help="--real: the bridge's localizer mode (auto: the EKF with the packets' encoders)")
    ap.add_argument("--real", action="store_true", help="the real localizer (beaconloc simtwo) on simulated "
                    "sweeps of a moving robot")
    args = ap.parse_args(argv)
    if args.real:
        return main_real(args, packet_format(args.format))
    cb = load_callback(args.callback) if args.callback else fake_localize
    fmt = packet_format(args.format)
    n = int(args.seconds * args.rate)
    packets = [fmt.encode(s) for s in sweeps(min(n, 200))]
    print(f"machine: {platform.machine()} {platform.python_implementation()} {platform.python_version()}; "
          f"format {args.format}, {len(packets[0])} bytes/packet, callback "
          f"{args.callback or 'fake (numpy mean of the points)'}")

    parse_ratio(args, fmt, packets)

    with SimTwoBridge(cb, fmt=fmt, listen=("127.0.0.1", 0)) as bridge, \
            ReplayClient(bridge.address, timeout=1.0) as client:
        res = client.replay([packets[i % len(packets)] for i in range(n)], rate_hz=args.rate)
        rtts = [r for rep, r in res if rep is not None]
        lat = list(bridge.latencies)
        answered = sum(rep is not None for rep, _ in res)
        bridge.stop()
        print(f"latency at {args.rate:.0f} packets/s, {n} sweeps of 360 rays: answered {answered}/{n}")
        print(f"  bridge packet-in -> reply-out: p50 {pct(lat, 50):.3f} ms, p99 {pct(lat, 99):.3f} ms, "
              f"max {pct(lat, 100):.3f} ms (target p99 <= 2 ms)")
        print(f"  client round trip:             p50 {pct(rtts, 50):.3f} ms, p99 {pct(rtts, 99):.3f} ms")
        p99 = pct(lat, 99)

    rng = np.random.default_rng(1)
    with SimTwoBridge(cb, fmt=fmt, listen=("127.0.0.1", 0)) as bridge, \
            ReplayClient(bridge.address, timeout=2.0) as client:
        n_good, n_bad, answered, dt = interleave(client, packets, args, rng)
        bridge.stop()  # counters are final once the loop has ended
        c = bridge.counters
        ok = answered == n_good and c.rejected == n_bad and c.packets == n_good + n_bad
        print(f"robustness: {n_bad} malformed interleaved with {n_good} good in {dt:.1f} s: "
              f"{answered}/{n_good} good answered, {c.rejected}/{n_bad} malformed counted -> "
              f"{'PASS' if ok else 'FAIL'}")
        print(f"  {bridge.status_line()}")
    return 0 if ok and p99 <= 2.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
