"""beaconloc: localize mobile robots from beacons.

Data flows one way: source -> scan -> detections -> associations -> pose -> sinks.
The compiled core lives in :mod:`beaconloc._core`; everything else is Python over it.
"""
from importlib.metadata import PackageNotFoundError, version as _pkg_version

from beaconloc import _core

try:
    __version__ = _pkg_version("beaconloc")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = _core.version()

__all__ = ["__version__", "core_version"]


def core_version() -> str:
    """Version string reported by the compiled C++ core."""
    return _core.version()
