"""Benchmark of the pose solvers: C++ batch forms against plain-numpy implementations of the same steps.

    python -m bench.bench_solve [--problems 20000]

Single core, one process. Prints ns per problem for
  * Gauss-Newton with 4 range+bearing beacons incl. covariance, from the closed form (no initial pose)
    and from a given initial pose (tracking), laser mounted at (0.15, 0, 0);
  * ToTal (3 bearings);
and the ratio numpy / C++ measured in the same run, twice: for a batch of problems in one call (the
numpy versions vectorised over the problems, the fastest plain-numpy form) and for one problem per
call (what a robot does once per scan). The numpy versions do the same steps: closed form, a fixed
number of GN iterations (the C++ solver's median count), covariance (J^T W J)^-1.
Times are the best of several repeats (the machine may be shared). The batch rows include the
binding's per-problem copies; bench/bench_solve_core.cpp times the C++ calls alone.
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

from beaconloc import _core
from beaconloc.pipeline.solvers import observation_array

RECT = np.array([[0.90, 0.65], [-0.90, 0.65], [-0.90, -0.65], [0.90, -0.65]])
MOUNT = np.array([0.15, 0.0, 0.0])


def best_of(fn, repeat=5):
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def make_problems(P, rng):
    X = np.column_stack([rng.uniform(-0.8, 0.8, P), rng.uniform(-0.55, 0.55, P), rng.uniform(-np.pi, np.pi, P)])
    c, s = np.cos(X[:, 2]), np.sin(X[:, 2])
    t = np.column_stack([X[:, 0] + c * MOUNT[0] - s * MOUNT[1], X[:, 1] + s * MOUNT[0] + c * MOUNT[1]])
    thL = X[:, 2] + MOUNT[2]
    d = RECT[None] - t[:, None]
    r = np.hypot(d[..., 0], d[..., 1]) + 0.005 * rng.standard_normal((P, 4))
    phi = np.arctan2(d[..., 1], d[..., 0]) - thL[:, None] + 0.003 * rng.standard_normal((P, 4))
    phi = np.arctan2(np.sin(phi), np.cos(phi))
    cov = np.broadcast_to([0.005 ** 2, 0.003 ** 2], (P, 4, 2))
    return X, r, phi, cov


def numpy_closed_form(r, phi, b, var):
    """Weighted 2-D Kabsch as the C++ start: weight 1 / (var_r + r^2 var_b) per observation."""
    q = np.stack([r * np.cos(phi), r * np.sin(phi)], -1)
    w = 1.0 / (var[..., 0] + r * r * var[..., 1])
    W = w.sum(1)
    qm = (w[..., None] * q).sum(1) / W[:, None]
    bm = (w[..., None] * b[None]).sum(1) / W[:, None]
    qc, bc = q - qm[:, None], b[None] - bm[:, None]
    th = np.arctan2(np.sum(w * (qc[..., 0] * bc[..., 1] - qc[..., 1] * bc[..., 0]), 1),
                    np.sum(w * np.sum(qc * bc, -1), 1))
    c, s = np.cos(th), np.sin(th)
    tx = bm[:, 0] - (c * qm[:, 0] - s * qm[:, 1])
    ty = bm[:, 1] - (s * qm[:, 0] + c * qm[:, 1])
    # T_map_base = T_map_laser * T_base_laser^-1
    cm, sm = math.cos(MOUNT[2]), math.sin(MOUNT[2])
    ix, iy = -cm * MOUNT[0] - sm * MOUNT[1], sm * MOUNT[0] - cm * MOUNT[1]
    return np.column_stack([tx + c * ix - s * iy, ty + s * ix + c * iy, th - MOUNT[2]])


def numpy_gn(r, phi, var, b, X, iterations):
    P, N = r.shape
    w = np.concatenate([1 / var[..., 0], 1 / var[..., 1]], 1)
    lx, ly, lt = MOUNT
    for _ in range(iterations):
        c, s = np.cos(X[:, 2]), np.sin(X[:, 2])
        tx, ty = X[:, 0] + c * lx - s * ly, X[:, 1] + s * lx + c * ly
        ex, ey = -s * lx - c * ly, c * lx - s * ly
        dx, dy = b[None, :, 0] - tx[:, None], b[None, :, 1] - ty[:, None]
        r2 = dx * dx + dy * dy
        rr = np.sqrt(r2)
        er = r - rr
        eb = phi - (np.arctan2(dy, dx) - (X[:, 2] + lt)[:, None])
        eb = np.arctan2(np.sin(eb), np.cos(eb))
        J = np.empty((P, 2 * N, 3))
        J[:, :N, 0], J[:, :N, 1] = -dx / rr, -dy / rr
        J[:, :N, 2] = -(dx * ex[:, None] + dy * ey[:, None]) / rr
        J[:, N:, 0], J[:, N:, 1] = dy / r2, -dx / r2
        J[:, N:, 2] = (dy * ex[:, None] - dx * ey[:, None]) / r2 - 1
        e = np.concatenate([er, eb], 1)
        JW = J * w[..., None]
        H = np.einsum("pki,pkj->pij", JW, J)
        g = np.einsum("pki,pk->pi", JW, e)
        X = X + np.linalg.solve(H, g[..., None])[..., 0]
    return X, np.linalg.inv(H)


def numpy_total(alpha, b):
    x1, y1 = b[0, 0] - b[1, 0], b[0, 1] - b[1, 1]
    x3, y3 = b[2, 0] - b[1, 0], b[2, 1] - b[1, 1]
    T12 = 1 / np.tan(alpha[:, 1] - alpha[:, 0])
    T23 = 1 / np.tan(alpha[:, 2] - alpha[:, 1])
    T31 = (1 - T12 * T23) / (T12 + T23)
    x12, y12 = x1 + T12 * y1, y1 - T12 * x1
    x23, y23 = x3 - T23 * y3, y3 + T23 * x3
    x31, y31 = (x3 + x1) + T31 * (y3 - y1), (y3 + y1) - T31 * (x3 - x1)
    k31 = x1 * x3 + y1 * y3 + T31 * (x1 * y3 - x3 * y1)
    D = (x12 - x23) * (y23 - y31) - (y12 - y23) * (x23 - x31)
    x = b[1, 0] + k31 * (y12 - y23) / D
    y = b[1, 1] + k31 * (x23 - x12) / D
    th = np.arctan2(b[0, 1] - y, b[0, 0] - x) - alpha[:, 0]
    return np.column_stack([x, y, th]), 1 / np.abs(D)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", type=int, default=20000)
    args = ap.parse_args(argv)
    P = args.problems
    rng = np.random.default_rng(0)
    X, r, phi, cov = make_problems(P, rng)
    obs = observation_array(r, phi, cov)
    init = X + rng.normal(0, [0.02, 0.02, 0.02], (P, 3))
    print(f"machine: {platform.machine()} {platform.processor() or ''} cpus={os.cpu_count()}  python {platform.python_version()}"
          f"  numpy {np.__version__}  problems={P}")

    res = _core.solve_pose_batch(obs, RECT, MOUNT, None, 30, 1e-9)
    ok, iters = res[2].astype(bool), res[4]
    assert ok.all(), "C++ solver failed on benchmark problems"
    n_it = int(np.median(iters))
    # the numpy version does the same work: closed form + the C++ median iteration count
    Xn, covn = numpy_gn(r, phi, cov, RECT, numpy_closed_form(r, phi, RECT, cov), n_it)
    dpos = np.max(np.hypot(*(Xn[:, :2] - res[0][:, :2]).T))
    rows = []

    t_cpp = best_of(lambda: _core.solve_pose_batch(obs, RECT, MOUNT, None, 30, 1e-9))
    t_np = best_of(lambda: numpy_gn(r, phi, cov, RECT, numpy_closed_form(r, phi, RECT, cov), n_it), 3)
    rows.append(("GN 4 beacons + cov, closed-form start", t_cpp, t_np, f"median {n_it} it, max |dpos| {dpos:.1e} m"))

    res_i = _core.solve_pose_batch(obs, RECT, MOUNT, init, 30, 1e-9)
    n_it_i = int(np.median(res_i[4]))
    t_cpp = best_of(lambda: _core.solve_pose_batch(obs, RECT, MOUNT, init, 30, 1e-9))
    t_np = best_of(lambda: numpy_gn(r, phi, cov, RECT, init, n_it_i), 3)
    rows.append(("GN 4 beacons + cov, from initial pose", t_cpp, t_np, f"median {n_it_i} it"))

    alpha = np.ascontiguousarray(phi[:, :3])
    b3 = np.ascontiguousarray(RECT[:3])
    zero = np.zeros(3)
    pt, _, okt = _core.total_triangulate_batch(alpha, b3, zero)
    pn, _ = numpy_total(alpha, b3)
    dt = np.nanmax(np.hypot(*(pt[:, :2] - pn[:, :2]).T))
    t_cpp = best_of(lambda: _core.total_triangulate_batch(alpha, b3, zero))
    t_np = best_of(lambda: numpy_total(alpha, b3))
    rows.append(("ToTal 3 bearings", t_cpp, t_np, f"max |dpos| vs numpy {dt:.1e} m"))

    # one problem per call, as a robot calls it once per scan (Python call overhead included on both sides)
    S = min(P, 2000)
    one_obs = [np.ascontiguousarray(obs[k:k + 1]) for k in range(S)]
    r1 = [r[k:k + 1] for k in range(S)]
    p1 = [phi[k:k + 1] for k in range(S)]
    c1 = [cov[k:k + 1] for k in range(S)]

    def cpp_single():
        for k in range(S):
            _core.solve_pose_batch(one_obs[k], RECT, MOUNT, None, 30, 1e-9)

    def np_single():
        for k in range(S):
            numpy_gn(r1[k], p1[k], c1[k], RECT, numpy_closed_form(r1[k], p1[k], RECT, c1[k]), n_it)

    t_cpp = best_of(cpp_single, 3) * P / S
    t_np = best_of(np_single, 3) * P / S
    rows.append(("GN, one problem per call (from Python)", t_cpp, t_np, "latency incl. call overhead"))

    a1 = [alpha[k:k + 1] for k in range(S)]

    def cpp_total_single():
        for k in range(S):
            _core.total_triangulate_batch(a1[k], b3, zero)

    def np_total_single():
        for k in range(S):
            numpy_total(a1[k], b3)

    t_cpp = best_of(cpp_total_single, 3) * P / S
    t_np = best_of(np_total_single, 3) * P / S
    rows.append(("ToTal, one problem per call (from Python)", t_cpp, t_np, "latency incl. call overhead"))

    print(f"{'step':42s} {'C++ ns/call':>12s} {'numpy ns/call':>14s} {'numpy/C++':>10s}  note")
    for name, tc, tn, note in rows:
        print(f"{name:42s} {tc / P * 1e9:12.1f} {tn / P * 1e9:14.1f} {tn / tc:10.1f}  {note}")
    bench_identify()


def bench_identify():
    """identify_global timing (ms per call; no numpy baseline: informational) on random maps."""
    from beaconloc.pipeline.identify import identify_global
    rng = np.random.default_rng(1)
    print(f"\n{'identify_global (no prior pose)':42s} {'ms/call':>12s}  result")
    for M, n_seen, n_clutter in [(5, 5, 0), (120, 8, 3), (400, 15, 5)]:
        if M == 5:
            B = np.vstack([RECT, [[0.35, 0.65]]])
            truth = np.array([0.2, 0.1, 0.5])
        else:
            B = np.column_stack([rng.uniform(0, 40, M), rng.uniform(0, 30, M)])
            truth = np.array([20.0, 15.0, 0.3])
        near = B[np.argsort(np.hypot(*(B - truth[:2]).T))[:n_seen]]
        d = near - truth[:2]
        r = np.hypot(d[:, 0], d[:, 1]) + 0.01 * rng.standard_normal(n_seen)
        phi = np.arctan2(d[:, 1], d[:, 0]) - truth[2] + 0.002 * rng.standard_normal(n_seen)
        r = np.concatenate([r, rng.uniform(1, 8, n_clutter)])
        phi = np.concatenate([phi, rng.uniform(-3, 3, n_clutter)])
        cov = np.tile([0.01 ** 2, 0.002 ** 2], (len(r), 1))
        obs = observation_array(r, phi, cov)
        hyps = identify_global(obs, B)
        t = best_of(lambda: identify_global(obs, B), 3)
        good = bool(hyps) and np.hypot(*(hyps[0].pose[:2] - truth[:2])) < 0.05
        print(f"{f'{M} beacons, {n_seen} seen + {n_clutter} clutter':42s} {t * 1e3:12.2f}  "
              f"{len(hyps)} hypothesis(es), best correct: {good}")


if __name__ == "__main__":
    main()
