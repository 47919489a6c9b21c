"""Range-only (UWB) tracking of a small robot: the robust tracker against an oracle smoother and a plain EKF.

    python -m evaluations.eval_uwb [--seconds 60] [--seeds 0,1,2,3,4] [--held-out 100,101,102,103,104]
                                   [--lags 1,2] [--live-window S] [--no-causal-oracle]

The setting (anchors.md, "Range-only (UWB) recordings"): four anchors at the corners of a 2.4 m square;
the tag ranges one anchor per epoch in round robin at 10 Hz; each anchor's line of sight is blocked in
bursts (a two-state Markov chain, mean burst 2 s) so that 10-20 % of ranges (per seed) are NLOS, biased
long by 0.3-2 m (one bias per burst, +-5 % jitter); the LOS noise sigma is 5-10 cm per seed while the
tracker is told 5 cm (the datasheet); a differential-drive robot with an 8 cm wheel base drives random
waypoints at 0.25 m/s and turns on the spot up to 2 rad/s; its odometry (50 Hz, ``stamp,v,omega``) has
wheel-arc noise (variance K_WHEEL per metre per wheel) and a 2 % wheel-base error: a noisy heading.

Methods, each over every epoch of the drive:
  causal   ``ObservationTracker.step`` (mixture weights, noise scale, monitor, window recovery, the live
           fixed-lag smoother's newest pose), no start pose: what a live / streaming user gets
           (``localize --no-smooth``)
  lag L s  the same tracker's rows delayed by L seconds (``RobustSettings.lag_s``, ``localize --no-smooth
           --lag L``): epoch k's pose from the fixed-lag window once the epochs up to t_k + L are in
  smoothed ``ObservationTracker.smooth`` after the causal pass: the robust pose graph over the whole
           drive, NLOS burst chains per anchor, noise scales estimated (``localize``'s default on a file)
  plain    the same EKF with every range at its given sigma and no gate, started at the true pose
  oracle   batch least squares over the whole drive (``smoother.solve_window``, non-robust) with the
           odometry factors and only the LOS ranges at their true sigma, started at the truth
  causal oracle  the same least squares cut at each epoch k (the last 100 epochs up to k), its newest
           pose: the best a causal filter that knows the NLOS ranges can do (the fair bound for ``causal``)

Reported per seed, for the causal and the smoothed rows: position RMSE over the ``ok`` rows, the share
of ``ok`` rows, the share of ``ok`` rows whose position lies outside their own 99.9 % ellipse (2-dof
chi-square 13.82), the ratio to the oracle's RMSE over the same rows (and the causal oracle's RMSE on the
causal rows), the smoothing time, and the
estimated range-noise factor lam (the true (sigma / 5 cm)^2 beside it) and odometry-noise factor mu. Seeds 0-4 were used for tuning; the
held-out seeds were not looked at while tuning and are reported separately.
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from beaconloc.model.epoch import Epoch
from beaconloc.model.maps import map_from_dict
from beaconloc.pipeline.observations import (
    ObservationLocalizer,
    ObservationSettings,
    ObservationTracker,
    RobustSettings,
)
from beaconloc.pipeline.smoother import MotionNoise, increments, solve_window

SIDE = 2.4
ANCHORS = np.array([[0.0, 0.0], [SIDE, 0.0], [SIDE, SIDE], [0.0, SIDE]])
WHEEL_BASE = 0.08
K_WHEEL = 2e-5          # m^2 of wheel-arc error variance per metre rolled, per wheel
WHEEL_BASE_ERROR = 0.02  # the true wheel base is 2 % longer than the odometry assumes
SIGMA_FLOOR = 0.005
DATASHEET_SIGMA = 0.05
CHI2_2_999 = 13.8155
#: the odometry noise the tracker and the oracle assume (the random part of the wheel model above)
MOTION = MotionNoise(sigma_v=SIGMA_FLOOR, sigma_omega=SIGMA_FLOOR, k_d=K_WHEEL / 2,
                     k_theta_d=2 * K_WHEEL / WHEEL_BASE ** 2, k_theta_a=K_WHEEL / WHEEL_BASE + 0.02 ** 2)


def uwb_map():
    return map_from_dict({"name": "uwb-square-2.4", "beacons": [
        {"id": i + 1, "x": float(x), "y": float(y), "radius": 0.0} for i, (x, y) in enumerate(ANCHORS)],
        "field": {"x_min": 0.0, "x_max": SIDE, "y_min": 0.0, "y_max": SIDE}})


def simulate(seed: int, seconds: float = 60.0, rate: float = 10.0):
    """One drive: dict with truth (N, 4) [stamp, x, y, theta] at the epochs, epochs (list of Epoch),
    nlos (N,) bool, anchor (N,) index, odometry (M, 3) [stamp, v, omega], sigma (true LOS sigma),
    nlos_share (target)."""
    rng = np.random.default_rng(seed)
    sigma = rng.uniform(0.05, 0.10)
    share = rng.uniform(0.10, 0.20)
    dt = 0.005
    n = int(round(seconds / dt))
    x = np.array([rng.uniform(0.6, 1.8), rng.uniform(0.6, 1.8), rng.uniform(-math.pi, math.pi)])
    goal = rng.uniform(0.35, SIDE - 0.35, 2)
    # NLOS state per anchor: mean burst 2 s, stationary share ``share``
    out_rate = 0.5
    in_rate = out_rate * share / (1 - share)
    blocked = rng.random(4) < share
    bias = rng.uniform(0.3, 2.0, 4)
    T, X, B, BIAS = [], [], [], []
    odo, acc_d, acc_a, acc_t = [], 0.0, 0.0, 0.0
    b_true = WHEEL_BASE * (1 + WHEEL_BASE_ERROR)
    for k in range(n):
        t = k * dt
        T.append(t)
        X.append(x.copy())
        B.append(blocked.copy())
        BIAS.append(bias.copy())
        # waypoint controller: turn on the spot when the goal is far off the heading
        dxy = goal - x[:2]
        if np.hypot(*dxy) < 0.1:
            goal = rng.uniform(0.35, SIDE - 0.35, 2)
            dxy = goal - x[:2]
        err = math.atan2(math.sin(math.atan2(dxy[1], dxy[0]) - x[2]), math.cos(math.atan2(dxy[1], dxy[0]) - x[2]))
        w_cmd = float(np.clip(3.0 * err, -2.0, 2.0))
        v_cmd = 0.25 * max(0.0, math.cos(err)) ** 3
        # true wheel arcs of this step, measured with noise; the odometry assumes WHEEL_BASE
        dl = (v_cmd - w_cmd * b_true / 2) * dt
        dr = (v_cmd + w_cmd * b_true / 2) * dt
        ml = dl + math.sqrt(K_WHEEL * abs(dl)) * rng.standard_normal()
        mr = dr + math.sqrt(K_WHEEL * abs(dr)) * rng.standard_normal()
        acc_d += (ml + mr) / 2
        acc_a += (mr - ml) / WHEEL_BASE
        acc_t += dt
        if acc_t >= 0.02 - 1e-12:
            odo.append((t + dt, acc_d / acc_t, acc_a / acc_t))
            acc_d = acc_a = acc_t = 0.0
        d = (dl + dr) / 2
        a = (dr - dl) / b_true
        x = np.array([x[0] + d * math.cos(x[2] + a / 2), x[1] + d * math.sin(x[2] + a / 2),
                      math.atan2(math.sin(x[2] + a), math.cos(x[2] + a))])
        flip = rng.random(4) < np.where(blocked, out_rate, in_rate) * dt
        new = flip & ~blocked
        bias = np.where(new, rng.uniform(0.3, 2.0, 4), bias)
        blocked = blocked ^ flip
    T = np.array(T)
    X = np.array(X)
    B = np.array(B)
    BIAS = np.array(BIAS)
    stamps = np.arange(0.05, seconds - 0.05, 1.0 / rate)
    j = np.searchsorted(T, stamps)
    truth = np.column_stack([stamps, X[j]])
    anchor = np.arange(stamps.size) % 4
    true_r = np.hypot(*(ANCHORS[anchor] - truth[:, 1:3]).T)
    nlos = B[j, anchor]
    r = true_r + sigma * rng.standard_normal(stamps.size)
    r = np.where(nlos, r + BIAS[j, anchor] * (1 + 0.05 * rng.standard_normal(stamps.size)), r)
    epochs = [Epoch(float(t), [int(a) + 1], [float(rr)], [np.nan]) for t, a, rr in zip(stamps, anchor, r)]
    odo = np.array([(0.0, 0.0, 0.0)] + odo)
    return {"truth": truth, "epochs": epochs, "nlos": nlos, "anchor": anchor, "odometry": odo, "sigma": sigma,
            "nlos_share": share, "range": r}


def run_tracker(sim, robust: bool, initial_pose=None, **settings):
    """Rows of the tracker: pose (N, 3), cov (N, 3, 3), status (N,) str, and the tracker (its ``fixes``:
    the live rows; ``lagged``: the rows delayed by ``lag_s``). ``settings``: ``RobustSettings`` fields."""
    m = uwb_map()
    loc = ObservationLocalizer(m, ObservationSettings(range_sigma=DATASHEET_SIGMA))
    odom = {"stamp": sim["odometry"][:, 0], "v": sim["odometry"][:, 1], "omega": sim["odometry"][:, 2]}
    tr = ObservationTracker(loc, odom, initial_pose=initial_pose,
                            initial_cov=np.diag([0.05 ** 2, 0.05 ** 2, 0.05 ** 2]), gate=math.inf,
                            motion=MOTION, robust=RobustSettings(robust=robust, **settings))
    fixes, cpu = [], []
    for e in sim["epochs"]:
        t0 = time.process_time()
        fixes.append(tr.step(e, loc.localize(e)))
        cpu.append(time.process_time() - t0)
    tr.fixes = fixes
    tr.cpu = np.array(cpu)  # CPU seconds per epoch (single-epoch fix and tracker step)
    tr.lagged = tr.finish()
    return _rows(fixes) + (tr,)


def _rows(fixes):
    N = len(fixes)
    pose = np.full((N, 3), np.nan)
    cov = np.full((N, 3, 3), np.nan)
    for k, f in enumerate(fixes):
        if f.has_pose:
            pose[k], cov[k] = f.pose, f.cov
    return pose, cov, np.array([f.status for f in fixes])


def run_smoothed(sim, tr):
    """The offline pass (``ObservationTracker.smooth``) after the causal tracker ``tr`` (from
    ``run_tracker``): pose (N, 3), cov (N, 3, 3), status (N,), info."""
    fixes, info = tr.smooth(sim["epochs"], tr.fixes)
    return _rows(fixes) + (info,)


def run_oracle(sim):
    """Batch least squares over the whole drive, LOS ranges only at their true sigma."""
    truth = sim["truth"]
    st = truth[:, 0]
    U, C = increments(sim["odometry"][:, 0], sim["odometry"][:, 1], sim["odometry"][:, 2], st, MOTION)
    los = ~sim["nlos"]
    k_of = np.flatnonzero(los)
    lm = ANCHORS[sim["anchor"][los]]
    z = sim["range"][los]
    res = solve_window(truth[:, 1:4], U, C, k_of, lm, z, np.full(z.size, sim["sigma"]), np.ones(z.size, bool),
                       robust=False, iterations=20)
    return res.poses


def run_causal_oracle(sim, span: int = 100, iterations: int = 3):
    """The causal oracle: at every epoch k, the oracle's least squares cut at k (the LOS ranges of epochs
    <= k at their true sigma, the odometry factors up to k) over its last ``span`` epochs, and its newest
    pose: the best a filter that knows which ranges are NLOS can do. Each solve starts from the previous
    one's poses (the new pose at the truth), ``iterations`` Gauss-Newton steps. (Over the whole history
    instead of ``span`` = 100 epochs, seeds 0 and 4 move by < 0.3 %.) Returns poses (N, 3)."""
    truth = sim["truth"]
    U, C = increments(sim["odometry"][:, 0], sim["odometry"][:, 1], sim["odometry"][:, 2], truth[:, 0], MOTION)
    los = ~sim["nlos"]
    K = len(truth)
    X = truth[:, 1:4].copy()
    out = np.full((K, 3), np.nan)
    for k in range(K):
        a = max(0, k - span)
        kk = a + np.flatnonzero(los[a:k + 1])
        res = solve_window(X[a:k + 1], U[a:k], C[a:k], kk - a, ANCHORS[sim["anchor"][kk]], sim["range"][kk],
                           np.full(kk.size, sim["sigma"]), np.ones(kk.size, bool), robust=False,
                           iterations=iterations)
        X[a:k + 1] = res.poses
        out[k] = res.poses[-1]
    return out


def metrics(sim, pose, cov, status, rows=None):
    """RMSE (m) over the rows with a pose of status ok (all rows with a pose when status is None), share ok,
    share of ok rows outside the 99.9 % position ellipse."""
    truth = sim["truth"]
    ok = np.isfinite(pose[:, 0]) if status is None else status == "ok"
    if rows is not None:
        ok &= rows
    e = pose[ok, :2] - truth[ok, 1:3]
    rmse = math.sqrt(np.mean(np.sum(e ** 2, axis=1))) if ok.any() else math.nan
    out = math.nan
    if cov is not None and ok.any():
        P = cov[ok, :2, :2]
        d2 = np.einsum("ki,kij,kj->k", e, np.linalg.inv(P), e)
        out = float(np.mean(d2 > CHI2_2_999))
    return rmse, float(ok.mean()), out, ok


def _group_line(label, rows):
    """One group's pooled figures: rows is a list of (squared errors (n,), oracle squared errors (n,),
    outside (n,) bool or None, ok (N,) bool)."""
    e = np.concatenate([r[0] for r in rows])
    o = np.concatenate([r[1] for r in rows])
    ok = np.concatenate([r[3] for r in rows])
    rm, om = math.sqrt(np.mean(e)), math.sqrt(np.mean(o))
    txt = f"  {label:<23} {1e3 * rm:6.1f} mm on {100 * ok.mean():5.1f} % ok rows"
    if rows[0][2] is not None:
        out = np.concatenate([r[2] for r in rows])
        txt += f", {100 * out.mean():5.2f} % outside the 99.9 % ellipse"
    return txt + f"; oracle {1e3 * om:5.1f} mm (ratio {rm / om:.2f})", rm / om, \
        (np.concatenate([r[2] for r in rows]).mean() if rows[0][2] is not None else 0.0)


def _outside(sim, pose, cov, ok):
    e = pose[ok, :2] - sim["truth"][ok, 1:3]
    return np.einsum("ki,kij,kj->k", e, np.linalg.inv(cov[ok, :2, :2]), e) > CHI2_2_999


def _acc(sim, P, Cv, ok, ref):
    """One method's pooled-figure record (``_group_line``) against the reference poses ``ref``."""
    t = sim["truth"]
    return (np.sum((P[ok, :2] - t[ok, 1:3]) ** 2, axis=1), np.sum((ref[ok, :2] - t[ok, 1:3]) ** 2, axis=1),
            None if Cv is None else _outside(sim, P, Cv, ok), ok)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--held-out", default="100,101,102,103,104")
    ap.add_argument("--lags", default="1,2", help="output lags (s) of the fixed-lag rows to report ('' none)")
    ap.add_argument("--live-window", type=float, default=None,
                    help="RobustSettings.live_window_s of the causal rows (default: the tracker's)")
    ap.add_argument("--no-causal-oracle", action="store_true", help="skip the causal oracle (slow: a solve per epoch)")
    args = ap.parse_args(argv)
    lags = [float(v) for v in args.lags.split(",") if v]
    live = {} if args.live_window is None else {"live_window_s": args.live_window}
    groups = [("tuning", [int(s) for s in args.seeds.split(",") if s]),
              ("held-out", [int(s) for s in args.held_out.split(",") if s])]
    keys = ["causal", "smoothed"] + [f"lag {v:g} s" for v in lags]
    worst = {k: [0.0, 0.0] for k in keys}
    for name, seeds in groups:
        if not seeds:
            continue
        print(f"\n{name} seeds ({args.seconds:g} s drives, 10 Hz round robin, 4 anchors, 2.4 m square)")
        print(f"{'seed':>5} {'sigma':>6} {'NLOS':>5} | {'causal':>8} {'ok':>6} {'out99.9':>7} {'ratio':>5} "
              f"{'recov':>5} | {'smoothed':>8} {'ok':>6} {'out99.9':>7} {'ratio':>5} {'s':>5} | "
              f"{'oracle':>7} {'causal':>7} | {'plain EKF':>9} {'out99.9':>7} | lam (true) mu")
        acc = {k: [] for k in keys + ["plain", "causal vs causal oracle"]}
        for seed in seeds:
            sim = simulate(seed, args.seconds)
            truth = sim["truth"]
            t0 = time.perf_counter()
            pose, cov, status, tr = run_tracker(sim, robust=True, **live)
            t1 = time.perf_counter()
            spose, scov, sstatus, info = run_smoothed(sim, tr)
            t2 = time.perf_counter()
            orc = run_oracle(sim)
            corc = None if args.no_causal_oracle else run_causal_oracle(sim)
            ppose, pcov, pstatus, _ = run_tracker(sim, robust=False, initial_pose=truth[0, 1:4])
            line = f"{seed:5d} {100 * sim['sigma']:5.1f}c {100 * sim['nlos'].mean():4.0f}% |"
            for key, (P, Cv, S) in (("causal", (pose, cov, status)), ("smoothed", (spose, scov, sstatus))):
                rmse, share_ok, out, ok = metrics(sim, P, Cv, S)
                o_rmse, *_ = metrics(sim, orc, None, None, rows=ok)
                acc[key].append(_acc(sim, P, Cv, ok, orc))
                if key == "causal" and corc is not None:
                    acc["causal vs causal oracle"].append(_acc(sim, P, Cv, ok, corc))
                line += f" {1e3 * rmse:5.1f} mm {100 * share_ok:5.1f}% {100 * out:6.2f}% {rmse / o_rmse:5.2f}"
                line += f" {tr.n_recoveries:5d} |" if key == "causal" else f" {t2 - t1:5.2f} |"
            _, _, _, sok = metrics(sim, spose, scov, sstatus)
            o_rmse, *_ = metrics(sim, orc, None, None, rows=sok)
            _, _, _, cok = metrics(sim, pose, cov, status)
            c_rmse = math.nan if corc is None else metrics(sim, corc, None, None, rows=cok)[0]
            p_rmse, _, p_out, pok = metrics(sim, ppose, pcov, pstatus)
            acc["plain"].append(_acc(sim, ppose, pcov, pok, orc))
            print(f"{line} {1e3 * o_rmse:4.1f} mm {1e3 * c_rmse:4.1f} mm | {1e3 * p_rmse:6.1f} mm {100 * p_out:6.2f}% | "
                  f"{info['range_noise_scale']:.2f} ({(sim['sigma'] / DATASHEET_SIGMA) ** 2:.2f}) "
                  f"{info['odometry_noise_scale']:.2f}   [causal CPU per epoch: median {1e3 * np.median(tr.cpu):.1f} ms, "
                  f"mean {1e3 * tr.cpu.mean():.1f} ms, p99 {1e3 * np.percentile(tr.cpu, 99):.0f} ms]")
            for lag in lags:
                _, _, _, ltr = run_tracker(sim, robust=True, lag_s=lag, **live)
                P, Cv, S = _rows(ltr.lagged)
                rmse, share_ok, out, ok = metrics(sim, P, Cv, S)
                o_rmse, *_ = metrics(sim, orc, None, None, rows=ok)
                acc[f"lag {lag:g} s"].append(_acc(sim, P, Cv, ok, orc))
                print(f"{'':5} lag {lag:g} s: {1e3 * rmse:5.1f} mm {100 * share_ok:5.1f}% ok {100 * out:5.2f}% outside, "
                      f"{rmse / o_rmse:4.2f}x the oracle [CPU median {1e3 * np.median(ltr.cpu):.1f} ms/epoch]")
        for key in keys + ["causal vs causal oracle", "plain"]:
            if not acc[key]:
                continue
            txt, ratio, out = _group_line(key, acc[key])
            if key == "causal vs causal oracle":
                txt = txt.replace("; oracle", "; causal oracle")
            print(txt)
            if key in worst:
                worst[key] = [max(worst[key][0], ratio), max(worst[key][1], out)]
    for key in keys:
        print(f"\ntargets ({key}): RMSE <= 1.2x the oracle (worst group {worst[key][0]:.2f}x), <= 2 % outside the "
              f"99.9 % ellipse (worst group {100 * worst[key][1]:.2f} %)", end="")
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
