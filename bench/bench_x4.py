"""Decode a synthetic YDLIDAR X4 stream (default: 10 minutes at 7 Hz, 5 kHz) and report the speed-up
over real time, and over a plain per-packet numpy decoder of the same step run in the same process.

    python -m bench.bench_x4 [--minutes 10] [--chunk 4096] [--baseline-minutes 1]

Timed step: ``X4Parser.feed`` on serial-sized chunks (every packet checked and decoded, revolutions
assembled, angles interpolated and corrected) plus ``revolution_to_scan`` for every revolution.
Baseline: the same decoding written the plain way (find sync, ``np.frombuffer`` per packet, numpy
checksum and angle maths per packet, concatenate per revolution), without the batched revolution
assembly.  Single core (one Python thread).
"""
from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from beaconloc.live.x4 import PACKET_SYNC, X4Parser, revolution_to_scan, synth_stream


def baseline_decode(stream: bytes) -> int:
    """Plain per-packet numpy decoder; returns the number of revolutions."""
    i, n, revs = 0, len(stream), 0
    cur_a, cur_d = [], []
    started = False
    while True:
        j = stream.find(PACKET_SYNC, i)
        if j < 0 or j + 10 > n:
            break
        ct, lsn = stream[j + 2], stream[j + 3]
        fsa, lsa, cs = np.frombuffer(stream, "<u2", 3, j + 4).astype(np.int64)
        end = j + 10 + 2 * lsn
        if lsn == 0 or end > n:
            i = j + 2
            continue
        s = np.frombuffer(stream, "<u2", lsn, j + 10)
        x = 0x55AA ^ int(fsa) ^ int(lsa) ^ ((lsn << 8) | ct) ^ int(np.bitwise_xor.reduce(s))
        if x != int(cs):
            i = j + 2
            continue
        i = end
        d = s.astype(np.float64) / 4.0
        a0, a1 = (int(fsa) >> 1) / 64.0, (int(lsa) >> 1) / 64.0
        diff = (a1 - a0) % 360.0
        a = a0 + (np.arange(lsn) * diff / (lsn - 1) if lsn > 1 else np.zeros(1))
        with np.errstate(divide="ignore", invalid="ignore"):
            corr = np.where(d > 0, np.degrees(np.arctan(21.8 * (155.3 - d) / (155.3 * d))), 0.0)
        a = np.mod(a + corr, 360.0)
        if ct & 1:
            if started and cur_a:
                np.concatenate(cur_a), np.concatenate(cur_d)
                revs += 1
            started, cur_a, cur_d = True, [], []
        if started:
            cur_a.append(a)
            cur_d.append(d)
    return revs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--scan-hz", type=float, default=7.0)
    ap.add_argument("--chunk", type=int, default=4096, help="bytes per feed (a serial read)")
    ap.add_argument("--baseline-minutes", type=float, default=1.0)
    args = ap.parse_args(argv)

    n_rev = int(round(args.minutes * 60 * args.scan_hz))
    t = time.perf_counter()
    stream, packets = synth_stream(n_rev, scan_hz=args.scan_hz)
    t_gen = time.perf_counter() - t
    real_time = n_rev / args.scan_hz
    print(f"machine: {platform.machine()} {platform.python_implementation()} {platform.python_version()}")
    print(f"stream: {n_rev} revolutions ({real_time:.0f} s of X4 at {args.scan_hz} Hz), {len(packets)} packets, "
          f"{len(stream) / 1e6:.2f} MB (generated in {t_gen:.1f} s)")

    parser = X4Parser()
    t = time.perf_counter()
    revs = 0
    n_samples = 0
    for i in range(0, len(stream), args.chunk):
        for rev in parser.feed(stream[i:i + args.chunk], stamp=i / 12800.0):
            revolution_to_scan(rev)
            revs += 1
            n_samples += rev.n_samples
    t_ours = time.perf_counter() - t
    assert revs == n_rev and parser.counters.bad_packets == 0, parser.counters

    nb = max(1, int(round(args.baseline_minutes * 60 * args.scan_hz)))
    sub, _ = synth_stream(nb, scan_hz=args.scan_hz)
    t = time.perf_counter()
    nb_got = baseline_decode(sub)
    t_base = time.perf_counter() - t
    assert nb_got == nb
    t_ours_per_rev = t_ours / n_rev
    t_base_per_rev = t_base / nb

    print(f"decode+scan: {t_ours:.2f} s for {n_samples} samples = {n_samples / t_ours / 1e6:.2f} M samples/s, "
          f"{1e3 * t_ours_per_rev:.3f} ms/revolution")
    print(f"speed-up over real time: {real_time / t_ours:.0f}x (target >= 50x)")
    print(f"baseline (plain per-packet numpy, decode only, {nb} revolutions): "
          f"{1e3 * t_base_per_rev:.3f} ms/revolution; ratio baseline/ours = {t_base_per_rev / t_ours_per_rev:.2f}x")
    return 0 if real_time / t_ours >= 50 else 1


if __name__ == "__main__":
    raise SystemExit(main())
