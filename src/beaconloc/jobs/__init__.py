"""The commands' jobs: what each ``beaconloc`` command does, over the stages and the I/O.

- ``cli``: the typer application (``beaconloc ...``), argument checks and one-line errors;
- ``localize``: ``localize`` on a recording (single scans, prior, or EKF) and its config file;
- ``observations``: ``localize`` on an observations CSV (UWB, bearing-only);
- ``evaluate``: poses against ground truth (RMSE, NEES, figures);
- ``demo``, ``thesis``, ``layout``: the main job, the seed's experiments, a layout's accuracy map.

May import everything in beaconloc. Nothing imports jobs except ``cli`` and the top-level API
(``beaconloc.evaluate``).
"""
