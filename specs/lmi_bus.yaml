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
  # Not given by the paper; 16 is a typical passenger-car ratio (a spec key, see docs/reproduction.md).
  steering_ratio: 16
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
sliding_mode:
  enabled: true
