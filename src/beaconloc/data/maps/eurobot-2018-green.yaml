# Eurobot 2018 field (3 m x 2 m, origin at a field corner), green side: the orange layout turned
# 180 degrees about the field centre (1.5, 1.0).
name: eurobot-2018-green
beacons:
  - {id: 1, x: -0.094, y: 1.000, radius: 0.048}
  - {id: 2, x: 3.094, y: 0.050, radius: 0.048}
  - {id: 3, x: 3.094, y: 1.950, radius: 0.048}
field: {x_min: 0.0, x_max: 3.0, y_min: 0.0, y_max: 2.0}
walls:
  - [0.0, 0.0, 3.0, 0.0]
  - [3.0, 0.0, 3.0, 2.0]
  - [3.0, 2.0, 0.0, 2.0]
  - [0.0, 2.0, 0.0, 0.0]
