"""The seed's experiments: noise-free exactness and the noisy Monte-Carlo against the reference."""
import math

import numpy as np

from beaconloc.jobs.thesis import run_thesis, summary, write_thesis


def test_thesis_experiments(tmp_path):
    res = run_thesis(trials=40, seed=1)
    s = summary(res)
    # noise-free: the targets are < 0.5 mm and < 0.01 deg at all eight poses
    assert s["noise_free_max_pos"] < 0.5e-3
    assert math.degrees(s["noise_free_max_theta"]) < 0.01
    assert all(r["status"] == "ok" for r in res.positions)
    # with no prior the rectangle is reported ambiguous, never silently resolved
    assert all(st == "ambiguous" and nh == 2 for _, st, nh in res.global_status)
    # noisy: close to the reference estimator (loose bounds for a 40-trial run) and above the bound
    assert s["noisy_rmse_pos"] < 1.3 * s["oracle_rmse_pos"]
    assert s["noisy_rmse_theta"] < 1.3 * s["oracle_rmse_theta"]
    assert s["noisy_rmse_pos"] > 0.7 * s["crlb_pos"]
    # beacons seen from the origin match the map, in the thesis's found order
    ids = [r["beacon_id"] for r in res.beacons if r["table"] == "4.2"]
    assert ids == ["2", "3", "4", "1"]
    assert max(abs(r["err_x"]) + abs(r["err_y"]) for r in res.beacons) < 1e-6
    files = write_thesis(res, tmp_path)
    header = (tmp_path / "positions.csv").read_text().splitlines()[0]
    assert header.startswith("i,x_est,x_true,err_x,y_est,y_true,err_y,theta_est,theta_true,err_theta")
    assert (tmp_path / "beacons.csv").read_text().startswith("table,heading_deg,found,x,err_x,y,err_y")
    assert (tmp_path / "positions_noisy.csv").read_text().startswith(
        "i,trials,rmse_pos,rmse_theta,crlb_pos,crlb_theta")
    assert (tmp_path / "positions.png").stat().st_size > 10000 and len(files) == 4


def test_seed_method_reproduces_its_defects():
    res = run_thesis(trials=1)
    errs = np.array([e for _, e in res.seed])
    # the seed's biased detector and bilateration: millimetres to centimetres, far above beaconloc
    assert errs.min() > 1e-3 and errs.max() < 0.05
