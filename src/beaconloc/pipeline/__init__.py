"""The localization stages and their facades. Data flows one way:

    scan -> detect -> identify (no prior) / associate (with a prior) -> solvers -> localizer

- ``detect``: beacons in a scan (known-radius circle fits with covariance, clutter rejection);
- ``identify``: global identification with no prior (which detection is which beacon);
- ``associate``: gated joint association with a prior;
- ``solvers``: range-bearing Gauss-Newton, trilateration, ToTal and least-squares triangulation, GDOP;
- ``localizer``: the single-scan facade (:class:`Localizer`, :class:`Fix`) over the C++ pipeline;
- ``sides``: one scan localized on a group of maps (Eurobot's two sides);
- ``ekf``, ``deskew``, ``tracker``: tracking with odometry (:class:`Tracker`, ``track_recording``);
- ``observations``: range-only (UWB), bearing-only and mixed epochs, single-epoch and tracked;
  ``smoother``: the robust pose graph over a window of epochs that starts and recovers that tracker;
- ``intensity``: the intensity gate learned from a source's scans (retro-reflectors);
- ``bounds``: the Cramer-Rao bound; ``seed_method``: the 2023 thesis's method, the baseline.

May import: ``beaconloc._core`` and ``beaconloc.model``. Never ``io``, ``sim``, ``live`` or ``jobs``:
the stages take arrays and model objects, not files.
"""
