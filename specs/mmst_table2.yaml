# The vehicle of Table 2 of the MMST paper (shared/seeds/paper-mmst-adaptive-rollover.txt),
# with the design reading that reproduces its gain table (14): a step steer (0.3 s ramp, then
# hold) at the steering limit (90 deg at the wheel, ratio 18), designed at 124 km/h (34.4 m/s).
schema_version: 1
name: mmst_table2
description: >-
  Compact passenger car of the MMST paper, Table 2; CG height unknown in 0.50..0.85 m.
vehicle:
  mass_kg: 1300
  roll_inertia_kgm2: 400
  yaw_inertia_kgm2: 1200
  cg_to_front_axle_m: 1.2
  cg_to_rear_axle_m: 1.3
  track_width_m: 1.5
  cornering_stiffness_front_n_per_rad: 60000
  cornering_stiffness_rear_n_per_rad: 90000
  gravity_mps2: 9.81
  steering_ratio: 18
uncertainty:
  cg_height_m: {from: 0.50, to: 0.85, step: 0.05}
  roll_stiffness_nm_per_rad: [36000]
  roll_damping_nms_per_rad: [5000]
limits:
  max_speed_mps: 34.4
  max_steering_wheel_angle_deg: 90
  ltr_limit: 1.0
controller:
  activation_threshold_mps2: 4.0
  gain_sign: physical
estimator:
  sample_time_s: 0.001
  alpha: 0.2
  beta: 0.8
  forgetting_factor_per_s: 0.0
  error_norm_power: 2
  initial_model: {policy: worst_case}
maneuvers:
  # The design maneuver of table (14): 0 -> 90 deg at the wheel (5 deg at the road wheel) in 0.3 s,
  # then held (docs/reproduction.md compares other ramps).
  step:
    type: step_steer
    start_time_s: 0.0
    ramp_time_s: 0.3
  # The paper's evaluation maneuver (section 4, Fig. 4), reconstructed: docs/maneuvers.md. Not in
  # the design set: at h = 0.85 its peak |LTR_d| has a floor near 1 with the 4 m/s^2 threshold.
  elk:
    type: elk
design:
  maneuvers: [step]
  steering_fractions: [1.0]
  # 124 km/h; the 40 m/s of the paper's text does not reproduce table (14).
  speeds_mps: [34.4]
  duration_s: 10.0
  time_step_s: 0.001  # RK4; 0.5 ms and 2 ms give the same gains to 0.05 %
  # m dv/dt = -|u| (paper eq. (4) is lost; the engine balances rolling resistance and drag).
  speed_dynamics: braking
  criterion: simulation
  bisection: {gain_max: 5000.0, tolerance: 0.5}
