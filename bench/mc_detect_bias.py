"""Monte-Carlo of the detector's bias: the fitted centre's range and bearing against the truth.

    python -m bench.mc_detect_bias [--trials 4000] [--ranges 1,2,3,4,6,8,10,13,16,20,25,30]

One cylinder of radius R = 4 cm seen by the ``hokuyo-270`` fan (0.25 deg rays, sigma = 1 cm), cast by
the core's ray caster (``World.cast_scans``) and detected by ``detect_batch`` (``DetectorConfig.for_lidar``
with ``min_points = 2``, so that every range that puts two rays on the cylinder gives detections). In
each trial the cylinder sits at range D (the centre's true range) on a random bearing, so the rays fall
on it at a uniformly random phase. Four scenes:

- ``bare``     the cylinder alone, no intensity gate;
- ``gated``    the same with the intensity gate (``min_intensity = min_ray_intensity = 4000``: beacon
               rays N(9000, 300), others N(800, 100), as the simulator draws them);
- ``wall``     a wall 2 cm behind the cylinder's back (perpendicular to the beam), no gate: edge rays
               that miss the cylinder hit the wall at about D + R + 2 cm and may join the run;
- ``wall+gate`` the wall and the gate (the wall's rays dropped before segmentation).

Symbols: e_r = r_hat - D (m), e_phi = phi_hat - phi (rad; reported as the lateral error D e_phi in mm);
n = the detection's rays. Reported per range: the detection rate, the mean n, mean e_r and its
standard error, mean lateral error, and the second-order (Box 1971) bias of a nonlinear least-squares
fit predicted at the truth for the same rays:

    b = -1/2 Sigma J^T W d,  d_k = tr(Hess_k Sigma) = kappa_k v_k^T Sigma v_k,  kappa_k = R^2 / s_k^3,
    Sigma = (J^T W J)^-1, J_k = d rho_k / d c, s_k = sqrt((u_k.c)^2 - |c|^2 + R^2), v_k across ray k

(range part b.c / |c|, averaged over the trials). The detector runs with its bias correction
(``DetectorConfig.bias_correction``); ``--compare`` runs it twice, off and on, in the same minutes.
"""
from __future__ import annotations

import argparse
import math

import numpy as np

from beaconloc.model.sensors import RangeNoise, lidar_preset
from beaconloc.pipeline.detect import DetectorConfig, detect_batch
from beaconloc.sim.simulator import World, measure

R = 0.04
SIGMA = 0.01
HALF_FAN = 60          # rays each side of the fan's centre (the cylinder spans <= 19 rays at 1 m)
SCENES = ("bare", "gated", "wall", "wall+gate")
GATE = 4000.0


def fan():
    """The hokuyo-270's rays restricted to 2 HALF_FAN + 1 around 0 (same spacing and noise)."""
    full = lidar_preset("hokuyo-270").with_(noise=RangeNoise(constant=SIGMA))
    inc = full.angle_increment
    return full.with_(n_rays=2 * HALF_FAN + 1, angle_min=-HALF_FAN * inc)


def box_bias(D: float, phi: float, angles: np.ndarray, hit: np.ndarray) -> tuple[float, float]:
    """Box's second-order bias (range m, lateral m) of the known-radius fit at the true centre
    c = D (cos phi, sin phi) for the rays ``angles[hit]`` (each with sigma SIGMA)."""
    c = D * np.array([math.cos(phi), math.sin(phi)])
    a_ = angles[hit]
    u = np.column_stack([np.cos(a_), np.sin(a_)])
    a = u @ c
    disc = a * a - c @ c + R * R
    s = np.sqrt(np.maximum(disc, (0.05 * R) ** 2))
    J = u - (a[:, None] * u - c[None, :]) / s[:, None]
    w = 1.0 / SIGMA ** 2
    H = w * J.T @ J
    if not np.linalg.det(H) > 0:
        return math.nan, math.nan
    S = np.linalg.inv(H)
    v = np.column_stack([-u[:, 1], u[:, 0]])
    d = R * R / s ** 3 * np.einsum("ki,ij,kj->k", v, S, v)
    b = -0.5 * S @ (w * J.T @ d)
    er = c / D
    return float(b @ er), float(b @ np.array([-er[1], er[0]]))


def run_scene(scene: str, D: float, trials: int, rng: np.random.Generator, bias_correction=None) -> dict:
    """Detections of one scene at true range D over ``trials`` random bearings."""
    lidar = fan()
    inc = lidar.angle_increment
    phis = rng.uniform(-0.5 * inc, 0.5 * inc, trials)
    wall = scene.startswith("wall")
    gated = scene.endswith("gate")
    # the robot at the origin turned by -phi, the cylinder on the x axis: same as a cylinder at bearing phi
    circles = np.array([[D, 0.0, R, 0]])
    segments = np.array([[D + R + 0.02, -1.0, D + R + 0.02, 1.0, -1]]) if wall else np.zeros((0, 5))
    world = World(circles, segments, np.array(["B"]))
    poses = np.column_stack([np.zeros(trials), np.zeros(trials), -phis])
    true_r, tags = world.cast_scans(poses, lidar)
    z, inten, _ = measure(lidar, true_r, tags, rng)
    cfg = DetectorConfig.for_lidar(lidar, R, min_intensity=GATE if gated else 0.0)
    cfg.min_points = 2
    cfg.bias_correction = True if bias_correction is None else bool(bias_correction)
    det = detect_batch(z, lidar.angles(), intensities=inten if gated else None, config=cfg)
    # the detection nearest the truth in each scan (within 10 cm): the cylinder's
    er, el, npts = np.full(trials, np.nan), np.full(trials, np.nan), np.zeros(trials, int)
    for k in range(len(det)):
        s = det.scan_index[k]
        e = det.range[k] - D
        lat = D * (det.bearing[k] - phis[s])
        if abs(e) < 0.1 and abs(lat) < 0.1 and not (abs(e) >= abs(er[s])):
            er[s], el[s], npts[s] = e, lat, det.n_points[k]
    ok = np.isfinite(er)
    theory_r, theory_l = [], []
    for t in np.flatnonzero(ok)[:400]:
        hit = tags[t] == 0
        if hit.sum() >= 2:
            br, bl = box_bias(D, phis[t], lidar.angles(), hit)
            theory_r.append(br)
            theory_l.append(bl)
    n_ok = int(ok.sum())
    return dict(scene=scene, D=D, rate=n_ok / trials, n=float(npts[ok].mean()) if n_ok else math.nan,
                er=float(er[ok].mean()) if n_ok else math.nan,
                se=float(er[ok].std() / math.sqrt(n_ok)) if n_ok > 1 else math.nan,
                sd=float(er[ok].std()) if n_ok > 1 else math.nan,
                el=float(el[ok].mean()) if n_ok else math.nan,
                sel=float(el[ok].std() / math.sqrt(n_ok)) if n_ok > 1 else math.nan,
                box=float(np.nanmean(theory_r)) if theory_r else math.nan,
                boxl=float(np.nanmean(theory_l)) if theory_l else math.nan,
                er_by_n={int(m): (float(er[ok & (npts == m)].mean()), int((ok & (npts == m)).sum()))
                         for m in np.unique(npts[ok])})


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=4000)
    p.add_argument("--ranges", default="1,2,3,4,6,8,10,13,16,20,25,30")
    p.add_argument("--scenes", default=",".join(SCENES))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--compare", action="store_true", help="the detector with its bias correction off, then on")
    p.add_argument("--by-n", action="store_true", help="also the mean range error per number of rays")
    a = p.parse_args(argv)
    ranges = [float(v) for v in a.ranges.split(",")]
    modes = (False, True) if a.compare else (None,)
    print(f"R = {R * 1e3:.0f} mm, sigma = {SIGMA * 1e3:.0f} mm, 0.25 deg rays, {a.trials} trials per range; "
          f"sigma^2 / 2R = {SIGMA ** 2 / (2 * R) * 1e3:.2f} mm")
    print(f"{'scene':10s} {'corr':>5s} {'D m':>5s} {'det %':>6s} {'rays':>5s} {'e_r mm':>8s} {'+-':>5s} "
          f"{'sd mm':>6s} {'Box mm':>7s} {'lat mm':>7s} {'+-':>5s} {'Box lat':>7s}")
    for scene in a.scenes.split(","):
        for mode in modes:
            rng = np.random.default_rng(a.seed)
            for D in ranges:
                r = run_scene(scene, D, a.trials, rng, mode)
                tag = "-" if mode is None else ("on" if mode else "off")
                print(f"{scene:10s} {tag:>5s} {D:5.1f} {100 * r['rate']:6.1f} {r['n']:5.1f} {1e3 * r['er']:8.2f} "
                      f"{1e3 * r['se']:5.2f} {1e3 * r['sd']:6.2f} {1e3 * r['box']:7.2f} {1e3 * r['el']:7.2f} "
                      f"{1e3 * r['sel']:5.2f} {1e3 * r['boxl']:7.2f}")
                if a.by_n:
                    print("           by rays: " + ", ".join(f"{m}: {1e3 * e:.2f} mm ({c})"
                                                       for m, (e, c) in r["er_by_n"].items() if c >= 30))


if __name__ == "__main__":
    main()
