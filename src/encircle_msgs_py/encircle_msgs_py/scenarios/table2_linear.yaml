# table2_linear: the setting of the paper's Table II (§V-E; docs/original_implementation.md §2 "Table II/III
# scenario", docs/original_implementation.md §12.4): five linear robots, R = 3 m, no obstacles at all (not even a wall).
#
# The original positions and path (Setup/variables_for_metrics.mat) are not published, so
# these are ours: robots 4.4–5.2 m from the target's start (within ~2 m of the circle, so the
# tables measure the encirclement rather than a long approach), a 272 m waypoint path at 20 km/h
# lasting ≈ 49 s (490 steps of 0.1 s, as read off the paper's figures). v_max / v_target is
# spread over [1.2, 2.45] (the code draws it from U[1, 2.5]); δ in [0.2, 0.4] m; R_c = 12 m.
# Noise convention `reference` and the tables' metric quirks (docs/original_implementation.md §9): the distance mean
# over all steps (distance_filter: all) and the one-step-offset pairing of robot and target.

name: table2_linear
description: Table II setting, 5 linear robots, R = 3 m, no obstacles, ≈ 49 s path
seed: 2
dt_s: 0.1
end: {kind: path_end}
noise: {convention: reference}

robots:
  - {id: 1, dynamics: linear, position_m: [-30.7, -33.4], radius_m: 0.30, max_speed_mps: 6.667}   # ratio 1.2
  - {id: 2, dynamics: linear, position_m: [-35.4, -30.0], radius_m: 0.25, max_speed_mps: 8.333}   # ratio 1.5
  - {id: 3, dynamics: linear, position_m: [-39.3, -33.9], radius_m: 0.35, max_speed_mps: 10.0}    # ratio 1.8
  - {id: 4, dynamics: linear, position_m: [-38.0, -39.3], radius_m: 0.20, max_speed_mps: 11.667}  # ratio 2.1
  - {id: 5, dynamics: linear, position_m: [-32.2, -38.9], radius_m: 0.30, max_speed_mps: 13.611}  # ratio 2.45

target:
  path:
    kind: waypoints
    # 70 + 65 + 65 + 50 + 22 = 272 m: 126 + 117 + 117 + 90 + 40 = 490 steps (docs/original_implementation.md §2.5)
    waypoints_m: [[-35.0, -35.0], [35.0, -35.0], [35.0, 30.0], [-30.0, 30.0], [-30.0, -20.0], [-8.0, -20.0]]

formation: {radius_m: 3.0}
metrics: {distance_filter: all, pairing: one_step_offset}
