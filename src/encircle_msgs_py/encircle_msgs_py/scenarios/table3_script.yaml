# table3_script: the variant of the paper's Table III that its script ran (§V-E; docs/original_implementation.md §2, §12.4): five
# robots, R = 3 m, no obstacles; same positions and target path as table2_linear.
#
# Robot types follow the script that produced the table (Scripts_for_report/show_metrics.m):
# R1, R2 linear and R3, R4, R5 unicycles with fixed headings (the code draws them from
# U[0, 2π)). The paper's text says R4, R5 unicycles and R3 linear: that setting is
# table3_mixed. R3 is the slow one, v_max / v_target ≈ 1.05, the robot the table shows lagging most.
# Noise convention `reference`; the tables' metric quirks as in table2_linear (docs/original_implementation.md §9).

name: table3_script
description: Table III as the original script ran it, R1-R2 linear, R3-R5 unicycles, R3 with v_max/v_target ≈ 1.05
seed: 3
dt_s: 0.1
end: {kind: path_end}
noise: {convention: reference}

robots:
  - {id: 1, dynamics: linear, position_m: [-30.7, -33.4], radius_m: 0.30, max_speed_mps: 6.667}   # ratio 1.2
  - {id: 2, dynamics: linear, position_m: [-35.4, -30.0], radius_m: 0.25, max_speed_mps: 8.333}   # ratio 1.5
  - {id: 3, dynamics: unicycle, position_m: [-39.3, -33.9], heading_rad: 1.0, radius_m: 0.35, max_speed_mps: 5.833}  # ratio 1.05
  - {id: 4, dynamics: unicycle, position_m: [-38.0, -39.3], heading_rad: 3.9, radius_m: 0.20, max_speed_mps: 11.667}  # ratio 2.1
  - {id: 5, dynamics: unicycle, position_m: [-32.2, -38.9], heading_rad: 5.2, radius_m: 0.40, max_speed_mps: 13.611}  # ratio 2.45

target:
  path:
    kind: waypoints
    waypoints_m: [[-35.0, -35.0], [35.0, -35.0], [35.0, 30.0], [-30.0, 30.0], [-30.0, -20.0], [-8.0, -20.0]]

formation: {radius_m: 3.0}
metrics: {distance_filter: all, pairing: one_step_offset}
