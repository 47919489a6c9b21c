"""End to end: ``beaconloc simtwo`` (UDP on loopback, real localizer, replayed simulated sweeps) and
``beaconloc x4`` (X4Emulator on a pseudo-terminal streaming revolutions cast in the simulator)."""
import math
import os
import socket
import subprocess
import sys
import threading

import numpy as np
import pytest

from beaconloc.io.formats import read_poses, write_truth
from beaconloc.jobs.localize import LocalizeJob, run_localize
from beaconloc.jobs.thesis import thesis_lidar
from beaconloc.live.run import (
    LiveLocalizer,
    PoseLog,
    parse_host_port,
    run_simtwo,
    run_x4,
    simtwo_lidar,
    simulated_sweeps,
)
from beaconloc.live.simtwo import PoseReply, ReplayClient, Sweep, packet_format
from beaconloc.model.sensors import THESIS_T_BASE_LASER
from beaconloc.sim.simulator import World, simulate_scan

serial = pytest.importorskip("serial")


class _Serve:
    """run_simtwo in a thread; ``address`` once it listens, ``result`` after it returned."""

    def __init__(self, **kw):
        self.kw = dict(listen=("127.0.0.1", 0), status=False, **kw)
        self.ready = threading.Event()
        self.result = None
        self.error = None
        self.address = None

    def _on_ready(self, addr):
        self.address = addr
        self.ready.set()

    def _body(self):
        try:
            self.result = run_simtwo(on_ready=self._on_ready, **self.kw)
        except BaseException as e:  # pragma: no cover - reported by the test
            self.error = e
            self.ready.set()

    def __enter__(self):
        self.thread = threading.Thread(target=self._body, daemon=True)
        self.thread.start()
        assert self.ready.wait(10)
        assert self.error is None, self.error
        return self

    def __exit__(self, *exc):
        self.thread.join(10)
        assert not self.thread.is_alive()
        assert self.error is None, self.error


def _pos_err(rep, truth):
    return math.hypot(rep.x - truth[0], rep.y - truth[1])


# ------------------------------------------------------------------------------------------ simtwo

def test_default_bridge_is_the_thesis_scene():
    """No option at all: thesis packets, Robot@Factory Lite, simtwo LiDAR with ray 0 along +x."""
    model = simtwo_lidar()
    assert model.T_base_laser == THESIS_T_BASE_LASER
    assert model.n_rays == 360 and abs(model.angle_increment - 2 * math.pi / 359) < 1e-15
    world = World.from_map("robot-at-factory-lite")
    truth = np.array([0.25, -0.15, 0.6])
    scan, _ = simulate_scan(world, thesis_lidar(), truth, rng=3)
    r = np.where(np.asarray(scan.ranges) > 0, scan.ranges, np.nan)
    pkt = packet_format("thesis").encode(Sweep(r))
    with _Serve(max_packets=1, initial_pose=(0.2, -0.1, 0.5)) as srv, ReplayClient(srv.address) as c:
        rep, _ = c.request(pkt)
    assert rep is not None and rep.status == "ok" and rep.n_beacons == 4
    assert _pos_err(rep, truth) < 0.01  # simtwo noise at ~1 m: mm-level
    assert abs(math.remainder(rep.theta - truth[2], 2 * math.pi)) < 0.01
    # the other mounting (ray 0 backwards) puts the robot at its half-turned twin: the default matters
    with _Serve(max_packets=1, lidar=simtwo_lidar(laser_mount=(0, 0, 0)), initial_pose=(0.2, -0.1, 0.5)) as srv, \
            ReplayClient(srv.address) as c:
        rep2, _ = c.request(pkt)
    assert rep2 is not None and (rep2.status == "no_fix" or _pos_err(rep2, truth) > 0.5)


def test_bridge_localizes_a_moving_robot_logs_truth_and_counts_bad_packets(tmp_path):
    sweeps, truth = simulated_sweeps(30, seed=1)
    fmt = packet_format("lines", fields=("header", "ranges", "truth"))
    good = [fmt.encode(s) for s in sweeps]
    bad = [b"", b"\xff\xfe garbage", good[0][:100], good[1] + b"\n1 2 3", good[2].replace(b"0.", b"#.", 1)]
    out = tmp_path / "POSES.csv"
    replies = []
    with _Serve(fmt=fmt, out=out, max_packets=len(good) + len(bad) * 3, initial_pose=tuple(truth[0, 1:4])) as srv, \
            ReplayClient(srv.address, timeout=2.0) as c:
        for k, p in enumerate(good):
            if k % 10 == 0:
                for b in bad:
                    c.send(b)
            replies.append(c.request(p)[0])
    res = srv.result
    assert all(r is not None for r in replies)  # every good packet answered
    assert res.counters["rejected"] == len(bad) * 3 and res.counters["packets"] == len(good) + len(bad) * 3
    assert res.counters["callback_errors"] == 0
    ok = [(r, s.truth) for r, s in zip(replies, sweeps) if r.status == "ok"]
    assert len(ok) >= 24  # single scans of a moving robot: skewed sweeps are sometimes left unresolved
    # the pose is the sweep's (the robot drives ~5 cm during one 0.2 s sweep; truth is its start)
    assert max(_pos_err(r, t) for r, t in ok) < 0.1
    assert np.median([_pos_err(r, t) for r, t in ok]) < 0.05
    rows = read_poses(out)
    assert len(rows["stamp"]) == len(good) == res.rows
    np.testing.assert_allclose(rows["x_true"], truth[:, 1], atol=1e-6)
    np.testing.assert_allclose(rows["theta_true"], truth[:, 3], atol=1e-6)
    fixed = rows["status"] == "ok"
    np.testing.assert_allclose(rows["x"][fixed], [r.x for r in replies if r.status == "ok"], atol=1e-6)
    # evaluate reads the log: truth from the packets' own columns
    from beaconloc.jobs.evaluate import evaluate

    write_truth(tmp_path / "TRUTH.csv", np.column_stack([rows["stamp"], rows["x_true"], rows["y_true"],
                                                         rows["theta_true"]]))
    ev = evaluate(out, tmp_path / "TRUTH.csv")
    assert ev.to_dict()  # parsed and matched


def test_bridge_stops_on_idle_timeout_and_writes_header_only(tmp_path):
    out = tmp_path / "p.csv"
    res = run_simtwo(listen=("127.0.0.1", 0), timeout=0.2, out=out, status=False)
    assert res.counters["packets"] == 0 and res.rows == 0
    assert out.read_text().startswith("stamp,x,y,theta")


def test_tracker_hook_replaces_the_fix():
    calls = []

    def tracker(scan, fix, odometry):
        calls.append(odometry)
        return fix

    sweeps, truth = simulated_sweeps(3, seed=2, with_encoders=True)
    fmt = packet_format("lines", fields=("header", "ranges", "encoders", "truth"))
    with _Serve(fmt=fmt, max_packets=3, tracker=tracker, initial_pose=tuple(truth[0, 1:4])) as srv, \
            ReplayClient(srv.address) as c:
        reps = [c.request(fmt.encode(s))[0] for s in sweeps]
    assert len(calls) == 3 and all(e is not None and e.shape == (4,) for e in calls)
    assert all(r.status == "ok" for r in reps)


def test_failing_tracker_still_logs_a_row_and_answers_no_fix(tmp_path):
    def tracker(scan, fix, odometry):
        raise RuntimeError("boom")

    sweeps, _ = simulated_sweeps(2, seed=2)
    out = tmp_path / "p.csv"
    with _Serve(max_packets=2, tracker=tracker, out=out) as srv, ReplayClient(srv.address) as c:
        reps = [c.request(packet_format("thesis").encode(s))[0] for s in sweeps]
    assert [r.status for r in reps] == ["no_fix", "no_fix"]
    assert srv.result.counters["callback_errors"] == 2
    assert list(read_poses(out)["status"]) == ["no_fix", "no_fix"]


def test_parse_host_port():
    assert parse_host_port("0.0.0.0:9000", "--listen") == ("0.0.0.0", 9000)
    assert parse_host_port(":9810", "--listen") == ("127.0.0.1", 9810)
    assert parse_host_port("9808", "--reply") == ("127.0.0.1", 9808)
    for bad in ("host:", "host:99999", "x:y", ""):
        with pytest.raises(ValueError, match="HOST:PORT"):
            parse_host_port(bad, "--listen")


def test_simtwo_lidar_overrides():
    m = simtwo_lidar(n_rays=181)
    assert m.n_rays == 181 and abs(m.angle_increment - 2 * math.pi / 180) < 1e-15
    m = simtwo_lidar("simtwo", (0.15, 0, 0), n_rays=100, angle_min=-1.0, angle_increment=0.02)
    assert (m.angle_min, m.angle_increment, m.T_base_laser) == (-1.0, 0.02, (0.15, 0.0, 0.0))
    with pytest.raises(ValueError):
        simtwo_lidar(n_rays=1)
    with pytest.raises(ValueError):
        simtwo_lidar(angle_increment=0.0)


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_simtwo_command_line(tmp_path):
    port = _free_port()
    out = tmp_path / "POSES.csv"
    proc = subprocess.Popen([sys.executable, "-m", "beaconloc.jobs.cli", "simtwo", "--listen", f"127.0.0.1:{port}",
                             "--out", str(out), "--max-packets", "3", "--timeout", "20", "--no-status",
                             "--initial-pose", "0,0,0.9"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        sweeps, _ = simulated_sweeps(2, seed=0)
        fmt = packet_format("thesis")
        with ReplayClient(("127.0.0.1", port), timeout=0.5) as c:
            rep = None
            for _ in range(60):  # until the command listens
                rep, _ = c.request(fmt.encode(sweeps[0]))
                if rep is not None:
                    break
            assert rep is not None and rep.status == "ok"
            c.send(b"lidar\r\nnot,numbers")
            rep2, _ = c.request(fmt.encode(sweeps[1]))
            assert rep2 is not None
        stdout, stderr = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    assert "1 rejected" in stdout
    assert len(read_poses(out)["stamp"]) == 2


def test_simtwo_command_rejects_bad_options():
    r = subprocess.run([sys.executable, "-m", "beaconloc.jobs.cli", "simtwo", "--listen", "nowhere", "--timeout", "1"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "HOST:PORT" in r.stderr
    r = subprocess.run([sys.executable, "-m", "beaconloc.jobs.cli", "simtwo", "--laser-mount", "1,2", "--timeout", "1"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "--laser-mount" in r.stderr


def test_pose_log_keeps_stamps_monotonic(tmp_path):
    from beaconloc.pipeline.localizer import Fix

    log = PoseLog(tmp_path / "p.csv")
    f = Fix(10.0, np.array([0.1, 0.2, 0.3]), np.eye(3) * 1e-4, "ok", 3, 1, 3, "prior")
    log.write(f)
    log.write(Fix(9.5, np.full(3, np.nan), np.full((3, 3), np.nan), "no_fix", 0, 0, 0, "none"))
    log.close()
    rows = read_poses(tmp_path / "p.csv")
    assert list(rows["stamp"]) == [10.0, 10.0] and list(rows["status"]) == ["ok", "no_fix"]


# ------------------------------------------------------------------------------------------ x4

ASYM5 = "robot-at-factory-lite-asym5"
X4_TRUTH = (0.3, -0.2, 0.8)


def _x4_stream(corrupt: bool):
    from beaconloc.live.x4 import synth_world_stream

    world = World.from_map(ASYM5)
    _, packets = synth_world_stream(world, X4_TRUTH, 4, noise_mm=2.0, seed=1)
    packets = packets[:-1]  # the emulator repeats the stream: its first zero packet closes the last turn
    n_bad = 0
    out = []
    for i, p in enumerate(packets):
        if corrupt and i % 23 == 7:
            q = bytearray(p)
            q[-1] ^= 0x5A  # a sample word changed: the checksum fails
            out.append(bytes(q))
            n_bad += 1
        else:
            out.append(p)
        if corrupt and i % 31 == 3:
            out.append(b"\x00\x13\x37 noise \xaa")  # junk between packets
    return b"".join(out), n_bad


def test_x4_live_on_a_pty_writes_poses_and_a_replayable_recording(tmp_path):
    from beaconloc.live.x4 import X4Emulator

    stream, n_bad = _x4_stream(corrupt=True)
    assert n_bad > 0
    master, slave = os.openpty()
    emu = X4Emulator(master, stream, power_on_info=True).start()
    try:
        res = run_x4(os.ttyname(slave), ASYM5, tmp_path / "POSES.csv", tmp_path / "rec.mcap", max_scans=8,
                     status=False, keep_fixes=True)
    finally:
        emu.stop()
        os.close(master)
        os.close(slave)
    assert res.scans == 8
    assert res.parser["bad_checksum"] >= 1 and res.parser["garbage_bytes"] > 0  # bad bytes counted
    rows = read_poses(tmp_path / "POSES.csv")
    assert len(rows["stamp"]) == 8
    ok = rows["status"] == "ok"
    assert ok.sum() >= 6  # a revolution with a dropped packet may lose a beacon
    err = np.hypot(rows["x"][ok] - X4_TRUTH[0], rows["y"][ok] - X4_TRUTH[1])
    assert err.max() < 0.01
    assert np.abs(np.remainder(rows["theta"][ok] - X4_TRUTH[2] + np.pi, 2 * np.pi) - np.pi).max() < 0.02
    # the recording replays through `localize` to the same poses
    assert (tmp_path / "rec.mcap").is_file()
    job = LocalizeJob(source=tmp_path / "rec.mcap", map_name=ASYM5, out=tmp_path / "replay.csv", progress=False,
                      lidar="ydlidar-x4")
    run_localize(job)
    rep = read_poses(tmp_path / "replay.csv")
    assert len(rep["stamp"]) == 8
    np.testing.assert_allclose(rep["stamp"], rows["stamp"], atol=1e-6)
    both = ok & (rep["status"] == "ok")
    np.testing.assert_allclose(rep["x"][both], rows["x"][both], atol=1e-3)


def test_x4_command_line_on_a_pty(tmp_path):
    from beaconloc.live.x4 import X4Emulator

    stream, _ = _x4_stream(corrupt=False)
    master, slave = os.openpty()
    emu = X4Emulator(master, stream, power_on_info=False).start()
    try:
        r = subprocess.run([sys.executable, "-m", "beaconloc.jobs.cli", "x4", "--port", os.ttyname(slave), "--map", ASYM5,
                            "--out", str(tmp_path / "p.csv"), "--max-scans", "3", "--no-status"],
                           capture_output=True, text=True, timeout=60)
    finally:
        emu.stop()
        os.close(master)
        os.close(slave)
    assert r.returncode == 0, r.stderr
    assert "3 scans: ok 3" in r.stdout and "bad packets 0" in r.stdout
    assert len(read_poses(tmp_path / "p.csv")["stamp"]) == 3


def test_x4_missing_device_is_a_clear_error(tmp_path):
    r = subprocess.run([sys.executable, "-m", "beaconloc.jobs.cli", "x4", "--port", str(tmp_path / "ttyNOPE"),
                        "--max-scans", "1"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "ttyNOPE" in r.stderr
    with pytest.raises(ValueError, match="max-scans"):
        run_x4("loop://", max_scans=0)


def test_live_localizer_uses_the_previous_fix_as_prior():
    from beaconloc.model.maps import load_map
    from beaconloc.pipeline.localizer import Localizer

    world = World.from_map("robot-at-factory-lite")
    lid = thesis_lidar()
    loc = LiveLocalizer(Localizer(load_map("robot-at-factory-lite"), lid), initial_pose=(0.3, 0.1, 0.2))
    for k, pose in enumerate([(0.3, 0.1, 0.2), (0.32, 0.1, 0.25), (0.34, 0.11, 0.3)]):
        scan, _ = simulate_scan(world, lid, np.array(pose), t0=float(k), rng=k)
        fix = loc.step(scan)
        assert fix.status == "ok" and np.hypot(*(fix.pose[:2] - pose[:2])) < 0.01
        np.testing.assert_allclose(loc.prior, fix.pose)
    # with no prior the rectangle is ambiguous
    loc2 = LiveLocalizer(Localizer(load_map("robot-at-factory-lite"), lid))
    scan, _ = simulate_scan(world, lid, np.array((0.3, 0.1, 0.2)), rng=0)
    assert loc2.step(scan).status == "ambiguous" and loc2.prior is None
    with pytest.raises(ValueError):
        LiveLocalizer(Localizer(load_map("robot-at-factory-lite"), lid), initial_pose=(0, math.nan, 0))
    assert PoseReply.parse(b"1 2 3 ok 4").n_beacons == 4


def test_a_fix_with_an_invalid_covariance_becomes_no_fix():
    from beaconloc.model.maps import load_map
    from beaconloc.pipeline.localizer import Fix, Localizer

    def poison(scan, fix, odometry):
        cov = fix.cov.copy()
        cov[0, 0] = -5e7  # what a degenerate refinement can return
        return Fix(fix.stamp, fix.pose, cov, "ok", fix.n_beacons, 1, fix.n_detections, fix.source)

    world = World.from_map("robot-at-factory-lite")
    lid = thesis_lidar()
    loc = LiveLocalizer(Localizer(load_map("robot-at-factory-lite"), lid), (0.3, 0.1, 0.2), tracker=poison)
    scan, _ = simulate_scan(world, lid, np.array((0.3, 0.1, 0.2)), rng=0)
    fix = loc.step(scan)
    assert fix.status == "no_fix" and np.isnan(fix.pose).all() and loc.bad_covariance == 1
    np.testing.assert_allclose(loc.prior, (0.3, 0.1, 0.2))  # the prior is not replaced by it


def test_simtwo_command_stops_cleanly_on_ctrl_c(tmp_path):
    import signal

    port = _free_port()
    out = tmp_path / "POSES.csv"
    proc = subprocess.Popen([sys.executable, "-m", "beaconloc.jobs.cli", "simtwo", "--listen", f"127.0.0.1:{port}",
                             "--out", str(out), "--no-status"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        sweeps, _ = simulated_sweeps(1, seed=0)
        with ReplayClient(("127.0.0.1", port), timeout=0.5) as c:
            rep = None
            for _ in range(60):
                rep, _ = c.request(packet_format("thesis").encode(sweeps[0]))
                if rep is not None:
                    break
        assert rep is not None
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr
    n_packets = int(stdout.split(" packets")[0])
    assert n_packets >= 1 and len(read_poses(out)["stamp"]) == n_packets


def test_bridge_fuses_the_wheel_encoders_with_the_ekf(tmp_path):
    """Packets with encoder counts: the EKF (deskew + odometry) beats the single-scan bridge."""
    sweeps, truth = simulated_sweeps(60, seed=2, with_encoders=True)
    fmt = packet_format("lines", fields=("header", "ranges", "encoders", "truth"))
    good = [fmt.encode(s) for s in sweeps]
    errs = {}
    for mode in ("prior", "auto"):
        out = tmp_path / f"POSES_{mode}.csv"
        replies = []
        with _Serve(fmt=fmt, out=out, max_packets=len(good), initial_pose=tuple(truth[0, 1:4]), tracker_mode=mode,
                    clock="sweeps") as srv, ReplayClient(srv.address, timeout=3.0) as c:
            for p in good:
                replies.append(c.request(p)[0])
        assert all(r is not None for r in replies)
        ok = [(r, s.truth) for r, s in zip(replies, sweeps) if r.status == "ok"]
        errs[mode] = np.array([_pos_err(r, t) for r, t in ok])
        rows = read_poses(out)
        assert len(rows["stamp"]) == len(good)
        np.testing.assert_allclose(np.diff(rows["stamp"]), 0.2, atol=1e-9)  # the sweep clock
    assert len(errs["auto"]) >= 58
    # after the first sweep (no odometry increment yet to deskew it): millimetres
    assert errs["auto"][1:].max() < 0.01 and np.median(errs["auto"]) < 0.005
    assert np.median(errs["auto"]) < 0.5 * np.median(errs["prior"])


def test_encoder_odometry_integrates_and_unwraps():
    from beaconloc.live.run import EncoderOdometry
    from beaconloc.pipeline.ekf import DiffDrive

    robot = DiffDrive()
    enc = EncoderOdometry(robot, counter_bits=16)
    assert np.allclose(enc.update([65000, 65000]), 0.0)
    # both wheels 1000 ticks forward across the 16-bit wrap: straight ahead by 1000 ticks of arc
    p = enc.update([(65000 + 1000) % 65536, (65000 + 1000) % 65536])
    assert np.allclose(p, [1000 * robot.tick_left, 0.0, 0.0])
    assert enc.update([float("nan"), 3]) is None and enc.update([1]) is None


def test_ekf_without_encoders_keeps_the_track():
    """The thesis packets carry no encoders: the EKF runs on its tracked velocity, which also deskews
    the sweeps. That velocity comes from differences of poses of skewed sweeps; unsmoothed, the loop
    (velocity -> deskew -> pose -> velocity) oscillated until the track was lost (about sweep 98 of this
    drive) and fell to the rectangle's twins. Smoothed, every sweep stays a single hypothesis."""
    from beaconloc.live.run import LiveTracker
    from beaconloc.model.maps import load_map
    from beaconloc.pipeline.localizer import Localizer

    sweeps, truth = simulated_sweeps(150, seed=0)
    model, m = simtwo_lidar(), load_map("robot-at-factory-lite")
    tracker = LiveTracker(m, model, None, truth[0, 1:4], None)
    live = LiveLocalizer(Localizer(m, model, None), truth[0, 1:4], tracker)
    fixes = [live.step(s.to_scan(model, k * model.scan_period), None) for k, s in enumerate(sweeps)]
    assert [f.status for f in fixes] == ["ok"] * len(fixes)
    err = np.array([math.hypot(f.pose[0] - t[1], f.pose[1] - t[2]) for f, t in zip(fixes, truth)])
    assert np.median(err) < 0.01 and err[10:].max() < 0.05
    v, _ = tracker.tracker._velocity
    assert abs(v - 0.25) < 0.05   # the figure eight is driven at 0.25 m/s


def test_bridge_encoder_geometry_and_channels(tmp_path):
    """Another robot's encoders: counts at twice the resolution, sent as channels 2 and 3 of the encoder
    line. Declared (ticks_per_rev 7680, channels 2,3) the EKF matches the thesis robot's run on the
    original counts; declared wrong (the defaults) the odometry is twice too long and the fixes worse."""
    from beaconloc.live.run import EncoderOdometry
    from beaconloc.pipeline.ekf import DiffDrive

    sweeps, truth = simulated_sweeps(40, seed=2, with_encoders=True)
    moved = [Sweep(s.ranges, np.array([7.0, -3.0, 2 * s.encoders[0], 2 * s.encoders[1]]), s.truth) for s in sweeps]
    fmt = packet_format("lines", fields=("header", "ranges", "encoders", "truth"))

    def run(packets, encoders):
        replies = []
        with _Serve(fmt=fmt, max_packets=len(packets), initial_pose=tuple(truth[0, 1:4]), tracker_mode="auto",
                    clock="sweeps", encoders=encoders) as srv, ReplayClient(srv.address, timeout=3.0) as c:
            for s in packets:
                replies.append(c.request(fmt.encode(s))[0])
        return np.array([_pos_err(r, s.truth) if r.status == "ok" else np.inf for r, s in zip(replies, packets)])

    base = run(sweeps, None)
    declared = run(moved, EncoderOdometry(DiffDrive(ticks_per_rev=7680), left=2, right=3))
    np.testing.assert_allclose(declared, base, atol=1e-9)
    wrong = run(moved, EncoderOdometry(DiffDrive(), left=2, right=3))
    assert np.median(wrong) > 2 * np.median(base)


def test_simtwo_command_rejects_bad_encoder_options():
    for args, what in ((["--encoder-channels", "1,1"], "--encoder-channels"), (["--encoder-channels", "a"], "--encoder-channels"),
                       (["--wheel-base", "0"], "--wheel-base"), (["--ticks-per-rev", "0"], "--ticks-per-rev"),
                       (["--counter-bits", "0"], "--counter-bits")):
        r = subprocess.run([sys.executable, "-m", "beaconloc.jobs.cli", "simtwo", "--timeout", "1", *args],
                           capture_output=True, text=True, timeout=30)
        assert r.returncode == 2 and what in r.stderr, (args, r.stderr)
