# The vehicle of the LMI sliding-mode paper (shared/seeds/paper-lmi-sliding-mode-bus.txt):
# m = 1320, Ix = 358.2, Iz = 1268, C_phi = 3950, K_phi = 35086, a = 1.08, b = 1.26, B = 1.5,
# kf = 90320, kr = 180600; the CG height is garbled in the OCR, "0.36 m" is the likeliest reading.
schema_version: 1
name: lmi_bus
description: >-
  Vehicle of the LMI sliding-mode anti-rollover paper; 144 km/h, 40 deg steering-wheel step.
vehicle:
  mass_kg: 1320
  roll_inertia_kgm2: 358.2
  yaw_inertia_kgm2: 1268
  cg_to_front_axle_m: 1.08
  cg_to_rear_axle_m: 1.26
  track_width_m: 1.5
  cornering_stiffness_front_n_per_rad: 90320
  cornering_stiffness_rear_n_per_rad: 180600
  gravity_mps2: 9.81
  # Not given by the paper. 14.4 puts the uncontrolled RMS roll angle and LTR of its Table 1 on
  # the paper's values (roll rate within 6 %); docs/reproduction.md, section "LMI paper, Table 1".
  steering_ratio: 14.4
uncertainty:
  cg_height_m: [0.36]
  roll_stiffness_nm_per_rad: [35086]
  roll_damping_nms_per_rad: [3950]
limits:
  max_speed_mps: 40.0
  max_steering_wheel_angle_deg: 40
  ltr_limit: 1.0
controller:
  activation_threshold_mps2: 4.0
estimator:
  sample_time_s: 0.001
maneuvers:
  step:
    type: step_steer
    start_time_s: 1.0
    ramp_time_s: 0.0
design:
  maneuvers: [step]
  speeds_mps: [40.0]
  duration_s: 3.0
  # The paper's model is 3-DOF (no speed state): 144 km/h throughout, braking or not.
  speed_dynamics: constant
sliding_mode:
  enabled: true
  # The paper: K by pole placement ("after repeated testing"), then P from the LMI (14).
  gain_method: pole_placement
  poles: [[-16, 2], [-16, -2], [-600, 2], [-600, -2]]
  decay_rate_per_s: 1.0
  lmi_margin: 1.0e-3
  # The paper gives no objective and no scale for P; docs/sliding_mode.md.
  p_objective: min_condition_number
  surface_normalization: unit_surface
  # "the control force of yaw moment" (the OCR of its B shows a 2 I_z denominator; see the docs).
  input: yaw_moment
  f_bar: 0.1
  eps0: 0.2
  boundary_layer: 0.05
  # Scheduled over 72..144 km/h; the robust P covers the whole range.
  speeds_mps: [20, 25, 30, 35, 40]
  speed_interpolation: linear_in_inverse_speed
  robust: true
