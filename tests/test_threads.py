"""Concurrent use of one Localizer (and one Ekf) from several Python threads."""
import threading

import numpy as np

from beaconloc.model.maps import load_map
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.localizer import Localizer
from beaconloc.sim.simulator import World, simulate_scan


def test_one_localizer_shared_by_threads_gives_each_call_its_own_scan_result():
    # the core's localize runs without the GIL; its working memory (detections, associations) is the
    # object's own, so calls on one object from two threads must not see each other's scan
    m = load_map("robot-at-factory-lite-asym5")
    lid = lidar_preset("simtwo")
    world, loc = World.from_map(m), Localizer(m, lid)
    scans = [simulate_scan(world, lid, p, rng=1)[0] for p in ([0.3, 0.2, 0.5], [-0.5, -0.3, 2.5], [0.0, 0.4, -1.0])]
    ref = [loc.localize(s) for s in scans]
    assert len({r.n_detections for r in ref}) > 1 or len({tuple(np.round(r.pose, 6)) for r in ref}) == 3
    errors = []

    def worker(k):
        for _ in range(400):
            f = loc.localize(scans[k])
            if not (np.array_equal(f.pose, ref[k].pose) and f.n_detections == ref[k].n_detections
                    and len(f.detections) == f.n_detections
                    and np.array_equal(f.detections.range, ref[k].detections.range)
                    and np.array_equal(f.beacon_of_detection, ref[k].beacon_of_detection)):
                errors.append(k)
                return

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, f"threads {errors} got another thread's result"
