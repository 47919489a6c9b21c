import subprocess
import sys

from beaconloc import _core


def test_version_proves_core_loads():
    out = subprocess.run([sys.executable, "-m", "beaconloc.cli", "--version"], capture_output=True,
                         text=True, check=True).stdout
    assert out.startswith("beaconloc ") and f"core {_core.version()}" in out
