# Robot@Factory Lite field (1.7 m x 1.2 m) with the thesis's four cylindrical beacons just outside
# the corners (B1..B4, radius 0.05 m). The layout is a rectangle: it has a 180-degree rotational
# symmetry, so a single scan cannot tell the robot's pose from its half-turned twin.
name: robot-at-factory-lite
beacons:
  - {id: 1, x: 0.90, y: 0.65, radius: 0.05}
  - {id: 2, x: -0.90, y: 0.65, radius: 0.05}
  - {id: 3, x: -0.90, y: -0.65, radius: 0.05}
  - {id: 4, x: 0.90, y: -0.65, radius: 0.05}
field: {x_min: -0.85, x_max: 0.85, y_min: -0.60, y_max: 0.60}
# The field's border (walls 0.15 m high in SimTwo's scene): optional scene objects, seen by the
# simulator only when asked (a LiDAR mounted above them does not see them).
walls:
  - [-0.85, -0.60, 0.85, -0.60]
  - [0.85, -0.60, 0.85, 0.60]
  - [0.85, 0.60, -0.85, 0.60]
  - [-0.85, 0.60, -0.85, -0.60]
