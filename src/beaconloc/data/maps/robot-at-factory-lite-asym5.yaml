# Robot@Factory Lite field with the thesis's four corner beacons and a fifth one on the top side,
# off-centre: no rotation maps the layout onto itself, so one scan identifies every beacon.
name: robot-at-factory-lite-asym5
beacons:
  - {id: 1, x: 0.90, y: 0.65, radius: 0.05}
  - {id: 2, x: -0.90, y: 0.65, radius: 0.05}
  - {id: 3, x: -0.90, y: -0.65, radius: 0.05}
  - {id: 4, x: 0.90, y: -0.65, radius: 0.05}
  - {id: 5, x: 0.35, y: 0.65, radius: 0.05}
field: {x_min: -0.85, x_max: 0.85, y_min: -0.60, y_max: 0.60}
walls:
  - [-0.85, -0.60, 0.85, -0.60]
  - [0.85, -0.60, 0.85, 0.60]
  - [0.85, 0.60, -0.85, 0.60]
  - [-0.85, 0.60, -0.85, -0.60]
