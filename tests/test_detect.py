"""Beacon detection on analytic synthetic scans (ray/circle and ray/segment intersections in numpy)."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from beaconloc.model.scan import Scan
from beaconloc.model.scan import normalize_ranges as np_normalize
from beaconloc.model.sensors import RangeNoise, lidar_preset
from beaconloc.pipeline.detect import (
    DetectorConfig,
    detect,
    detect_batch,
    normalize_ranges,
)

SIMTWO = lidar_preset("simtwo")
YDLIDAR = lidar_preset("ydlidar-x4")
HOKUYO = lidar_preset("hokuyo-270")


def ray_circles(angles, circles):
    """Near intersection range of each ray (from the origin) with circles [(x, y, R)], NaN if none."""
    u = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    best = np.full(angles.size, np.nan)
    for cx, cy, R in circles:
        p = u @ np.array([cx, cy])
        d = p * p - (cx * cx + cy * cy) + R * R
        with np.errstate(invalid="ignore"):
            t = p - np.sqrt(d)
        t[(d < 0) | (t <= 0)] = np.nan
        best = np.fmin(best, t)
    return best


def ray_segments(angles, segments, ranges=None):
    """Ranges with segments [(x1, y1, x2, y2)] added (nearest hit wins)."""
    best = np.full(angles.size, np.nan) if ranges is None else ranges.copy()
    ux, uy = np.cos(angles), np.sin(angles)
    for x1, y1, x2, y2 in segments:
        ex, ey = x2 - x1, y2 - y1
        den = -ux * ey + uy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-x1 * ey + y1 * ex) / den
            v = (ux * y1 - uy * x1) / den
        ok = (np.abs(den) > 1e-15) & (t > 0) & (v >= 0) & (v <= 1)
        best = np.fmin(best, np.where(ok, t, np.nan))
    return best


def polar(r, b):
    return r * math.cos(b), r * math.sin(b)


# The plain least-squares fit: exact on noise-free rays. (With bias_correction the centre moves by the
# fit's expected second-order bias, which noise-free rays do not have: test_bias_correction_*.)
EXACT = DetectorConfig(bias_correction=False)


@pytest.mark.parametrize("model, R, ranges", [
    (SIMTWO, 0.05, (0.2, 0.5, 1.0, 2.0)),
    (YDLIDAR, 0.05, (0.3, 1.0, 2.5)),
    (HOKUYO, 0.048, (0.5, 1.5, 3.5)),
])
def test_noise_free_centre(model, R, ranges):
    a = model.angles()
    cfg = DetectorConfig.for_lidar(model, R)
    cfg.bias_correction = False
    for r in ranges:
        for b in (-2.0, -0.4, 0.0, 0.31, 1.7):
            x, y = polar(r, b)
            z = ray_circles(a, [(x, y, R)])
            det = detect(z, a, config=cfg)
            assert len(det) == 1, (model.name, r, b)
            assert abs(det.x[0] - x) < 1e-4 and abs(det.y[0] - y) < 1e-4
            assert abs(det.range[0] - r) < 1e-4
            assert abs(math.remainder(det.bearing[0] - b, 2 * math.pi)) * r < 1e-4
            assert det.rms_residual[0] < 1e-3
            assert np.all(np.linalg.eigvalsh(det.cov[0]) > 0)


def test_non_uniform_angles_use_real_ray_directions():
    rng = np.random.default_rng(3)
    a = SIMTWO.angles() + rng.uniform(-0.004, 0.004, 360)  # a deskewed scan is not uniform
    x, y = polar(0.8, 0.5)
    det = detect(ray_circles(a, [(x, y, 0.05)]), a, config=EXACT)
    assert len(det) == 1
    assert math.hypot(det.x[0] - x, det.y[0] - y) < 1e-4
    # Assuming uniform angles instead moves the centre by millimetres.
    det_u = detect(ray_circles(a, [(x, y, 0.05)]), SIMTWO.angles(), config=EXACT)
    assert math.hypot(det_u.x[0] - x, det_u.y[0] - y) > 1e-3


def test_unbiased_and_covariance_matches_monte_carlo():
    a = SIMTWO.angles()
    r, b, R, sigma = 1.0, 0.3, 0.05, 0.005
    x, y = polar(r, b)
    z = ray_circles(a, [(x, y, R)])
    rng = np.random.default_rng(11)
    trials = 3000
    noisy = z + sigma * rng.standard_normal((trials, z.size))
    noisy[np.isnan(noisy)] = -1.0  # SimTwo's no return
    cfg = DetectorConfig(radius=R, noise=RangeNoise(constant=sigma))
    det = detect_batch(noisy, a, config=cfg, range_max=6.0)
    assert len(det) >= 0.99 * trials and np.unique(det.scan_index).size == len(det)
    ub = np.array([math.cos(b), math.sin(b)])
    vb = np.array([-math.sin(b), math.cos(b)])
    e = np.stack([det.x - x, det.y - y], axis=1)
    along, across = e @ ub, e @ vb
    # The seed's "mean range + R" on the same scans is biased by several mm.
    valid = noisy > 0
    seed_bias = np.mean(np.sum(np.where(valid, noisy, 0), 1) / valid.sum(1) + R - r)
    assert abs(seed_bias) > 0.004
    assert math.hypot(along.mean(), across.mean()) < 0.05 * abs(seed_bias)
    pred_along = math.sqrt(np.mean(det.cov[:, 0, 0]))
    pred_across = math.sqrt(np.mean(det.cov[:, 1, 1])) * r
    assert along.std() / pred_along == pytest.approx(1.0, abs=0.1)
    assert across.std() / pred_across == pytest.approx(1.0, abs=0.2)
    # Cartesian and polar covariances describe the same uncertainty.
    assert np.mean(det.cov_xy[:, 0, 0] + det.cov_xy[:, 1, 1]) == pytest.approx(
        np.mean(det.cov[:, 0, 0] + det.cov[:, 1, 1] * det.range ** 2), rel=1e-6)


def test_wrap_around_is_one_detection():
    a = SIMTWO.angles()
    x, y = polar(1.2, math.pi - 0.01)
    z = ray_circles(a, [(x, y, 0.05)])
    assert not np.isnan(z[0]) and not np.isnan(z[359])
    det = detect(z, a, config=EXACT)
    assert len(det) == 1
    assert det.first_ray[0] > det.last_ray[0]
    assert abs(math.remainder(det.bearing[0] - (math.pi - 0.01), 2 * math.pi)) < 1e-4
    assert abs(det.range[0] - 1.2) < 1e-4
    # Treating the fan as open splits it: neither part is a precise beacon any more.
    split = detect(z, a, full_circle=False)
    assert len(split) != 1 or math.hypot(split.x[0] - x, split.y[0] - y) > 1e-6 or split.occluded[0]


def test_clutter_rejected():
    a = SIMTWO.angles()
    beacon = polar(1.0, 0.2)
    z = ray_circles(a, [(*beacon, 0.05), (*polar(1.0, 1.8), 0.15), (*polar(0.6, -1.0), 0.15)])
    z = ray_segments(a, [(-1.5, -1.2, 1.5, -1.2),      # wall
                         (-1.0, 0.3, -1.0, 0.6),       # box face 0.3 m
                         (0.590, -0.380, 0.638, -0.292),  # box face 0.1 m (the beacon's diameter)
                         (-0.45, -0.45, -0.6, -0.45),  # box corner-on, two 0.15 m faces
                         (-0.45, -0.45, -0.45, -0.6)], z)
    z[[60, 62]] = [0.45, 0.9]  # stray points
    det = detect(z, a, config=EXACT)
    assert len(det) == 1
    assert math.hypot(det.x[0] - beacon[0], det.y[0] - beacon[1]) < 1e-4
    # A beacon of radius 0.15 is found when asked for.
    # (A wall's end, cut short by the near cylinder, can pass as an occluded big cylinder: flagged.)
    big = detect(z, a, config=DetectorConfig(radius=0.15))
    assert sorted(np.round(big.range[~big.occluded], 3)) == [0.6, 1.0]


def test_small_box_corner_on_is_a_known_limit():
    # A 0.1 m box seen corner-on looks like an R = 0.05 m cylinder to within ~1.5 sigma at 5 mm:
    # the detector keeps it (the association stage must reject it), but its residual is not ~0.
    a = SIMTWO.angles()
    z = ray_segments(a, [(-0.45, -0.45, -0.55, -0.45), (-0.45, -0.45, -0.45, -0.55)])
    det = detect(z, a)
    assert len(det) == 1 and 1.0 < det.rms_residual[0] < 3.0
    assert len(detect(z, a, config=DetectorConfig(noise=RangeNoise(constant=0.002)))) == 0


def test_occluded_beacon_still_fitted():
    a = SIMTWO.angles()
    x, y = polar(1.0, 0.0)
    z = ray_circles(a, [(x, y, 0.05)])
    # A thin post in front hides the beacon's left part.
    z = ray_segments(a, [(0.5, 0.0, 0.5, 0.03)], z)
    det = detect(z, a)
    assert len(det) == 1 and det.occluded[0]
    assert math.hypot(det.x[0] - x, det.y[0] - y) < 1e-4


def test_intensity_gate_hokuyo():
    a = HOKUYO.angles()
    z = ray_circles(a, [(*polar(2.0, 0.3), 0.048), (*polar(1.5, -0.8), 0.048)])
    inten = np.full(a.size, 800.0)
    taped = ~np.isnan(z) & (np.abs(a - 0.3) < 0.1)
    inten[taped] = 9000.0
    cfg = DetectorConfig.for_lidar(HOKUYO, 0.048, min_intensity=3000.0)
    det = detect(z, a, intensities=inten, config=cfg)
    assert len(det) == 1 and abs(det.bearing[0] - 0.3) < 1e-4
    assert det.mean_intensity[0] == pytest.approx(9000.0)
    assert len(detect(z, a, intensities=inten, config=DetectorConfig.for_lidar(HOKUYO, 0.048))) == 2
    with pytest.raises(ValueError, match="min_intensity"):
        detect(z, a, config=cfg)


def test_radius_zero_reflector():
    a = YDLIDAR.angles()
    z = ray_segments(a, [(2.0, -0.05, 2.0, 0.05)])
    det = detect(z, a, config=DetectorConfig(radius=0.0, noise=YDLIDAR.noise))
    assert len(det) == 1
    assert det.x[0] == pytest.approx(2.0, abs=1e-3) and abs(det.y[0]) < 0.02
    assert det.cov_xy[0, 1, 1] > det.cov_xy[0, 0, 0] > 0


def test_all_nan_and_empty():
    a = SIMTWO.angles()
    assert len(detect(np.full(360, np.nan), a)) == 0
    assert len(detect(np.full(360, -1.0), a)) == 0
    assert len(detect(np.zeros(0), np.zeros(0))) == 0
    assert len(detect_batch(np.full((3, 360), np.inf), a)) == 0


def test_no_return_encodings_normalised():
    a = SIMTWO.angles()
    x, y = polar(0.9, -2.2)
    clean = ray_circles(a, [(x, y, 0.05)])
    ref = detect(clean, a)
    assert len(ref) == 1
    holes = np.isnan(clean)
    for code in (-1.0, 0.0, np.inf, -np.inf, 65.533, -0.3):
        raw = np.where(holes, code, clean)
        det = detect(raw, a, range_max=6.0)
        assert len(det) == 1 and det.x[0] == ref.x[0] and det.y[0] == ref.y[0]
    raw = np.where(holes, 7.5, clean)  # beyond range_max
    assert len(detect(raw, a, range_max=6.0)) == 1
    vals = np.array([1.0, np.nan, np.inf, -np.inf, 0.0, -1.0, 7.0, 65.534, 0.01, 6.0])
    out = normalize_ranges(vals, 0.02, 6.0)
    np.testing.assert_array_equal(np.isnan(out), [0, 1, 1, 1, 1, 1, 1, 1, 1, 0])


def test_scan_input_uses_geometry_and_times():
    x, y = polar(1.0, 0.0)
    z = ray_circles(SIMTWO.angles(), [(x, y, 0.05)])
    scan = Scan.from_model(SIMTWO, 12.5, np.where(np.isnan(z), -1.0, z))
    cfg = DetectorConfig.for_lidar(SIMTWO, 0.05)
    cfg.bias_correction = False
    det = detect(scan, config=cfg)
    assert len(det) == 1 and abs(det.x[0] - x) < 1e-4
    # bearing 0 lies between rays 179 and 180: the time is one of theirs
    k = det.time_offset[0] / SIMTWO.time_increment
    assert min(abs(k - 179), abs(k - 180)) < 1e-9


def test_batch_matches_single_and_per_scan_times():
    a = SIMTWO.angles()
    scans = np.stack([ray_circles(a, [(*polar(0.5 + 0.3 * k, 0.4 * k - 1), 0.05)]) for k in range(4)])
    scans[2] = np.nan
    times = np.arange(4)[:, None] * 10.0 + SIMTWO.ray_times()[None, :]
    det = detect_batch(scans, a, times=times)
    assert list(det.scan_index) == [0, 1, 3]
    for k in (0, 1, 3):
        one = detect(scans[k], a, times=times[k])
        sub = det.for_scan(k)
        assert len(sub) == 1
        assert sub.x[0] == one.x[0] and sub.time_offset[0] == one.time_offset[0]
        assert 10.0 * k <= sub.time_offset[0] < 10.0 * k + 0.2


def test_bad_shapes_and_values():
    a = SIMTWO.angles()
    z = np.ones(360)
    with pytest.raises(ValueError, match="1-D"):
        detect(np.ones((2, 360)), a)
    with pytest.raises(ValueError, match="angles"):
        detect(z, a[:-1])
    with pytest.raises(ValueError, match="angles"):
        detect(z)
    with pytest.raises(ValueError, match="intensities"):
        detect(z, a, intensities=np.ones(10))
    with pytest.raises(ValueError, match="times"):
        detect(z, a, times=np.ones((360, 1)))
    with pytest.raises(ValueError, match="monotonic"):
        detect(z, a[::-1].copy() * np.r_[1.0, -np.ones(359)])
    bad = a.copy()
    bad[5] = np.nan
    with pytest.raises(ValueError, match="finite"):
        detect(z, bad)
    with pytest.raises(ValueError, match="radius"):
        detect(z, a, config=DetectorConfig(radius=-0.1))
    with pytest.raises(ValueError, match="min_sigma"):
        detect(z, a, config=DetectorConfig(min_sigma=0.0))
    with pytest.raises(ValueError, match="n_scans"):
        detect_batch(z, a)
    with pytest.raises(ValueError, match="intensities"):
        detect_batch(np.ones((2, 360)), a, intensities=np.ones((3, 360)))
    with pytest.raises(ValueError, match="times"):
        detect_batch(np.ones((2, 360)), a, times=np.ones(7))
    with pytest.raises(ValueError, match="radius"):
        DetectorConfig.for_lidar(SIMTWO, float("nan"))


def test_decreasing_angles_supported():
    a = SIMTWO.angles()[::-1].copy()  # a LaserScan with negative angle_increment
    x, y = polar(0.7, 1.0)
    det = detect(ray_circles(a, [(x, y, 0.05)]), a, config=EXACT)
    assert len(det) == 1 and math.hypot(det.x[0] - x, det.y[0] - y) < 1e-4


def test_for_lidar():
    s = DetectorConfig.for_lidar(SIMTWO, 0.05)
    h = DetectorConfig.for_lidar(HOKUYO, 0.048, max_range=3.5)
    assert s.min_points == 2 and s.max_gap == 1 and s.noise == SIMTWO.noise
    assert 3 <= h.min_points <= 5 and h.max_gap == 2


@settings(max_examples=150, deadline=None)
@given(arrays(np.float64, 360, elements=st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.floats(0.05, 3.0), st.just(-1.0))),
    st.floats(0.0, 0.3), st.booleans())
def test_random_ranges_never_crash(z, radius, full):
    a = SIMTWO.angles()
    det = detect(z, a, config=DetectorConfig(radius=radius, noise=SIMTWO.noise), full_circle=full,
                 range_max=6.0)
    for col in ("range", "bearing", "cov", "x", "y", "cov_xy", "rms_residual", "width", "time_offset",
                "quality"):
        assert np.all(np.isfinite(getattr(det, col))), col
    assert np.all(det.range > radius) and np.all(det.n_points >= 2)
    assert np.all((det.quality > 0) & (det.quality <= 1))
    batch = detect_batch(z[None, :], a, config=DetectorConfig(radius=radius, noise=SIMTWO.noise),
                         full_circle=full, range_max=6.0)
    np.testing.assert_array_equal(batch.x, det.x)


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, st.integers(0, 50), elements=st.floats(allow_nan=True, allow_infinity=True)),
       st.floats(0.0, 1.0), st.floats(0.5, 100.0))
def test_normalize_matches_numpy(r, lo, hi):
    np.testing.assert_array_equal(normalize_ranges(r, lo, hi), np_normalize(r, lo, hi))


@pytest.mark.parametrize("model, R, r, max_rmse", [(YDLIDAR, 0.05, 1.5, 0.003), (HOKUYO, 0.048, 3.5, 0.010),
                                                   (SIMTWO, 0.05, 0.5, 0.002)])
def test_noisy_sensors_found_and_accurate(model, R, r, max_rmse):
    a = model.angles()
    x, y = polar(r, 0.37)
    z = ray_circles(a, [(x, y, R)])
    rng = np.random.default_rng(5)
    noisy = z + model.noise.sigma(np.nan_to_num(z)) * rng.standard_normal((300, z.size))
    noisy[:, np.isnan(z)] = model.no_return
    det = detect_batch(noisy, a, config=DetectorConfig.for_lidar(model, R), range_min=model.range_min,
                       range_max=model.range_max)
    assert len(det) >= 0.98 * 300 and np.unique(det.scan_index).size == len(det)
    assert math.sqrt(np.mean((det.x - x) ** 2 + (det.y - y) ** 2)) < max_rmse


def test_columns_unpacked_into_the_right_fields():
    """The compiled side packs the columns into two buffers (bindings' detection_columns): every field
    must come back with its own values, shape and type (checked against each other and the scene)."""
    a = SIMTWO.angles()
    beacons = [(*polar(0.6, -1.0), 0.05), (*polar(1.1, 0.5), 0.05), (*polar(1.7, 2.0), 0.05)]
    z = ray_circles(a, beacons)
    det = detect(z, a, intensities=np.full(a.size, 7.0), times=SIMTWO.ray_times(), config=EXACT)
    k = len(det)
    assert k == 3
    for name in ("range", "bearing", "x", "y", "rms_residual", "width", "mean_intensity", "time_offset", "quality"):
        col = getattr(det, name)
        assert col.shape == (k,) and col.dtype == np.float64, name
    for name in ("n_points", "first_ray", "last_ray", "scan_index"):
        col = getattr(det, name)
        assert col.shape == (k,) and np.issubdtype(col.dtype, np.integer), name
    assert det.occluded.dtype == bool and not det.occluded.any()
    assert det.cov.shape == det.cov_xy.shape == (k, 2, 2)
    np.testing.assert_allclose(np.hypot(det.x, det.y), det.range, rtol=1e-12)
    np.testing.assert_allclose(np.arctan2(det.y, det.x), det.bearing, atol=1e-12)
    order = np.argsort(det.range)
    np.testing.assert_allclose(det.range[order], [0.6, 1.1, 1.7], atol=1e-6)
    np.testing.assert_allclose(det.bearing[order], [-1.0, 0.5, 2.0], atol=1e-6)
    assert np.all(det.cov[:, 0, 1] == det.cov[:, 1, 0]) and np.all(det.cov_xy[:, 0, 1] == det.cov_xy[:, 1, 0])
    assert np.all(det.cov[:, 0, 0] > 0) and np.all(det.cov[:, 1, 1] > 0) and np.all(det.cov_xy[:, 0, 0] > 0)
    # the points of a run are its rays: n_points = last - first + 1 (no holes here), rays around the bearing
    np.testing.assert_array_equal(det.n_points, det.last_ray - det.first_ray + 1)
    assert np.all(a[det.first_ray] <= det.bearing + 1e-9) and np.all(det.bearing <= a[det.last_ray] + 1e-9)
    np.testing.assert_allclose(det.mean_intensity, 7.0)
    assert np.all((det.quality > 0) & (det.quality <= 1)) and np.all(det.width > 0)
    assert np.all(det.time_offset >= 0) and np.all(det.time_offset < SIMTWO.ray_times()[-1] + 1e-12)
    np.testing.assert_array_equal(det.scan_index, 0)
    empty = detect(np.full(a.size, np.nan), a)
    assert len(empty) == 0 and empty.cov.shape == (0, 2, 2) and empty.occluded.dtype == bool


def _box_range_shift(a, x, y, R, sigma):
    """The range part of the known-radius fit's second-order bias correction -b (detect.hpp, "Bias"),
    in numpy at the centre (x, y) for the rays `a`, capped at the range's sigma: b = -1/2 S J^T W d,
    S = (J^T W J)^-1, J_k = d rho_k / dc, d_k = R^2 / s_k^3 v^T S v for a ray that meets the circle
    (s_k = sqrt(disc_k) floored at 0.05 R), J_k = u_k and d_k = 0 for one that misses it."""
    c = np.array([x, y])
    u = np.stack([np.cos(a), np.sin(a)], axis=1)
    p = u @ c
    disc = p * p - c @ c + R * R
    hit = disc > 0
    s = np.maximum(np.sqrt(np.where(hit, disc, 0.0)), 0.05 * R)
    J = np.where(hit[:, None], u - (p[:, None] * u - c) / s[:, None], u)
    w = 1.0 / sigma ** 2
    S = np.linalg.inv(w * J.T @ J)
    r = math.hypot(x, y)
    e, v = c / r, np.array([-y, x]) / r
    d = np.where(hit, R * R / s ** 3 * (v @ S @ v), 0.0)
    b = -0.5 * S @ (w * J.T @ d)
    return float(np.clip(-b @ e, -math.sqrt(e @ S @ e), math.sqrt(e @ S @ e)))


def test_bias_correction_is_the_box_formula_on_noise_free_rays():
    """Noise-free rays: the plain fit is exact; the corrected centre lies farther along the same
    bearing by the predicted shift (here 0.1-4 mm: sigma^2 / 2R = 1.25 mm for a far beacon)."""
    R, sigma = 0.04, 0.01
    a = HOKUYO.angles()
    on = DetectorConfig.for_lidar(HOKUYO.with_(noise=RangeNoise(constant=sigma)), R)
    on.min_points = 2
    on.bias_correction = True
    off = DetectorConfig(**{**on.to_dict(), "noise": on.noise, "bias_correction": False})
    shifts = []
    for r in (1.0, 2.5, 4.0, 6.0, 8.0):
        for b in (-1.3, -0.0011, 0.0, 0.3007, 2.1):
            x, y = polar(r, b)
            z = ray_circles(a, [(x, y, R)])
            d_off, d_on = detect(z, a, config=off), detect(z, a, config=on)
            assert len(d_off) == len(d_on) == 1, (r, b)
            assert abs(d_off.range[0] - r) < 1e-7
            assert d_on.bearing[0] == pytest.approx(d_off.bearing[0], abs=1e-12)
            shift = d_on.range[0] - d_off.range[0]
            run = np.isfinite(z)  # the detection's rays, at the plain fit's centre
            pred = _box_range_shift(a[run], d_off.x[0], d_off.y[0], R, sigma)
            # (the fit takes Sigma from its last pass, up to 1e-2 sigma before its end: an edge ray
            # near grazing makes that a few per cent of the shift)
            assert shift == pytest.approx(pred, rel=0.1), (r, b)
            shifts.append(shift)
    assert 1e-4 < min(shifts) and max(shifts) < 5e-3


def test_bias_correction_removes_the_range_bias():
    """Monte-Carlo, 4 m, R = 4 cm, sigma = 1 cm, 0.25 deg rays at random phases: the plain fit is
    ~1 mm short in range (bench/mc_detect_bias.py); corrected, within 0.35 mm; the bearing untouched
    and the range's spread about the same."""
    R, sigma, r, trials = 0.04, 0.01, 4.0, 2000
    a = HOKUYO.angles()[500:581]  # 81 rays around bearing 0 (0.25 deg apart)
    rng = np.random.default_rng(5)
    inc = abs(a[1] - a[0])
    phis = rng.uniform(-0.5 * inc, 0.5 * inc, trials)
    z = np.stack([ray_circles(a, [(*polar(r, p), R)]) for p in phis])
    z = z + sigma * rng.standard_normal(z.shape)
    cfg = DetectorConfig.for_lidar(HOKUYO.with_(noise=RangeNoise(constant=sigma)), R)
    cfg.min_points = 2
    out = {}
    for corr in (False, True):
        cfg.bias_correction = corr
        det = detect_batch(z, a, config=cfg)
        assert len(det) >= 0.99 * trials and np.unique(det.scan_index).size == len(det)
        out[corr] = (det.range - r, r * (det.bearing - phis[det.scan_index]))
    (er0, lat0), (er1, lat1) = out[False], out[True]
    se = er0.std() / math.sqrt(er0.size)  # ~0.11 mm
    assert er0.mean() < -0.0006 and er0.mean() < -5 * se
    assert abs(er1.mean()) < 0.00035
    np.testing.assert_allclose(lat0, lat1, rtol=0, atol=1e-12)
    assert er1.std() / er0.std() == pytest.approx(1.0, abs=0.03)
