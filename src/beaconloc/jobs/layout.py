"""Layout study: how well a beacon layout localizes the robot across the field.

For every cell centre (x, y) of a grid over the map's field and every heading of a set, the
Cramer-Rao bound of the pose from one scan's beacon rays (beaconloc.pipeline.bounds) gives the best
achievable position RMSE sqrt(J^-1_xx + J^-1_yy) and heading RMSE sqrt(J^-1_thth); the grid value
is the worst (max) over headings. Where global identification is ambiguous (several poses explain
the detections: a symmetric layout), the cell is flagged with the number of hypotheses.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from beaconloc.model.maps import Map
from beaconloc.model.sensors import LidarModel
from beaconloc.pipeline.bounds import ray_crlb


@dataclass
class LayoutStudy:
    xs: np.ndarray            # (nx,) cell centres
    ys: np.ndarray            # (ny,)
    headings: np.ndarray      # (nh,) rad
    pos_rmse: np.ndarray      # (ny, nx) worst-over-headings CRLB position RMSE (m); inf = not observable
    theta_rmse: np.ndarray    # (ny, nx) worst-over-headings CRLB heading RMSE (rad)
    n_hypotheses: np.ndarray  # (ny, nx) max over headings of global-identification hypotheses (0 = not computed)
    inside: np.ndarray        # (ny, nx) cell centre inside the field


def study_bounds(m: Map) -> tuple:
    """(x0, x1, y0, y1) the study covers: the map's field, else its beacons' bounding box."""
    return m.field.bounds if m.field is not None else m.bounds()


def grid_shape(m: Map, step: float) -> tuple:
    """(n_x, n_y): the cell centres x0 + step/2, x0 + 3 step/2, ... below x1 (and in y) that
    study_layout evaluates, counted without building the grid (np.arange's length)."""
    x0, x1, y0, y1 = study_bounds(m)
    return tuple(max(0, math.ceil((hi - lo - step / 2) / step)) for lo, hi in ((x0, x1), (y0, y1)))


def study_layout(m: Map, lidar: LidarModel, step: float = 0.05, n_headings: int = 8,
                 identify=None) -> LayoutStudy:
    """Grid study of ``m`` seen by ``lidar``. ``identify(pose) -> number of hypotheses`` (optional)
    flags ambiguous cells."""
    x0, x1, y0, y1 = study_bounds(m)
    xs = np.arange(x0 + step / 2, x1, step)
    ys = np.arange(y0 + step / 2, y1, step)
    heads = np.arange(n_headings) * 2 * np.pi / n_headings
    pos = np.full((ys.size, xs.size), np.nan)
    th = np.full((ys.size, xs.size), np.nan)
    nh = np.zeros((ys.size, xs.size), int)
    inside = np.ones((ys.size, xs.size), bool)
    bxy, rad = m.beacon_xy, m.beacon_radii
    for iy, y in enumerate(ys):
        for ix, x in enumerate(xs):
            if m.field is not None and not m.field.contains(x, y):
                inside[iy, ix] = False
                continue
            worst_p = worst_t = 0.0
            for h in heads:
                b = ray_crlb((x, y, h), lidar, bxy, rad)
                worst_p = max(worst_p, b.pos_rmse)
                worst_t = max(worst_t, b.theta_rmse)
                if identify is not None:
                    nh[iy, ix] = max(nh[iy, ix], identify((x, y, h)))
            pos[iy, ix], th[iy, ix] = worst_p, worst_t
    return LayoutStudy(xs, ys, heads, pos, th, nh, inside)


def write_layout_csv(study: LayoutStudy, path: Path) -> None:
    """CSV: x,y,crlb_pos,crlb_theta,n_hypotheses (one row per cell inside the field)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["x", "y", "crlb_pos", "crlb_theta", "n_hypotheses"])
        for iy, y in enumerate(study.ys):
            for ix, x in enumerate(study.xs):
                if study.inside[iy, ix]:
                    w.writerow([f"{x:.4f}", f"{y:.4f}", f"{study.pos_rmse[iy, ix]:.6g}",
                                f"{study.theta_rmse[iy, ix]:.6g}", int(study.n_hypotheses[iy, ix])])


def plot_layout(study: LayoutStudy, m: Map, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), constrained_layout=True)
    ext = [study.xs[0] - (study.xs[1] - study.xs[0]) / 2 if study.xs.size > 1 else study.xs[0] - 0.05,
           study.xs[-1] + (study.xs[1] - study.xs[0]) / 2 if study.xs.size > 1 else study.xs[0] + 0.05,
           study.ys[0] - (study.ys[1] - study.ys[0]) / 2 if study.ys.size > 1 else study.ys[0] - 0.05,
           study.ys[-1] + (study.ys[1] - study.ys[0]) / 2 if study.ys.size > 1 else study.ys[0] + 0.05]
    for ax, data, label in ((axes[0], study.pos_rmse * 1000, "CRLB position RMSE (mm), worst heading"),
                            (axes[1], np.degrees(study.theta_rmse), "CRLB heading RMSE (deg), worst heading")):
        finite = np.where(np.isfinite(data), data, np.nan)
        im = ax.imshow(finite, origin="lower", extent=ext, cmap="viridis", aspect="equal")
        fig.colorbar(im, ax=ax, label=label)
        amb = (study.n_hypotheses > 1) & study.inside
        if amb.any():
            yy, xx = np.nonzero(amb)
            ax.scatter(study.xs[xx], study.ys[yy], s=3, c="red", marker=".", alpha=0.6,
                       label=f"ambiguous ({amb.sum()} of {study.inside.sum()} cells, up to "
                             f"{study.n_hypotheses.max()} poses)")
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), fontsize=8)
        bxy = m.beacon_xy
        ax.scatter(bxy[:, 0], bxy[:, 1], s=60, c="orange", edgecolors="k", label="beacons", zorder=3)
        for b in m.beacons:
            ax.annotate(str(b.id), (b.x, b.y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        if m.field is not None:
            p = np.vstack([m.field.polygon, m.field.polygon[:1]])
            ax.plot(p[:, 0], p[:, 1], "k-", lw=1)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"{m.name}: {label.split(',')[0]}")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def ambiguity_counter(m: Map, lidar: LidarModel):
    """A function pose -> number of global-identification hypotheses for a noise-free scan from that
    pose (beacons only), for :func:`study_layout`."""
    from beaconloc.model.scan import Scan
    from beaconloc.model.sensors import RangeNoise
    from beaconloc.pipeline.localizer import Localizer
    from beaconloc.sim.simulator import World

    clean = lidar.with_(noise=RangeNoise())
    world = World.from_map(m)
    loc = Localizer(m, clean)

    def count(pose) -> int:
        r, _ = world.cast_scans(np.asarray(pose, float)[None], clean)
        fix = loc.localize(Scan.from_model(clean, 0.0, r[0]))
        return fix.n_hypotheses if fix.has_pose else 0

    return count
