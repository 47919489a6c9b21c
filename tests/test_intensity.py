"""The intensity gate learned from a source's scans (beaconloc.pipeline.intensity)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from beaconloc.jobs.localize import LocalizeJob, resolve_intensity_gate, run_localize
from beaconloc.model.scan import Scan
from beaconloc.pipeline.intensity import LEARN_SCANS, IntensityGate, estimate_intensity_gate

N_RAYS = 1081


def _scan(intensities, ranges=None, k: int = 0) -> Scan:
    n = N_RAYS if ranges is None else len(ranges)
    r = np.full(n, 3.0) if ranges is None else ranges
    return Scan(stamp=0.1 * k, ranges=r, angle_min=-2.356, angle_increment=math.radians(0.25), range_min=0.02,
                range_max=30.0, intensities=intensities)


def _bimodal(n_scans=10, low=800.0, high=9000.0, beacons=((200, 12), (700, 8)), seed=0) -> list:
    """Scans whose returns are lognormal around ``low`` (10 %), with ``beacons`` (first ray, rays) of
    lognormal returns around ``high`` (5 %)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_scans):
        i = low * np.exp(0.1 * rng.standard_normal(N_RAYS))
        for a, w in beacons:
            i[a:a + w] = high * np.exp(0.05 * rng.standard_normal(w))
        out.append(_scan(i, k=k))
    return out


def test_bimodal_threshold_between_the_modes():
    g = estimate_intensity_gate(_bimodal())
    assert g.threshold is not None and g.reason == ""
    # background up to 800 e^(0.1 * 4) = 1190, beacons from 9000 e^(-0.05 * 4) = 7370: in the gap, near its middle
    assert 1300 < g.threshold < 6800
    assert abs(math.log(g.threshold) - 0.5 * (math.log(1190) + math.log(7370))) < 0.5
    assert g.n_scans == 10 and g.n_returns == 10 * N_RAYS
    assert g.high_share == pytest.approx(20 / N_RAYS)
    assert g.ratio == pytest.approx(9000 / 800, rel=0.05) and g.clustered == 1.0
    assert g.min_intensity == g.threshold


def test_nav350_like_scale_and_only_the_first_scans():
    """Intensities about 1 and reflectors 5-7 (a SICK NAV350): the same split, scale-free; only the
    first ``max_scans`` scans are read (an iterator is not consumed beyond them)."""
    scans = _bimodal(n_scans=30, low=1.0, high=6.0)
    it = iter(scans)
    g = estimate_intensity_gate(it, max_scans=20)
    assert g.n_scans == 20 and len(list(it)) == 9   # the 21st was taken to see the limit, not used
    assert 1.5 < g.threshold < 5.0


@pytest.mark.parametrize("case, intensities, reason", [
    ("absent", np.zeros(0), "no intensities"),
    ("zero", np.zeros(N_RAYS), "fewer than 200"),
    ("nan", np.full(N_RAYS, np.nan), "fewer than 200"),
    ("constant", np.full(N_RAYS, 800.0), "constant"),
])
def test_no_gate_without_usable_intensities(case, intensities, reason):
    g = estimate_intensity_gate([_scan(intensities, k=k) for k in range(5)])
    assert g.threshold is None and g.min_intensity == 0.0 and reason in g.reason, case


def test_no_gate_on_a_unimodal_spread():
    """One lognormal class, wide (its 99th percentile is 3.2x the median): no second class."""
    rng = np.random.default_rng(1)
    g = estimate_intensity_gate([_scan(800 * np.exp(0.5 * rng.standard_normal(N_RAYS)), k=k) for k in range(10)])
    assert g.threshold is None and "no valley" in g.reason


def test_no_gate_on_specular_glints():
    """A tiny high class of isolated bright rays (specular glints, 0.1 % of the returns): no gate; the
    same share in runs of adjacent rays is not a share a gate would trust either."""
    rng = np.random.default_rng(2)
    scans = []
    for k in range(20):
        i = 800 * np.exp(0.1 * rng.standard_normal(N_RAYS))
        i[rng.choice(N_RAYS, 1, replace=False)] = 9000.0
        scans.append(_scan(i, k=k))
    g = estimate_intensity_gate(scans)
    assert g.threshold is None and "no valley" in g.reason
    # glints at 1 % of the returns, every one alone: share and valley pass, the neighbour test does not
    scans = []
    for k in range(20):
        i = 800 * np.exp(0.1 * rng.standard_normal(N_RAYS))
        i[np.arange(5, N_RAYS, 100)] = 9000.0 * np.exp(0.05 * rng.standard_normal(11))
        scans.append(_scan(i, k=k))
    g = estimate_intensity_gate(scans)
    assert g.threshold is None and "isolated" in g.reason and g.clustered == 0.0


def test_no_gate_when_the_bright_class_is_most_returns():
    """Half the returns bright: not a few retro-reflectors (MAX_HIGH_SHARE)."""
    g = estimate_intensity_gate(_bimodal(beacons=((0, 540),)))
    assert g.threshold is None


def test_no_gate_when_the_classes_are_close():
    """Two classes only 2x apart (a brighter wall): under MIN_RATIO."""
    g = estimate_intensity_gate(_bimodal(low=800.0, high=1600.0))
    assert g.threshold is None


def test_only_returns_count():
    """Bright values on rays with no return (+inf, NaN, 0 m) are not reflectors."""
    scans = []
    for k, s in enumerate(_bimodal(beacons=())):
        r = s.ranges.copy()
        r[200:212] = [np.inf, np.nan, 0.0, -1.0, 65.533, 31.0] * 2
        i = s.intensities.copy()
        i[200:212] = 9000.0
        scans.append(_scan(i, r, k))
    assert estimate_intensity_gate(scans).threshold is None
    assert estimate_intensity_gate(_bimodal()).threshold is not None


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(hnp.arrays(np.float64, st.integers(0, 3 * 250),
                  elements=st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                                     st.sampled_from([0.0, 1.0, 800.0, 9000.0]))),
       st.integers(1, 3))
def test_never_raises_and_threshold_within_the_data(values, n_scans):
    n = values.size // n_scans
    scans = [_scan(values[k * n:(k + 1) * n], np.full(n, 2.0), k) for k in range(n_scans)] if n >= 1 else \
        [_scan(np.zeros(0), np.full(5, 2.0))]
    g = estimate_intensity_gate(scans)
    assert isinstance(g, IntensityGate)
    json.dumps(g.as_dict(), allow_nan=False)
    if g.threshold is not None:
        v = values[: n * n_scans]
        v = v[np.isfinite(v) & (v > 0)]
        assert v.min() <= g.threshold <= v.max() and g.reason == ""
    else:
        assert g.reason and g.min_intensity == 0.0


@settings(max_examples=60, deadline=None)
@given(st.floats(1e-3, 1e6), st.floats(4.0, 100.0), st.integers(3, 30), st.integers(0, 2 ** 31))
def test_two_classes_any_scale(low, factor, width, seed):
    """Background ``low`` (10 %) and beacons ``factor`` times brighter (5 %), ``width`` rays each: the
    threshold lies between the classes' ranges, at any intensity scale."""
    scans = _bimodal(low=low, high=low * factor, beacons=((100, width), (600, width)), seed=seed)
    g = estimate_intensity_gate(scans)
    assert g.threshold is not None
    lo = max(s.intensities[np.r_[0:100, 100 + width:600, 600 + width:N_RAYS]].max() for s in scans)
    hi = min(np.r_[s.intensities[100:100 + width], s.intensities[600:600 + width]].min() for s in scans)
    assert lo < g.threshold <= hi


def test_resolve_sources():
    scans = _bimodal()
    assert resolve_intensity_gate(3500.0, lambda: iter(scans)) == {"min_intensity": 3500.0,
                                                                  "source": "--min-intensity"}
    assert resolve_intensity_gate(0.0, lambda: iter(scans)) == {"min_intensity": 0.0, "source": "off"}
    auto = resolve_intensity_gate(None, lambda: iter(scans))
    assert auto["source"] == "auto" and auto["min_intensity"] == auto["threshold"] > 0
    none = resolve_intensity_gate(None, lambda: iter([_scan(np.zeros(0))]))
    assert none["source"] == "auto" and none["min_intensity"] == 0.0 and none["reason"] == "no intensities"
    assert LEARN_SCANS == 20


def test_localize_learns_the_gate_end_to_end(tmp_path):
    """A simulated ``hokuyo-270`` recording (beacons 9000, everything else 800) of the Eurobot field in
    a room, a dull board 3 cm behind each beacon's centre (so geometry alone fails, as on the real
    field): with no flag the job learns the gate, records it, and every fix equals the run with that
    threshold given as --min-intensity, within 1 cm of the truth."""
    from beaconloc.io.formats import read_poses
    from beaconloc.io.recording import RecordingWriter
    from beaconloc.model.maps import Box, load_map
    from beaconloc.model.sensors import lidar_preset
    from beaconloc.sim.simulator import World, simulate_scan

    m = load_map("eurobot-2018-orange")
    room = [Box(-0.7, 1.0, 0.1, 4.0), Box(3.7, 1.0, 0.1, 4.0), Box(1.5, -0.7, 4.5, 0.1), Box(1.5, 2.7, 4.5, 0.1)]
    boards = [Box(b.x + math.copysign(0.03 + 0.01, b.x - 1.5), b.y, 0.02, 0.3) for b in m.beacons]
    world = World.from_map(m, clutter=room + boards)
    lidar = lidar_preset("hokuyo-270")
    truth = [(1.2 + 0.02 * k, 0.9, math.pi / 2) for k in range(25)]
    rec = tmp_path / "rec.mcap"
    with RecordingWriter(rec) as w:
        for k, pose in enumerate(truth):
            scan, _ = simulate_scan(world, lidar, pose, t0=0.1 * k, rng=k)
            w.write_scan("/scan", scan)
    runs = {}
    for name, mi in (("auto", None), ("off", 0.0)):
        job = LocalizeJob(source=rec, map_name=m.name, out=tmp_path / f"{name}.csv", min_intensity=mi, progress=False)
        runs[name] = run_localize(job)
    gate = json.loads((tmp_path / "auto.config.json").read_text())["intensity_gate"]
    assert gate["source"] == "auto" and 1000 < gate["threshold"] < 8000, gate
    assert f"intensity gate {gate['threshold']:.4g} (auto:" in runs["auto"]
    assert "intensity gate off" in runs["off"]
    run_localize(LocalizeJob(source=rec, map_name=m.name, out=tmp_path / "given.csv", progress=False,
                             min_intensity=gate["threshold"]))
    assert (tmp_path / "auto.csv").read_text() == (tmp_path / "given.csv").read_text()
    p, g = read_poses(tmp_path / "auto.csv"), read_poses(tmp_path / "off.csv")
    t = np.array(truth)
    assert list(p["status"]) == ["ok"] * 25
    assert np.hypot(p["x"] - t[:, 0], p["y"] - t[:, 1]).max() < 0.01
    assert np.sum(g["status"] == "ok") < 25   # geometry alone: the boards spoil the beacons' runs
