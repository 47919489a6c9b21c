"""The ray caster through its bindings: hand-computed geometry, fast == general == numpy, shape checks."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beaconloc import _core
from beaconloc.sim.simulator import NO_HIT_TAG, compose, reference_cast_rays

NO_SEG = np.zeros((0, 5))
NO_CIRC = np.zeros((0, 4))


def ray(circles, segments, pose, angle, range_max=10.0):
    r, t = _core.cast_rays(np.asarray(circles, float).reshape(-1, 4), np.asarray(segments, float).reshape(-1, 5),
                           np.array([pose], float), np.array([angle], float), range_max)
    return r[0], int(t[0])


def test_ray_circle_hand_computed():
    assert ray([[5, 0, 1, 3]], NO_SEG, (0, 0, 0), 0.0) == (4.0, 3)
    r, t = ray([[3, 3, math.sqrt(2), 1]], NO_SEG, (0, 0, 0), math.pi / 4)
    assert r == pytest.approx(2 * math.sqrt(2), abs=1e-12) and t == 1
    # Laser at (1, 2) facing -y; ray at +90 deg in the laser frame points along +x.
    assert ray([[4, 2, 0.5, 0]], NO_SEG, (1, 2, -math.pi / 2), math.pi / 2)[0] == pytest.approx(2.5, abs=1e-12)
    assert ray([[-5, 0, 1, 0]], NO_SEG, (0, 0, 0), 0.0) == (math.inf, NO_HIT_TAG)


def test_grazing_ray_hits_at_tangent_point():
    assert ray([[2, 1, 1, 0]], NO_SEG, (0, 0, 0), 0.0) == (2.0, 0)
    assert ray([[2, 1.000001, 1, 0]], NO_SEG, (0, 0, 0), 0.0) == (math.inf, NO_HIT_TAG)


def test_sensor_inside_object_is_blocked():
    assert ray([[0.2, 0, 1, 5]], NO_SEG, (0, 0, 0), 2.0) == (0.0, 5)
    assert ray(NO_CIRC, [[-1, 0, 1, 0, -1]], (0, 0, 0), 1.0) == (0.0, -1)


def test_ray_segment_endpoints_parallel_collinear():
    assert ray(NO_CIRC, [[2, 0, 3, 1, -1]], (0, 0, 0), 0.0) == (2.0, -1)  # end point
    assert ray(NO_CIRC, [[3, -1, 3, 0, -1]], (0, 0, 0), 0.0) == (3.0, -1)  # other end point
    assert ray(NO_CIRC, [[1, 1, 3, 1, -1]], (0, 0, 0), 0.0)[0] == math.inf  # parallel
    assert ray(NO_CIRC, [[4, 0, 2, 0, -1]], (0, 0, 0), 0.0) == (2.0, -1)  # collinear: nearer end
    assert ray(NO_CIRC, [[-4, 0, -2, 0, -1]], (0, 0, 0), 0.0)[0] == math.inf  # collinear behind


def test_occlusion_nearest_wins_and_range_max():
    circ, seg = [[3, 0, 0.5, 7]], [[5, -1, 5, 1, -1], [2, -1, 2, 1, -2]]
    assert ray(circ, seg[:1], (0, 0, 0), 0.0) == (2.5, 7)
    assert ray(circ, seg, (0, 0, 0), 0.0) == (2.0, -2)
    assert ray(circ, seg, (0, 0, 0), 0.0, range_max=1.9) == (math.inf, NO_HIT_TAG)
    assert ray(circ, seg, (0, 0, 0), 0.0, range_max=math.inf) == (2.0, -2)


def test_simtwo_fan_geometry():
    """SimTwo: ray i at -180 + i * 360/359 deg: rays 0 and 359 both look backwards; a beacon straight
    ahead shows on rays 179 and 180 (at -0.5 and +0.5 of a step)."""
    circles = np.array([[2.0, 0.0, 0.05, 0], [-2.0, 0.0, 0.05, 1]])
    r, t = _core.cast_scans(circles, NO_SEG, np.zeros((1, 3)), -math.pi, 2 * math.pi / 359, 360, 6.0)
    assert t[0, 0] == 1 and t[0, 359] == 1 and r[0, 0] == pytest.approx(1.95, abs=1e-12)
    ahead = np.flatnonzero(t[0] == 0)
    assert set(ahead) == {179, 180}
    assert r[0, 179] == pytest.approx(r[0, 180]) and 1.95 < r[0, 179] < 1.96


def test_mounting_T_base_laser():
    """A laser mounted 0.15 m ahead, turned 90 deg left: its ray 0 deg looks along the robot's +y."""
    circles = np.array([[0.15, 1.0, 0.1, 0]])
    r, t = _core.cast_scans(circles, NO_SEG, np.zeros((1, 3)), 0.0, 0.01, 1, 6.0, (0.15, 0.0, math.pi / 2))
    assert t[0, 0] == 0 and r[0, 0] == pytest.approx(0.9, abs=1e-12)


def random_scene(rng, n_c=6, n_s=6):
    c = np.c_[rng.uniform(-3, 3, (n_c, 2)), rng.uniform(0.02, 0.5, n_c), np.arange(n_c)]
    s = np.c_[rng.uniform(-3, 3, (n_s, 4)), -1 - np.arange(n_s)]
    return c, s


FANS = [(-math.pi, 2 * math.pi / 359, 360),      # SimTwo
        (-0.75 * math.pi, math.radians(0.25), 1081),  # Hokuyo 270 deg
        (2.8, 0.01, 200),                        # partial fan across the +-pi seam
        (1.0, -2 * math.pi / 400, 400),          # clockwise full circle
        (-math.pi, 2 * math.pi / 100, 250)]      # more than one turn


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), fan=st.sampled_from(FANS))
def test_fast_equals_general_equals_numpy(seed, fan):
    rng = np.random.default_rng(seed)
    circles, segments = random_scene(rng)
    poses = np.c_[rng.uniform(-3, 3, (3, 2)), rng.uniform(-math.pi, math.pi, 3)]
    T_bl = (0.1, -0.05, 0.4)
    a0, inc, n = fan
    r_fast, t_fast = _core.cast_scans(circles, segments, poses, a0, inc, n, 4.0, T_bl)
    laser = compose(np.repeat(poses, n, axis=0), np.array(T_bl))
    angles = np.tile(a0 + inc * np.arange(n), len(poses))
    r_gen, t_gen = _core.cast_rays(circles, segments, laser, angles, 4.0)
    r_np, t_np = reference_cast_rays(circles, segments, laser, angles, 4.0)
    for r_other, t_other in ((r_gen, t_gen), (r_np, t_np)):
        r_other, t_other = r_other.reshape(len(poses), n), t_other.reshape(len(poses), n)
        assert np.array_equal(np.isinf(r_fast), np.isinf(r_other))
        fin = np.isfinite(r_fast)
        np.testing.assert_allclose(r_fast[fin], r_other[fin], atol=1e-9)
        assert (t_fast == t_other).mean() > 0.999  # exact ties may break either way


def test_shapes_and_values_are_checked():
    c, s, p = np.array([[3, 0, 0.5, 0]]), NO_SEG, np.zeros((2, 3))
    cases = [
        (lambda: _core.cast_scans(c[:, :3], s, p, 0, 0.1, 10, 6.0), "circles: expected shape"),
        (lambda: _core.cast_scans(c, np.zeros((1, 4)), p, 0, 0.1, 10, 6.0), "segments: expected shape"),
        (lambda: _core.cast_scans(c, s, np.zeros((2, 2)), 0, 0.1, 10, 6.0), "poses: expected shape"),
        (lambda: _core.cast_scans(c, s, np.array([[0, np.nan, 0]]), 0, 0.1, 10, 6.0), "must be finite"),
        (lambda: _core.cast_scans(c, s, p, 0, 0.0, 10, 6.0), "angle_increment"),
        (lambda: _core.cast_scans(c, s, p, 0, 0.1, -1, 6.0), "n_rays"),
        (lambda: _core.cast_scans(c, s, p, 0, 0.1, 10, 0.0), "range_max"),
        (lambda: _core.cast_scans(c, s, p, 0, 0.1, 10, np.nan), "range_max"),
        (lambda: _core.cast_scans(np.array([[0, 0, -1, 0]]), s, p, 0, 0.1, 10, 6.0), "radius"),
        (lambda: _core.cast_scans(np.array([[0, 0, 1, 0.5]]), s, p, 0, 0.1, 10, 6.0), "tag"),
        (lambda: _core.cast_scans(c, s, p, 0, 0.1, 10, 6.0, (0, np.inf, 0)), "T_base_laser"),
        (lambda: _core.cast_rays(c, s, p, np.zeros(3), 6.0), "angles: expected shape (2,)"),
        (lambda: _core.cast_rays(c, s, p, np.array([0, np.inf]), 6.0), "angles[1]"),
    ]
    for call, msg in cases:
        with pytest.raises(ValueError, match=msg.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
            call()


def test_empty_inputs():
    r, t = _core.cast_scans(NO_CIRC, NO_SEG, np.zeros((0, 3)), 0, 0.1, 10, 6.0)
    assert r.shape == (0, 10) and t.shape == (0, 10)
    r, t = _core.cast_scans(NO_CIRC, NO_SEG, np.zeros((2, 3)), 0, 0.1, 0, 6.0)
    assert r.shape == (2, 0)
    r, t = _core.cast_rays(NO_CIRC, NO_SEG, np.zeros((1, 3)), np.zeros(1), 6.0)
    assert r[0] == math.inf and t[0] == NO_HIT_TAG
    assert t.dtype == np.int32 and r.dtype == np.float64
