"""Benchmark: one ``Localizer.localize`` call from Python, its fix terms (the variance factor and the
scan-skew model, beaconloc.pipeline.localizer's module docstring) computed by the compiled core
(``ScanLocalizer.localize_fix``, ``fix_terms.hpp``; the default) or by the Python reference
(``Localizer.terms_in_core = False``), in the same process.

    python -m bench.bench_localize_call [--scans 300] [--repeats 15]

Scans: bench_pipeline's scene (simtwo, robot-at-factory-lite + 10 clutter objects, random poses).
Two calls: no prior (``--tracker none``: the speed bound's skew) and the truth as the prior with a
velocity estimate (``--tracker prior``: deskewed, S_u = diag(1e-3, 1e-3)). Each figure is the best over
``--repeats`` rounds (interleaved) of the mean over ``--scans`` scans (the machine is shared: the best is
the least disturbed),
beside the bare compiled call (``ScanLocalizer.localize``, no terms) for reference.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from bench.bench_pipeline import make_scans
from beaconloc.model.scan import Scan
from beaconloc.pipeline.localizer import Localizer


def _best(fns: dict, n: int, repeats: int) -> dict:
    """Best mean time per call (us) of each fn(i) over i < n, the rounds of the fns interleaved (so that a
    shared machine's load falls on all of them alike)."""
    best = dict.fromkeys(fns, np.inf)
    for _ in range(repeats):
        for key, fn in fns.items():
            t0 = time.perf_counter()
            for i in range(n):
                fn(i)
            best[key] = min(best[key], (time.perf_counter() - t0) / n)
    return {k: v * 1e6 for k, v in best.items()}


def _switched(loc: Localizer, core: bool, call):
    def fn(i):
        loc.terms_in_core = core
        return call(i)
    return fn


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args(argv)
    lidar, m, truth, scans = make_scans(args.scans)
    loc = Localizer(m, lidar)
    one = [Scan.from_model(lidar, 0.0, scans[i]) for i in range(args.scans)]
    S_u = np.diag([1e-3, 1e-3])
    P = np.ascontiguousarray(loc.initial_prior_cov())
    calls = {"no prior (--tracker none)": lambda i: loc.localize(one[i]),
             "prior + velocity (--tracker prior)": lambda i: loc.localize(one[i], prior=truth[i], velocity=(0.3, 0.2),
                                                                          velocity_cov=S_u)}
    bare = {"no prior (--tracker none)": lambda i: loc._core.localize(scans[i], None, None, None),
            "prior + velocity (--tracker prior)": lambda i: loc._core.localize(scans[i], None, truth[i], P)}
    print(f"Localizer.localize per call (us, best of {args.repeats} x {args.scans} scans)")
    print(f"{'call':36s} {'terms in Python':>16s} {'terms in core':>14s} {'bare C++ call':>14s}")
    for name, fn in calls.items():
        t = _best({"py": _switched(loc, False, fn), "core": _switched(loc, True, fn), "bare": bare[name]},
                  args.scans, args.repeats)
        print(f"{name:36s} {t['py']:16.1f} {t['core']:14.1f} {t['bare']:14.1f}")
    loc.terms_in_core = True

if __name__ == "__main__":
    main()
