"""The simulator: worlds, robots and scenarios that make scans with known truth.

- ``simulator``: exact 2-D ray casting of beacons, walls and clutter (:class:`World`);
- ``robot``: a differential-drive robot with encoder quantisation and odometry errors;
- ``scenarios``: static poses, figure eight, random waypoints, a CSV path;
- ``simulate``: the ``simulate`` command's body: a drive written as a ROS 2 recording and TRUTH.csv.

May import: ``beaconloc._core``, ``beaconloc.model`` and ``beaconloc.io`` (to write recordings).
Never the pipeline: a simulation does not know how it will be localized.
"""
