"""``python -m beaconloc``: the same as the ``beaconloc`` command."""
from beaconloc.jobs.cli import main

main()
