# sweep_n: the paper's Fig. 5 experiment (§V-B1; docs/original_implementation.md §10.6, §12.2): target-estimation
# error of the consensus against the number of robots, N = 1..15.
#
# A generator of 15 linear robots in a 12 m × 4 m box 3-9 m from the target's start; a sweep
# keeps the first N of them (with_robot_count), which equals generating N. R_c = R_cam = 1000 m
# makes the graph complete, as the original's Rc = 1e5. The target runs a 200 m waypoint path,
# 36 s (360 steps; the figure's path is ≈ 365). Noise convention `reference`. The Fig. 5 script
# used an isotropic camera covariance R_dist = 0.01·I instead; to reproduce that exactly, run
# with noise {convention: paper, camera_sigma_m: 0.1}. The original robots never move; a sweep
# runner that wants that must hold them.

name: sweep_n
description: Fig. 5 sweep, up to 15 linear robots near the target, complete graph
seed: 5
dt_s: 0.1
end: {kind: path_end}
noise: {convention: reference}

robot_generator:
  count: 15
  region: [-36.0, -37.0, -24.0, -33.0]  # x_min, y_min, x_max, y_max
  unicycle_share: 0.0
  radius_range_m: [0.2, 0.4]
  speed_ratio_range: [1.0, 2.5]
  comm_range_m: 1000.0
  camera_range_m: 1000.0
  min_spacing_m: 1.0

target:
  path:
    kind: waypoints
    # 60 + 60 + 60 + 20 = 200 m
    waypoints_m: [[-30.0, -30.0], [30.0, -30.0], [30.0, 30.0], [-30.0, 30.0], [-30.0, 10.0]]

formation: {radius_m: 3.0}
