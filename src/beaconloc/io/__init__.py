"""Reading and writing what the pipeline consumes and produces.

- ``sources``: ``read_recording(path)``, the one reader of scan sources (ROS 2 bag folder, .mcap, .db3,
  ROS 1 .bag, Skoltech .npy) and the LiDAR model that fits them;
- ``recording``: ROS 1/2 recordings (LaserScan, Odometry, ground truth) read and written through rosbags;
- ``formats``: the CSV contract (POSES.csv, TRUTH.csv, odometry, observations);
- ``skoltech``: the Skoltech Eurobot 2018 Hokuyo arrays;
- ``tf``: a planar transform buffer over a recording's ``/tf`` and ``/tf_static`` (the laser mount, the
  odometry from odom -> base).

May import: ``beaconloc.model``. Never the pipeline, the simulator, live devices or jobs.
"""
