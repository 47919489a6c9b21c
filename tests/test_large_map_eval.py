"""A short run of the large-hall evaluation (the AGV case): every scan identified, none wrong.

Before the fixes it guards, 4-7 of 40 such scans were no_fix (far reflectors narrower than the ray
spacing counted as seen through) and single scans took seconds: the pair search's worst-case buffer
grew to gigabytes, and this test's process was killed out of memory at 22 GB.
"""
from evaluations.eval_large_map import hall, run


def test_hall_of_reflectors_is_valid_and_dense():
    m = hall(50, seed=1)
    assert len(m.beacons) == 50
    x0, x1, y0, y1 = m.field.bounds
    assert (x0, y0) == (0.0, 0.0) and abs(x1 - 3 * 50 ** 0.5) < 1e-12 and x1 == y1


def test_every_scan_of_a_200_reflector_hall_is_identified():
    r = run(200, 20, "hokuyo-270", seed=3)
    c = r["counts"]
    assert r["detections"] > 15
    assert c["correct"] == 20, dict(c)
