"""Plain-numpy measurement simulator for the solver/identify tests (independent of the core)."""
import numpy as np


def compose(a, b):
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def predict(T_map_base, T_base_laser, beacons_xy):
    """Exact ranges and bearings (laser frame) of beacons (N, 2)."""
    L = compose(np.asarray(T_map_base, float), np.asarray(T_base_laser, float))
    d = np.asarray(beacons_xy, float) - L[:2]
    r = np.hypot(d[:, 0], d[:, 1])
    phi = np.arctan2(d[:, 1], d[:, 0]) - L[2]
    return r, np.arctan2(np.sin(phi), np.cos(phi))


def simulate(T_map_base, T_base_laser, beacons_xy, sr, sp, rng=None):
    r, phi = predict(T_map_base, T_base_laser, beacons_xy)
    if rng is not None:
        r = r + sr * rng.standard_normal(r.shape)
        phi = phi + sp * rng.standard_normal(phi.shape)
    cov = np.zeros((len(r), 2, 2))
    cov[:, 0, 0] = sr ** 2
    cov[:, 1, 1] = sp ** 2
    return r, phi, cov


RECT = np.array([[0.90, 0.65], [-0.90, 0.65], [-0.90, -0.65], [0.90, -0.65]])
ASYM5 = np.vstack([RECT, [[0.35, 0.65]]])


def ang_diff(a, b):
    return np.abs(np.arctan2(np.sin(a - b), np.cos(a - b)))
