import subprocess
import sys

from beaconloc import _core


def test_version_proves_core_loads():
    out = subprocess.run([sys.executable, "-m", "beaconloc.jobs.cli", "--version"], capture_output=True,
                         text=True, check=True).stdout
    assert out.startswith("beaconloc ") and f"core {_core.version()}" in out
    assert _core.simd_paths() in out


def test_simd_portable_from_the_environment():
    """BEACONLOC_SIMD=portable keeps the core to its SSE2 / scalar paths, and the fixes agree with the
    default paths' to rounding (the AVX2 paths differ by FMA rounding only)."""
    import json
    import os

    code = "\n".join([
        "import json, math, numpy as np",
        "from beaconloc import _core",
        "from beaconloc.pipeline.localizer import Localizer",
        "from beaconloc.model.maps import Cylinder, load_map",
        "from beaconloc.model.sensors import lidar_preset",
        "from beaconloc.sim.simulator import World, simulate_scan",
        "m, lidar = load_map('robot-at-factory-lite'), lidar_preset('simtwo')",
        "world = World.from_map(m, clutter=[Cylinder(0.3, -0.3, 0.03), Cylinder(-0.45, 0.25, 0.08)])",
        "rng = np.random.default_rng(3)",
        "scans = [simulate_scan(world, lidar, np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.1),",
        "         rng.uniform(-math.pi, math.pi)]), rng=rng)[0].ranges for _ in range(40)]",
        "res = Localizer(m, lidar).localize_batch(np.array(scans))",
        "print(json.dumps({'simd': _core.simd_paths(), 'pose': np.asarray(res['pose']).tolist(),",
        "                  'status': [str(x) for x in res['status']]}))",
    ])
    runs = {}
    for mode in ("portable", None):
        env = dict(os.environ)
        env.pop("BEACONLOC_SIMD", None)
        if mode:
            env["BEACONLOC_SIMD"] = mode
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
        runs[mode] = json.loads(out.stdout)
    assert runs["portable"]["simd"] == "portable"
    assert runs[None]["simd"] in ("avx2+fma", "portable")
    assert runs[None]["status"] == runs["portable"]["status"]
    import numpy as np
    a, b = np.array(runs[None]["pose"], dtype=float), np.array(runs["portable"]["pose"], dtype=float)
    ok = np.isfinite(a).all(axis=1)
    assert ok.sum() >= 20
    # the rectangle's ambiguous fixes may list either twin first: mirrored through the field's centre
    d = np.minimum(np.hypot(*(a[ok, :2] - b[ok, :2]).T), np.hypot(*(a[ok, :2] + b[ok, :2]).T))
    assert d.max() < 1e-9
