"""The vocabulary every stage speaks, with no behaviour of its own beyond checks.

- ``maps``: the beacon map (:class:`Map`, beacons, field, walls, scene objects), ``load_map`` for the
  built-in maps and YAML files, ``check_initial_pose``;
- ``sensors``: the LiDAR model (fan, range limits, timing, ``T_base_laser``) and its range noise,
  the presets (``simtwo``, ``ydlidar-x4``, ``hokuyo-270``);
- ``scan``: one LiDAR scan (:class:`Scan`), range normalisation, a LiDAR model from a scan's geometry;
- ``epoch``: one epoch of beacon observations (range-only, bearing-only or both).

May import: numpy, yaml. Nothing else of beaconloc (not even the compiled core).
"""
