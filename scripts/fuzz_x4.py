"""Long fuzz run of the YDLIDAR X4 parser: random byte strings and mutated valid streams, fed in random
chunks; checks after every feed that nothing raised, buffers stay bounded and every emitted
revolution is sane.  Deterministic for a given seed.

    python scripts/fuzz_x4.py 1000000 [--seed 0]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from beaconloc.live.x4 import (
    MAX_PACKET_LEN,
    X4Parser,
    encode_packet,
    revolution_to_scan,
    synth_stream,
)

MAX_REV = 4096


def check(parser: X4Parser, revs) -> None:
    assert parser.buffered_bytes <= MAX_PACKET_LEN, parser.buffered_bytes
    assert parser.pending_samples <= MAX_REV, parser.pending_samples
    for r in revs:
        assert 0 < r.n_samples <= MAX_REV
        assert np.all((r.angle_deg >= 0) & (r.angle_deg < 360)), "angle out of [0, 360)"
        assert np.all(r.distance_mm >= 0)
        s = revolution_to_scan(r)
        assert s.n_rays == 720 and not np.any(s.ranges < 0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("count", type=int, help="number of fuzz inputs (e.g. 1000000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-len", type=int, default=300, help="longest input in bytes")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    clean, packets = synth_stream(3)
    clean_arr = np.frombuffer(clean, np.uint8)
    # valid fragments to splice: packets (incl. zero packets) and the sync word
    pieces = packets[:60] + [encode_packet(0.0, 0.0, [0.0], zero=True), b"\xaa\x55", b"\xaa"]
    parser = X4Parser(max_revolution_samples=MAX_REV)
    t0 = time.perf_counter()
    totals = dict(revolutions=0, good=0, bad=0, bytes=0)
    for k in range(args.count):
        if k % 1000 == 0:  # fresh parser now and then; carry state across inputs otherwise
            c = parser.counters
            totals["good"] += c.good_packets
            totals["bad"] += c.bad_packets
            parser = X4Parser(max_revolution_samples=MAX_REV)
        mode = k % 3
        n = int(rng.integers(0, args.max_len))
        if mode == 0:  # random bytes
            data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        elif mode == 1:  # a slice of the clean stream with a few byte edits
            a = int(rng.integers(0, clean_arr.size - n)) if n < clean_arr.size else 0
            b = bytearray(clean_arr[a:a + n].tobytes())
            for _ in range(int(rng.integers(0, 4))):
                if b:
                    b[int(rng.integers(0, len(b)))] = int(rng.integers(0, 256))
            data = bytes(b)
        else:  # valid packets spliced with random bytes
            parts = []
            for _ in range(int(rng.integers(1, 4))):
                parts.append(pieces[int(rng.integers(0, len(pieces)))])
                parts.append(rng.integers(0, 256, int(rng.integers(0, 12)), dtype=np.uint8).tobytes())
            data = b"".join(parts)
        totals["bytes"] += len(data)
        cut = int(rng.integers(0, len(data) + 1))
        try:
            for part in (data[:cut], data[cut:]):
                revs = parser.feed(part)
                totals["revolutions"] += len(revs)
                check(parser, revs)
        except Exception as exc:  # report the failing input and stop
            print(f"FAIL at input {k}: {exc!r}\ninput hex: {data.hex()}", file=sys.stderr)
            return 1
    c = parser.counters
    totals["good"] += c.good_packets
    totals["bad"] += c.bad_packets
    dt = time.perf_counter() - t0
    print(f"{args.count} inputs, {totals['bytes'] / 1e6:.1f} MB in {dt:.1f} s: no exception, buffers bounded; "
          f"{totals['good']} good packets, {totals['bad']} bad packets, {totals['revolutions']} revolutions")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
