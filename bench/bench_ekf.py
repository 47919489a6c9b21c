"""EKF step benchmark: one predict (wheel arcs) + one gated joint update with 4 beacons.

Compares the C++ core (batch call ``Ekf.run_arcs``: the whole sequence in one call, loop in C++) with a
plain-numpy EKF doing the same step (same model, stacked joint update), measured in the same run.

    python -m bench.bench_ekf [--steps 20000] [--numpy-steps 2000]
"""
from __future__ import annotations

import argparse
import os
import platform
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # single core
    os.environ.setdefault(_v, "1")

import numpy as np

from beaconloc.pipeline.ekf import DiffDrive, Ekf, OdometryNoise

BEACONS = np.array([[-0.9, -0.65], [0.9, -0.65], [0.9, 0.65], [-0.9, 0.65]])
MOUNT = np.array([0.05, 0.0, 0.0])


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def numpy_predict_arcs(x, P, dl, dr, b, k_left, k_right, var_floor=0.0):
    """Plain-numpy midpoint prediction with F, G and Q = diag(k_l |d_l| + f, k_r |d_r| + f)."""
    d, dth = 0.5 * (dl + dr), (dr - dl) / b
    a = x[2] + 0.5 * dth
    c, s = np.cos(a), np.sin(a)
    F = np.array([[1, 0, -d * s], [0, 1, d * c], [0, 0, 1.0]])
    k = 0.5 * d / b
    G = np.array([[0.5 * c + k * s, 0.5 * c - k * s], [0.5 * s - k * c, 0.5 * s + k * c], [-1 / b, 1 / b]])
    Q = np.diag([k_left * abs(dl) + var_floor, k_right * abs(dr) + var_floor])
    xn = np.array([x[0] + d * c, x[1] + d * s, _wrap(x[2] + dth)])
    return xn, F @ P @ F.T + G @ Q @ G.T


def numpy_update(x, P, obs, landmarks, mount, gate2):
    """Plain-numpy gated joint update with range+bearing observations (rows: r, phi, vr, crb, vb).
    Gates each observation alone at the 2-dof threshold gate2, then one stacked update (Joseph form)."""
    c, s = np.cos(x[2]), np.sin(x[2])
    Rl = np.array([c * mount[0] - s * mount[1], s * mount[0] + c * mount[1]])
    j = np.array([-Rl[1], Rl[0]])
    D = landmarks - (x[:2] + Rl)
    r = np.hypot(D[:, 0], D[:, 1])
    cp, sp = D[:, 0] / r, D[:, 1] / r
    phi = _wrap(np.arctan2(D[:, 1], D[:, 0]) - x[2] - mount[2])
    n = len(obs)
    H = np.zeros((n, 2, 3))
    H[:, 0, 0], H[:, 0, 1], H[:, 0, 2] = -cp, -sp, -(cp * j[0] + sp * j[1])
    H[:, 1, 0], H[:, 1, 1], H[:, 1, 2] = sp / r, -cp / r, (sp * j[0] - cp * j[1]) / r - 1
    nu = np.stack([obs[:, 0] - r, _wrap(obs[:, 1] - phi)], axis=1)
    R = np.zeros((n, 2, 2))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = obs[:, 2], obs[:, 3], obs[:, 3], obs[:, 4]
    S = H @ P @ H.transpose(0, 2, 1) + R
    nis = np.einsum("ni,ni->n", nu, np.linalg.solve(S, nu[..., None])[..., 0])
    ok = nis <= gate2
    if not ok.any():
        return x, P, nis, ok
    Hs = H[ok].reshape(-1, 3)
    nus = nu[ok].reshape(-1)
    m = Hs.shape[0]
    Rs = np.zeros((m, m))
    for i, Ri in enumerate(R[ok]):
        Rs[2 * i:2 * i + 2, 2 * i:2 * i + 2] = Ri
    Ss = Hs @ P @ Hs.T + Rs
    K = np.linalg.solve(Ss, Hs @ P).T
    A = np.eye(3) - K @ Hs
    xn = x + K @ nus
    xn[2] = _wrap(xn[2])
    return xn, A @ P @ A.T + K @ Rs @ K.T, nis, ok


def make_sequence(steps: int, seed: int = 1, k: float = 2e-4, sigma: float = 0.01):
    """A wobbly circle with wheel-arc noise and 4 range-bearing observations per step."""
    rng = np.random.default_rng(seed)
    robot = DiffDrive()
    truth = np.array([0.0, -0.3, 0.0])
    arcs = np.empty((steps, 2))
    obs = np.empty((steps, 4, 5))
    for i in range(steps):
        dl, dr = 0.008 + 0.002 * np.sin(0.03 * i), 0.0105
        d, dth = 0.5 * (dl + dr), (dr - dl) / robot.wheel_base
        a = truth[2] + 0.5 * dth
        truth = np.array([truth[0] + d * np.cos(a), truth[1] + d * np.sin(a), _wrap(truth[2] + dth)])
        arcs[i] = [dl + np.sqrt(k * dl) * rng.standard_normal(), dr + np.sqrt(k * dr) * rng.standard_normal()]
        c, s = np.cos(truth[2]), np.sin(truth[2])
        t_l = truth[:2] + [c * MOUNT[0] - s * MOUNT[1], s * MOUNT[0] + c * MOUNT[1]]
        D = BEACONS - t_l
        obs[i, :, 0] = np.hypot(D[:, 0], D[:, 1]) + sigma * rng.standard_normal(4)
        obs[i, :, 1] = _wrap(np.arctan2(D[:, 1], D[:, 0]) - truth[2] - MOUNT[2] + sigma * rng.standard_normal(4))
        obs[i, :, 2], obs[i, :, 3], obs[i, :, 4] = sigma ** 2, 0.0, sigma ** 2
    return arcs, obs, np.broadcast_to(BEACONS, (steps, 4, 2)).copy()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--numpy-steps", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    arcs, obs, lms = make_sequence(max(args.steps, args.numpy_steps))
    x0, P0 = np.array([0.0, -0.3, 0.0]), np.diag([4e-4, 4e-4, 4e-4])
    noise = OdometryNoise(2e-4, 2e-4, 0.0)
    b = DiffDrive().wheel_base

    best_cpp = np.inf
    for _ in range(args.repeat):
        ekf = Ekf(x0, P0, odometry_noise=noise)
        t0 = time.perf_counter()
        poses = ekf.run_arcs(arcs[:args.steps], obs[:args.steps], lms[:args.steps], MOUNT, 9.21)[0]
        best_cpp = min(best_cpp, (time.perf_counter() - t0) / args.steps)

    best_np = np.inf
    for _ in range(args.repeat):
        x, P = x0.copy(), P0.copy()
        t0 = time.perf_counter()
        for i in range(args.numpy_steps):
            x, P = numpy_predict_arcs(x, P, arcs[i, 0], arcs[i, 1], b, 2e-4, 2e-4)
            x, P, _, _ = numpy_update(x, P, obs[i], lms[i], MOUNT, 9.21)
        best_np = min(best_np, (time.perf_counter() - t0) / args.numpy_steps)
    # Same answer (the numpy run covers the first numpy_steps steps).
    n = min(args.steps, args.numpy_steps)
    x_ref = x0.copy(); P_ref = P0.copy()
    for i in range(n):
        x_ref, P_ref = numpy_predict_arcs(x_ref, P_ref, arcs[i, 0], arcs[i, 1], b, 2e-4, 2e-4)
        x_ref, P_ref, _, _ = numpy_update(x_ref, P_ref, obs[i], lms[i], MOUNT, 9.21)
    diff = np.max(np.abs(poses[n - 1] - x_ref))

    # Per-call Python overhead (one predict + one update through the Python wrapper).
    ekf = Ekf(x0, P0, odometry_noise=noise)
    m = min(2000, args.steps)
    t0 = time.perf_counter()
    for i in range(m):
        ekf.predict_arcs(arcs[i, 0], arcs[i, 1])
        ekf.update(obs[i], lms[i], MOUNT, 9.21)
    per_call = (time.perf_counter() - t0) / m

    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, single core")
    print("EKF step = predict_arcs + gated joint update with 4 range-bearing beacons")
    print(f"  C++ batch (run_arcs, {args.steps} steps):   {best_cpp * 1e6:8.3f} us/step")
    print(f"  numpy     ({args.numpy_steps} steps):        {best_np * 1e6:8.3f} us/step")
    print(f"  ratio numpy / C++:                      {best_np / best_cpp:8.1f} x")
    print(f"  Python wrapper per step (2 calls):      {per_call * 1e6:8.3f} us/step")
    print(f"  max |pose C++ - pose numpy| after {n} steps: {diff:.2e}")


if __name__ == "__main__":
    main()
