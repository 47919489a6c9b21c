"""Devices and bridges that run in real time.

- ``x4``: the YDLIDAR X4 serial protocol, driver and emulator;
- ``simtwo``: SimTwo's UDP packets (parse, encode, replay client) and the bridge socket;
- ``run``: the live loops behind ``beaconloc simtwo`` and ``beaconloc x4`` (the localizer or EKF per
  sweep, POSES.csv, the status line) and simulated sweeps for a replay without SimTwo.

May import: ``beaconloc.model``, ``beaconloc.io``, ``beaconloc.pipeline`` and ``beaconloc.sim`` (the
simulated sweeps). Never ``jobs``.
"""
