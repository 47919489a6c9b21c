"""beaconloc: localize mobile robots from beacons.

Data flows one way: source -> scan -> detections -> associations -> pose -> sinks. The public API::

    import beaconloc as bl
    m = bl.load_map("robot-at-factory-lite-asym5")          # a built-in map or a YAML file
    lidar = bl.lidar_preset("simtwo")                        # or bl.LidarModel(...)
    fix = bl.Localizer(m, lidar).localize(bl.Scan.from_model(lidar, 0.0, ranges))
    fix.status, fix.pose, fix.cov                            # "ok", T_map_base (x, y, theta), 3x3

    src = bl.read_recording("drive.mcap")                    # ROS 1/2 recording or Skoltech .npy
    tracker = bl.Tracker(m, bl.lidar_for(src.first), odometry=src.odometry(None))
    rows = [tracker.step(s) for s in src.scans()]            # one TrackRow per scan
    bl.evaluate("POSES.csv", "TRUTH.csv")                    # RMSE, NEES, status shares
    bl.solvers.solve_pose(...)                               # the solvers in their own right

Subpackages, by role (each one's docstring says what it may import):
``model`` (maps, LiDAR models, scans), ``io`` (recordings, CSV formats), ``pipeline`` (the stages and
their facades), ``sim`` (the simulator), ``live`` (X4, SimTwo), ``jobs`` (the commands).
The compiled core lives in :mod:`beaconloc._core`.
"""
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _pkg_version

from beaconloc import _core
from beaconloc.io.formats import PosesWriter, read_observations, read_poses, read_truth
from beaconloc.io.sources import ScanSource, SourceError, lidar_for, read_recording
from beaconloc.jobs.evaluate import EvaluationResult, evaluate
from beaconloc.model.epoch import Epoch
from beaconloc.model.maps import BUILTIN_MAPS, Map, MapError, load_map
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import LIDAR_PRESETS, LidarModel, RangeNoise, lidar_preset
from beaconloc.pipeline import solvers
from beaconloc.pipeline.localizer import Fix, Localizer, LocalizerSettings
from beaconloc.pipeline.observations import (
    EpochFix,
    MotionNoise,
    ObservationLocalizer,
    ObservationSettings,
    ObservationTracker,
    RobustSettings,
)
from beaconloc.pipeline.tracker import (
    TRACK_EXTRA_COLUMNS,
    Tracker,
    TrackerSettings,
    TrackRow,
    track_recording,
)

try:
    __version__ = _pkg_version("beaconloc")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = _core.version()

__all__ = [
    "__version__", "core_version",
    # model
    "Map", "MapError", "load_map", "BUILTIN_MAPS", "LidarModel", "RangeNoise", "lidar_preset", "LIDAR_PRESETS",
    "Scan", "Epoch",
    # io
    "read_recording", "ScanSource", "SourceError", "lidar_for", "PosesWriter", "read_poses", "read_truth",
    "read_observations",
    # pipeline
    "Localizer", "LocalizerSettings", "Fix", "Tracker", "TrackerSettings", "TrackRow", "track_recording",
    "TRACK_EXTRA_COLUMNS", "ObservationLocalizer", "ObservationSettings", "ObservationTracker", "EpochFix",
    "RobustSettings", "MotionNoise", "solvers",
    # evaluation
    "evaluate", "EvaluationResult",
]


def core_version() -> str:
    """Version string reported by the compiled C++ core."""
    return _core.version()
