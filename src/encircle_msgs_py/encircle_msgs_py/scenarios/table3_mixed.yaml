# table3_mixed: the setting of the paper's Table III (§V-E; docs/original_implementation.md §2, §12.4): five
# robots, R = 3 m, no obstacles; same positions and target path as table2_linear.
#
# Robot types follow the paper's text (§V-E): "three linear robots and two unicycles (R4 and
# R5)", "even if R3 is a linear agent", whose "maximum forward velocity ... has been set almost
# equal to the one of the target": R3 linear at v_max / v_target ≈ 1.05. R4 and R5 are
# unicycles with fixed headings (the code draws them from U[0, 2π)). The original script ran
# R3 as a unicycle as well: that variant is table3_script.
# Noise convention `reference`; the tables' metric quirks as in table2_linear (docs/original_implementation.md §9).

name: table3_mixed
description: Table III setting (the paper's text), R1-R3 linear, R4-R5 unicycles, R3 with v_max/v_target ≈ 1.05
seed: 3
dt_s: 0.1
end: {kind: path_end}
noise: {convention: reference}

robots:
  - {id: 1, dynamics: linear, position_m: [-30.7, -33.4], radius_m: 0.30, max_speed_mps: 6.667}   # ratio 1.2
  - {id: 2, dynamics: linear, position_m: [-35.4, -30.0], radius_m: 0.25, max_speed_mps: 8.333}   # ratio 1.5
  - {id: 3, dynamics: linear, position_m: [-39.3, -33.9], radius_m: 0.35, max_speed_mps: 5.833}    # ratio 1.05
  - {id: 4, dynamics: unicycle, position_m: [-38.0, -39.3], heading_rad: 3.9, radius_m: 0.20, max_speed_mps: 11.667}  # ratio 2.1
  - {id: 5, dynamics: unicycle, position_m: [-32.2, -38.9], heading_rad: 5.2, radius_m: 0.40, max_speed_mps: 13.611}  # ratio 2.45

target:
  path:
    kind: waypoints
    waypoints_m: [[-35.0, -35.0], [35.0, -35.0], [35.0, 30.0], [-30.0, 30.0], [-30.0, -20.0], [-8.0, -20.0]]

formation: {radius_m: 3.0}
metrics: {distance_filter: all, pairing: one_step_offset}
