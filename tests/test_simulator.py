"""Simulator and scenarios: world building, sensor model, skewed scans, SimRun contents, determinism."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beaconloc.model.maps import Box, Cylinder, load_map, map_from_dict
from beaconloc.model.sensors import RangeNoise, lidar_preset
from beaconloc.sim.robot import DiffDriveRobot
from beaconloc.sim.scenarios import (
    ODOM_COLUMNS,
    PathFollow,
    figure_eight,
    path_from_csv,
    random_waypoints,
    run,
    static_poses,
)
from beaconloc.sim.simulator import (
    CLUTTER_TAG,
    NO_HIT_TAG,
    WALL_TAG,
    World,
    compose,
    reference_cast_rays,
    simulate_scan,
)

RAF = load_map("robot-at-factory-lite")


def quiet(name="simtwo", **kw):
    return lidar_preset(name).with_(noise=RangeNoise(), **kw)


def test_world_from_map_tags():
    w = World.from_map(RAF)
    assert w.circles.shape == (4, 4) and w.segments.shape == (0, 5)
    assert list(w.circles[:, 3]) == [0, 1, 2, 3] and list(w.beacon_ids) == ["1", "2", "3", "4"]
    w = World.from_map("robot-at-factory-lite", include_walls=True,
                       clutter=[Cylinder(0.2, 0.1, 0.05), Box(-0.3, 0.2, 0.2, 0.1, 0.3)])
    assert w.circles.shape == (5, 4) and w.circles[4, 3] == CLUTTER_TAG
    assert w.segments.shape == (8, 5)
    assert (w.segments[:4, 4] == WALL_TAG).all() and (w.segments[4:, 4] == CLUTTER_TAG).all()
    with pytest.raises(TypeError, match=r"clutter\[0\]"):
        World.from_map(RAF, clutter=["a tree"])


def test_static_scan_sees_beacons_at_their_distances():
    lidar = quiet()
    scan, tags = simulate_scan(World.from_map(RAF), lidar, (0.0, 0.0, 0.0), t0=3.0, rng=np.random.default_rng(0))
    assert scan.stamp == 3.0 and scan.n_rays == 360 and scan.angle_min == -math.pi
    seen = sorted(set(tags[tags >= 0].tolist()))
    assert seen == [0, 1, 2, 3]
    d = math.hypot(0.9, 0.65)
    for b in range(4):
        r = scan.ranges[tags == b]
        assert d - 0.05 <= r.min() < d - 0.05 + 2e-3 and r.max() <= d  # near side of the cylinder
    assert (scan.ranges[tags == NO_HIT_TAG] == -1.0).all()  # SimTwo's no-return
    # Bearing of beacon 1 (0.9, 0.65): the rays that hit it straddle atan2(0.65, 0.9).
    ang = scan.angles()[tags == 0]
    assert ang.min() < math.atan2(0.65, 0.9) < ang.max()


def test_simtwo_beacon_straight_ahead_on_rays_179_180():
    w = World.from_map(map_from_dict({"beacons": [{"id": 1, "x": 1.0, "y": 0.0, "radius": 0.05}]}))
    scan, tags = simulate_scan(w, quiet(), (0.0, 0.0, 0.0), rng=np.random.default_rng(0))
    hit = np.flatnonzero(tags == 0)
    assert {179, 180} <= set(hit) and hit.min() + hit.max() == 359  # symmetric about 179.5
    assert scan.ranges[179] == scan.ranges[180] == scan.ranges[hit].min()
    scan, tags = simulate_scan(w, quiet(), (0.0, 0.0, math.pi), rng=np.random.default_rng(0))
    assert tags[0] == 0 and tags[359] == 0  # behind: the two end rays


def test_range_limits_and_blocked_rays_are_no_returns():
    w = World.from_map(RAF)
    scan, tags = simulate_scan(w, quiet(range_max=1.0), (0, 0, 0), rng=np.random.default_rng(0))
    assert (tags == NO_HIT_TAG).all() and (scan.ranges == -1.0).all()  # beacons at 1.06 m: beyond range
    scan, tags = simulate_scan(w, quiet(range_min=1.2), (0, 0, 0), rng=np.random.default_rng(0))
    assert (tags == NO_HIT_TAG).all()
    scan, tags = simulate_scan(w, quiet(), (0.9, 0.65, 0.0), rng=np.random.default_rng(0))  # inside B1
    assert (tags == NO_HIT_TAG).all() and (scan.ranges == -1.0).all()
    ros = quiet().with_(no_return=math.inf)
    scan, _ = simulate_scan(w, ros, (0, 0, 0), rng=np.random.default_rng(0))
    assert np.isinf(scan.ranges).sum() > 300 and np.isnan(scan.normalized_ranges()).sum() > 300


@pytest.mark.parametrize("noise", [RangeNoise(constant=0.01), RangeNoise.simtwo()])
def test_range_noise_matches_sigma(noise):
    lidar = lidar_preset("simtwo").with_(noise=noise)
    w = World.from_map(RAF)
    P = np.tile([0.3, -0.1, 0.2], (300, 1))
    r_true, tags = w.cast_scans(P[:1], lidar)
    res = run(w, lidar, scenario=static_poses(P), seed=3)
    meas = np.array([s.ranges for s in res.scans])
    hit = tags[0] >= 0
    assert hit.sum() >= 8
    err = meas[:, hit] - r_true[0, hit]
    sig = noise.sigma(r_true[0, hit])
    np.testing.assert_allclose(err.std(axis=0) / sig, 1.0, atol=0.2)  # 300 samples: std within ~8%
    assert abs(err.mean() / sig.mean()) < 0.1 * math.sqrt(hit.sum())


def test_intensities_bright_beacons():
    lidar = lidar_preset("hokuyo-270")
    w = World.from_map(RAF, clutter=[Box(0.2, 0.0, 0.1, 0.3)])
    scan, tags = simulate_scan(w, lidar, (-0.5, 0.0, 0.0), rng=np.random.default_rng(1))
    assert scan.intensities.shape == scan.ranges.shape
    beacon, other = tags >= 0, (tags < 0) & (tags != NO_HIT_TAG)
    assert beacon.any() and other.any()
    assert abs(scan.intensities[beacon].mean() - 9000) < 300
    assert abs(scan.intensities[other].mean() - 800) < 50
    assert (scan.intensities[tags == NO_HIT_TAG] == 0).all()


def test_walls_occlude_outside_beacons():
    scan, tags = simulate_scan(World.from_map(RAF, include_walls=True), quiet(), (0, 0, 0),
                               rng=np.random.default_rng(0))
    assert (tags == WALL_TAG).all()  # beacons sit outside the field border walls


def test_moving_scan_is_skewed_per_ray():
    """Rays are cast from the pose at each ray's own time: a robot spinning at 2 rad/s sees a beacon
    on other rays than a static one, exactly where the per-ray reference caster says."""
    w = World.from_map(RAF)
    lidar = quiet().with_(T_base_laser=(0.1, 0.0, 0.0))

    def pose_at(t):
        t = np.asarray(t, float)
        return np.c_[0.1 * t, np.zeros_like(t), 2.0 * t]

    scan, tags = simulate_scan(w, lidar, pose_at, t0=0.0, rng=np.random.default_rng(0))
    laser = compose(pose_at(lidar.ray_times()), np.array(lidar.T_base_laser))
    r_ref, t_ref = reference_cast_rays(w.circles, w.segments, laser, lidar.angles(), lidar.range_max)
    assert np.array_equal(tags, t_ref)
    np.testing.assert_allclose(scan.ranges[tags >= 0], r_ref[t_ref >= 0], atol=1e-9)
    _, tags_static = simulate_scan(w, lidar, (0.0, 0.0, 0.0), rng=np.random.default_rng(0))
    assert not np.array_equal(tags, tags_static)


def test_scenario_builders_stay_in_the_field():
    f = RAF.field
    fe = figure_eight(f, margin=0.15)
    assert fe.closed and f.contains(*fe.path.T).all()
    assert (f.distance_to_border(*fe.path.T) >= 0.15 - 1e-9).all()
    np.testing.assert_allclose(fe.start_pose()[:2], (0.0, 0.0), atol=1e-12)
    rw = random_waypoints(f, n=15, margin=0.1, seed=4)
    assert len(rw.path) == 15 and (f.distance_to_border(*rw.path.T) >= 0.1).all()
    assert np.array_equal(rw.path, random_waypoints(f, n=15, margin=0.1, seed=4).path)
    with pytest.raises(ValueError, match="no room"):
        figure_eight(f, margin=0.7)


def test_path_from_csv(tmp_path):
    p = tmp_path / "path.csv"
    p.write_text("x,y,note\n0,0,a\n0.5,0.1,b\n0.6,0.4,c\n")
    pf = path_from_csv(p)
    np.testing.assert_allclose(pf.path, [[0, 0], [0.5, 0.1], [0.6, 0.4]])
    p.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="columns x and y"):
        path_from_csv(p)
    p.write_text("x,y\n0,0\n1,nope\n")
    with pytest.raises(ValueError, match=r"path.csv:3"):
        path_from_csv(p)
    with pytest.raises(ValueError, match="no such path file"):
        path_from_csv(tmp_path / "missing.csv")


@settings(max_examples=40, deadline=None)
@given(text=st.text(alphabet="xy,.-0123456789e\nnaif ", max_size=60))
def test_path_from_csv_arbitrary_text_parses_or_raises_valueerror(tmp_path_factory, text):
    p = tmp_path_factory.mktemp("csv") / "p.csv"
    p.write_text(text)
    try:
        pf = path_from_csv(p)
    except ValueError:
        return
    assert pf.path.shape[1] == 2 and np.isfinite(pf.path).all()


def test_run_produces_documented_columns_and_skewed_scans():
    lidar = lidar_preset("simtwo").with_(scan_period=0.1)
    robot = DiffDriveRobot().with_errors(k_left=1e-5, k_right=1e-5, wheel_base_scale=1.01)
    res = run(World.from_map(RAF), lidar, robot, figure_eight(RAF.field), seconds=5.0, seed=11, odom_rate=50)
    assert len(res.scans) == 50 and res.truth.shape == (50, 4) and res.tags.shape == (50, 360)
    assert ODOM_COLUMNS == ("stamp", "ticks_left", "ticks_right", "x", "y", "theta", "v", "omega")
    assert res.odometry.shape == (251, 8)
    np.testing.assert_allclose(res.truth[:, 0], np.arange(50) * 0.1)
    np.testing.assert_allclose([s.stamp for s in res.scans], res.truth[:, 0])
    np.testing.assert_allclose(res.odometry[0, 3:6], res.truth[0, 1:4])  # odom frame = true start pose
    assert (np.diff(res.odometry[:, 1]) > 0).any() and np.array_equal(res.odometry[:, 1:3],
                                                                       np.round(res.odometry[:, 1:3]))
    assert RAF.field.contains(res.truth[:, 1], res.truth[:, 2]).all()
    # Scan k's ray i comes from the true pose at t_k + i * time_increment.
    k = 20
    times = res.truth[k, 0] + lidar.ray_times()
    laser = compose(res.trajectory.pose_at(times), np.array(lidar.T_base_laser))
    _, t_ref = reference_cast_rays(res.world.circles, res.world.segments, laser, lidar.angles(), lidar.range_max)
    hit = res.tags[k] >= 0
    assert hit.sum() > 10 and np.array_equal(res.tags[k][hit], t_ref[hit])
    # The last ray of a sweep is measured almost a scan period after the first.
    assert lidar.ray_times()[-1] == pytest.approx(0.1 * 359 / 360)


def test_run_is_deterministic_for_a_seed():
    lidar = lidar_preset("simtwo").with_(scan_period=0.1)
    robot = DiffDriveRobot().with_errors(k_left=1e-4, k_right=1e-4)
    w = World.from_map(RAF)
    a = run(w, lidar, robot, random_waypoints(RAF.field, n=5, seed=1), seconds=2.0, seed=7)
    b = run(w, lidar, robot, random_waypoints(RAF.field, n=5, seed=1), seconds=2.0, seed=7)
    c = run(w, lidar, robot, random_waypoints(RAF.field, n=5, seed=1), seconds=2.0, seed=8)
    assert all(np.array_equal(x.ranges, y.ranges) for x, y in zip(a.scans, b.scans))
    assert np.array_equal(a.odometry, b.odometry) and np.array_equal(a.truth, b.truth)
    assert not np.array_equal(a.odometry, c.odometry)
    assert not all(np.array_equal(x.ranges, y.ranges) for x, y in zip(a.scans, c.scans))


def test_static_scenario_and_open_path_end():
    lidar = quiet()
    w = World.from_map(RAF)
    res = run(w, lidar, scenario=static_poses([[0, 0, 0], [0.3, 0.2, 1.0]], scans_per_pose=2), seed=0)
    assert len(res.scans) == 4 and res.odometry.shape == (0, 8)
    np.testing.assert_allclose(res.truth[:, 1:], [[0, 0, 0], [0, 0, 0], [0.3, 0.2, 1.0], [0.3, 0.2, 1.0]])
    # An open path: the robot stops at its end.
    path = PathFollow(np.array([[0.0, 0.0], [0.3, 0.0]]), speed=0.2)
    res = run(w, lidar.with_(scan_period=0.1), scenario=path, seconds=4.0, seed=0)
    assert res.truth[-1, 1] == pytest.approx(0.3, abs=0.02) and abs(res.truth[-1, 2]) < 0.01
    assert res.odometry[-1, 6] == 0.0


def test_run_rejects_bad_arguments():
    w = World.from_map(RAF)
    with pytest.raises(ValueError, match="seconds"):
        run(w, quiet(), seconds=-1.0)
    with pytest.raises(ValueError, match="odom_rate"):
        run(w, quiet(), seconds=1.0, odom_rate=float("nan"))
    with pytest.raises(ValueError, match="path"):
        PathFollow(np.zeros((1, 2)))
    with pytest.raises(ValueError, match="finite"):
        static_poses([[0, np.nan, 0]])
    with pytest.raises(ValueError, match="pose_at"):
        simulate_scan(w, quiet(), (0.0, 0.0), rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"pose_at: expected poses of shape \(360, 3\)"):
        simulate_scan(w, quiet(), lambda t: np.zeros((len(t), 2)), rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="must be finite"):
        simulate_scan(w, quiet(), lambda t: np.full((len(t), 3), np.nan), rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"poses: expected shape \(n, 3\), got \(3, 2\)"):
        w.cast_scans(np.zeros((3, 2)), quiet())
    with pytest.raises(ValueError, match=r"angles: expected shape \(2,\)"):
        w.cast_rays(np.zeros((2, 3)), np.zeros(3), 6.0)
    with pytest.raises(ValueError, match=r"World.circles: expected shape \(n, 4\)"):
        World(np.zeros((2, 2)), np.zeros((0, 5)), [])
    with pytest.raises(ValueError, match="radii"):
        World(np.array([[0, 0, -1, 0]]), np.zeros((0, 5)), [0])
    with pytest.raises(ValueError, match="scan_period"):
        run(w, quiet(scan_period=0.0), seconds=1.0)


def test_sim_run_csv_writers_round_trip(tmp_path):
    lidar = lidar_preset("simtwo").with_(scan_period=0.1)
    res = run(World.from_map(RAF), lidar, DiffDriveRobot(), figure_eight(RAF.field), seconds=1.0, seed=2)
    truth = np.genfromtxt(res.write_truth_csv(tmp_path / "truth.csv"), delimiter=",", names=True)
    assert truth.dtype.names == ("stamp", "x", "y", "theta") and len(truth) == 10
    np.testing.assert_allclose(truth["x"], res.truth[:, 1], atol=1e-8)
    odo = np.genfromtxt(res.write_odometry_csv(tmp_path / "odom.csv"), delimiter=",", names=True)
    assert odo.dtype.names[:3] == ("stamp", "v", "omega") and len(odo) == len(res.odometry)
    np.testing.assert_array_equal(odo["ticks_left"], res.odometry[:, 1])
    np.testing.assert_allclose(odo["omega"], res.odometry[:, 7], atol=1e-8)
