# crowded: a stress scene with the paper's largest team (N_MAX = 15, docs/original_implementation.md §1.1).
#
# 15 robots drawn by the generator near the target's start, each a unicycle with probability
# 0.3 (the original's percentage_linear_dynamics = 0.7) and with δ, v_max / v_target drawn
# from the code's ranges [0.2, 0.4] m and [1, 2.5]. Ten point obstacles (six static, three
# random walks at 10 km/h, one scripted back-and-forth path) and five extended obstacles (two
# boxes, a wall, a triangle, a pentagon) sit in the corridors of a 400 m serpentine target path
# (≈ 72 s at 20 km/h) that stays ≥ 5 m clear of every extended obstacle. Noise `reference`.

name: crowded
description: 15 robots (~30 % unicycles), 10 point obstacles (4 moving), 5 extended obstacles, 72 s serpentine path
seed: 7
dt_s: 0.1
end: {kind: path_end}
noise: {convention: reference}

robot_generator:
  count: 15
  region: [-48.0, -47.0, -30.0, -31.0]  # x_min, y_min, x_max, y_max: around the target's start
  unicycle_share: 0.3
  radius_range_m: [0.2, 0.4]
  speed_ratio_range: [1.0, 2.5]
  min_spacing_m: 1.5
  target_path_clearance_m: 1.5  # nobody starts boxed in on the target's first 2 s of path

target:
  path:
    kind: waypoints
    # 80 + 25 + 80 + 30 + 80 + 25 + 80 = 400 m
    waypoints_m:
      - [-40.0, -40.0]
      - [40.0, -40.0]
      - [40.0, -15.0]
      - [-40.0, -15.0]
      - [-40.0, 15.0]
      - [40.0, 15.0]
      - [40.0, 40.0]
      - [-40.0, 40.0]

punctual_obstacles:
  - {id: 1, position_m: [-30.0, -22.0]}
  - {id: 2, position_m: [0.0, -33.0]}
  - {id: 3, position_m: [30.0, -22.0]}
  - {id: 4, position_m: [-32.0, 0.0]}
  - {id: 5, position_m: [0.0, 0.0]}
  - {id: 6, position_m: [-25.0, 28.0]}
  - {id: 7, position_m: [-5.0, -22.0], motion: random_walk}
  - {id: 8, position_m: [28.0, 6.0], motion: random_walk}
  - {id: 9, position_m: [20.0, 30.0], motion: random_walk}
  - {id: 10, position_m: [-30.0, 5.0], motion: path, speed_mps: 1.5, waypoints_m: [[-30.0, 5.0], [-30.0, -5.0]]}

extended_obstacles:
  - {id: 21, name: box_south, polygon_m: [[-20.0, -31.0], [-12.0, -31.0], [-12.0, -24.0], [-20.0, -24.0]]}
  - {id: 22, name: wall_south, polygon_m: [[5.0, -27.7], [25.0, -27.7], [25.0, -27.3], [5.0, -27.3]]}
  - {id: 23, name: triangle, polygon_m: [[-25.0, -6.0], [-10.0, -6.0], [-17.0, 6.0]]}
  - {id: 24, name: pentagon, polygon_m: [[8.0, -5.0], [20.0, -5.0], [24.0, 2.0], [14.0, 8.0], [6.0, 3.0]]}
  - {id: 25, name: box_north, polygon_m: [[-5.0, 23.0], [5.0, 23.0], [5.0, 32.0], [-5.0, 32.0]]}

formation: {radius_m: 3.0}
