# default: the demo scene, a small version of the paper's Fig. 1.
#
# Five robots (three linear, two unicycles) start in a loose group 6-15 m from the target:
# four see it at once (R_c = 12 m), R5 is 14 m away and learns of it through R2 (6.7 m).
# The target runs a 240 m waypoint loop at 20 km/h (paper §II-A), ≈ 43 s. On the way: three
# static and two random-walk point obstacles (10 km/h, docs/original_implementation.md §10.2), all ≥ 8 m from the
# target's path, and two extended obstacles, a thin wall and a box, both ≥ 6 m from it.
# Numbers from the paper and the original code (docs/original_implementation.md §1.1): map ±50 m, dt 0.1 s,
# R = 3 m, ε = R/2, m = 50 consensus rounds, δ in [0.2, 0.4] m, 1 ≤ v_max / v_target ≤ 2.5,
# ω_max 1.3 rad/s, R_c = R_cam = 12 m. Positions and paths are ours (the original clicks them).
#
# Noise convention `reference`: the original code's random A·Aᵀ covariances with scales σ/3
# (docs/original_implementation.md §1.3), so the demo behaves like the paper's figures. Switch to `paper` for the
# stated σ_GPS = 3 m, σ_model = 0.5 m, σ_CAM = 0.3 m.

name: default
description: 5 robots (3 linear, 2 unicycle), moving target, 3 static + 2 dynamic point obstacles, a wall and a box
seed: 1
dt_s: 0.1
end: {kind: path_end}
map: {x_min_m: -50.0, x_max_m: 50.0, y_min_m: -50.0, y_max_m: 50.0}
noise: {convention: reference}

robots:
  - {id: 1, dynamics: linear, position_m: [-28.0, -34.0], radius_m: 0.25, max_speed_mps: 11.11}
  - {id: 2, dynamics: linear, position_m: [-30.0, -24.0], radius_m: 0.30, max_speed_mps: 10.0}
  - {id: 3, dynamics: unicycle, position_m: [-38.0, -22.0], heading_rad: 0.8, radius_m: 0.35, max_speed_mps: 8.89}
  - {id: 4, dynamics: unicycle, position_m: [-38.0, -36.0], heading_rad: 0.4, radius_m: 0.30, max_speed_mps: 12.22}
  - {id: 5, dynamics: linear, position_m: [-24.0, -21.0], radius_m: 0.40, max_speed_mps: 13.88}

target:
  # speed_mps: the default, 20 km/h = 5.556 m/s
  path:
    kind: waypoints
    waypoints_m: [[-35.0, -30.0], [30.0, -30.0], [30.0, 25.0], [-25.0, 25.0], [-25.0, -5.0], [10.0, -5.0]]

punctual_obstacles:
  - {id: 1, position_m: [0.0, -42.0], motion: static}
  - {id: 2, position_m: [40.0, 0.0], motion: static}
  - {id: 3, position_m: [-5.0, 10.0], motion: static}
  - {id: 4, position_m: [-40.0, 10.0], motion: random_walk}  # 10 km/h, new heading every 11 steps
  - {id: 5, position_m: [15.0, 38.0], motion: random_walk}  # 10 km/h, new heading every 11 steps

extended_obstacles:
  - id: 11
    name: wall
    polygon_m: [[-10.0, -17.7], [15.0, -17.7], [15.0, -17.3], [-10.0, -17.3]]
  - id: 12
    name: box
    polygon_m: [[7.0, 7.0], [13.0, 7.0], [13.0, 13.0], [7.0, 13.0]]

formation: {radius_m: 3.0}
consensus: {method: mdw, rounds: 50}
cell: {coverage_factor: 3.0}
