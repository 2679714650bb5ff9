# rolldesign spec: a YAML description of one vehicle, the uncertainty of its roll parameters, and
# how the rollover-prevention controller is to be designed. `rolldesign init` writes this file.
#
# This example is the vehicle of Table 2 of the MMST paper (adaptive rollover prevention by
# differential braking with multiple models, switching and tuning), with the design reading that
# reproduces its gain table (14): a step steer (0.3 s ramp, then hold) at the steering limit
# (90 deg at the steering wheel, ratio 18), designed at 124 km/h (34.4 m/s). Equation, table and
# section numbers below are those of the MMST paper.
#
# Rules: units are in the key names (mass_kg is kilograms); a misspelt or unknown key is an error,
# not a silent default; numbers must be numbers (not "1300" in quotes, not true), and finite.
# Optional keys are shown with their default value. Reference: docs/spec.md; messages: docs/errors.md.

# Version of this file format; this rolldesign reads version 1.
schema_version: 1
# Vehicle name: a C identifier that prefixes every macro, type and table of the generated header
# (mmst_table2 -> MMST_TABLE2_N_MODELS, mmst_table2_gain). At most 48 characters.
name: mmst_table2
# Free text, copied into the artifacts. At most 2000 characters.
description: >-
  Compact passenger car of the MMST paper, Table 2; CG height unknown in 0.50..0.85 m.

# Fixed vehicle parameters (MMST paper Table 1 notation, values of Table 2).
vehicle:
  # m: vehicle mass, kg (Table 2: 1300).
  mass_kg: 1300
  # Jxx: roll moment of inertia about the CG, kg m^2 (Table 2: 400). The roll-plane model uses
  # Jxeq = Jxx + m h^2 about the ground-level roll axis (eq. (2)).
  roll_inertia_kgm2: 400
  # Jzz: yaw moment of inertia about the CG, kg m^2 (Table 2: 1200).
  yaw_inertia_kgm2: 1200
  # lv: longitudinal distance from the CG to the front axle, m (Table 2: 1.2).
  cg_to_front_axle_m: 1.2
  # lh: longitudinal distance from the CG to the rear axle, m (Table 2: 1.3).
  cg_to_rear_axle_m: 1.3
  # T: track width, m (Table 2: 1.5). Enters the brake yaw moment B_u = [0, -T/(2 Jzz), 0, 0]
  # (eq. (3)) and the load transfer ratio LTR_d = -2 (c phi' + k phi) / (m g T) (eq. (6)).
  track_width_m: 1.5
  # Cv: linear cornering stiffness of the front axle, N/rad (Table 2: 60000).
  cornering_stiffness_front_n_per_rad: 60000
  # Ch: linear cornering stiffness of the rear axle, N/rad (Table 2: 90000).
  cornering_stiffness_rear_n_per_rad: 90000
  # g: gravitational acceleration, m/s^2 (Table 2: 9.81; the default).
  gravity_mps2: 9.81
  # Steering-wheel angle / road-wheel angle, dimensionless (section 4: "a steering ratio of 1/18").
  steering_ratio: 18

# The uncertainty grid (section 3.1): the estimator bank has one roll-plane model (eq. (7)) per
# point of the cross product h x k x c, in the order index = (i_h * q + i_k) * d + i_c.
# Each axis is a list of strictly increasing values, or a range {from, to, step} whose step
# must land exactly on `to`. At most 1000 values per axis and 4096 models in all, and every point
# must be statically roll-stable: k > m g h.
uncertainty:
  # h: CG height above the roll axis (taken at ground level), m; 0 < h < 5. Section 4:
  # {0.5, 0.55, ..., 0.85}, 8 heights.
  cg_height_m: {from: 0.50, to: 0.85, step: 0.05}
  # k: suspension roll stiffness, N m/rad (Table 2: 36000; known in the paper's simulations).
  roll_stiffness_nm_per_rad: [36000]
  # c: suspension roll damping, N m s/rad (Table 2: 5000; known in the paper's simulations).
  roll_damping_nms_per_rad: [5000]

# The operating envelope the design must cover.
limits:
  # v_max: highest speed the gains are designed for, m/s (section 4 says 40 m/s "i.e. 124 km/h";
  # 124 km/h = 34.4 m/s is the reading that reproduces the gains (14)). At most 100.
  max_speed_mps: 34.4
  # delta_max: largest steering-wheel angle, deg (section 4: 90 deg). At most 1080.
  max_steering_wheel_angle_deg: 90
  # Largest steering-wheel rate, deg/s, bounding the adversarial steering search of `verify`
  # (not in the paper; default 1000).
  max_steering_wheel_rate_degps: 1000.0
  # Bound on the peak |LTR_d| (eq. (6), criterion (12)); 1 means "no wheel lift-off". 0 < x <= 1.
  ltr_limit: 1.0

# The switched proportional law u = K a_y while |a_y| > threshold (eq. (11), (13)).
controller:
  # [a_y]_threshold: lateral acceleration above which the brake controller acts, m/s^2
  # (section 4: 4 m/s^2). >= 0.
  activation_threshold_mps2: 4.0
  # Sign of the gains in the artifacts: `physical` (u = K a_y, u > 0 brakes the right wheels,
  # stabilising K >= 0) or `paper` (the sign printed in table (14): K_paper = -K_physical).
  gain_sign: physical
  # Actuator saturation |u| <= this, N; null = unlimited (as in the paper). > 0.
  max_brake_force_n: null

# The MMST estimator bank run by the firmware (eq. (7)-(10)).
estimator:
  # Sample time of the discrete bank (zero-order hold), s. 0 < x <= 1.
  sample_time_s: 0.001
  # alpha: weight of the instantaneous identification error in the cost J (eq. (9)); section 4: 0.2.
  alpha: 0.2
  # beta: weight of the accumulated identification error in J (eq. (9)); section 4: 0.8.
  beta: 0.8
  # lambda: forgetting factor of the accumulated error in J (eq. (9)), 1/s; section 4: 0.
  forgetting_factor_per_s: 0.0
  # Power p of the error norm in J = alpha |e|^p + beta int e^(-lambda (t - s)) |e|^p ds; eq. (9)
  # is garbled in the paper's text, so this is a choice: 1 or 2.
  error_norm_power: 2
  # Model selected before any excitation: `worst_case` (highest CG, softest and least damped
  # suspension: the paper's choice, section 4) or {policy: index, index: N} for grid point N.
  initial_model: {policy: worst_case}
  # Switching (eq. (10)) refinements the paper leaves open. Costs within tie_tolerance of the
  # minimum tie and the lowest index wins (cost units, >= 0).
  tie_tolerance: 0.0
  # A candidate replaces the current model only if J_candidate < J_current - hysteresis
  # (cost units, >= 0)...
  hysteresis: 0.0
  # ...and the current model has been held at least this long, s (>= 0).
  min_dwell_time_s: 0.0

# Named steering-wheel profiles for the design set (documented in docs/maneuvers.md). Each has a
# `type` (step_steer, sine, elk, double_lane_change, fishhook, sine_with_dwell, j_turn), a
# `start_time_s` (s) and the parameters of its type. The amplitude comes from
# limits.max_steering_wheel_angle_deg times design.steering_fractions.
maneuvers:
  # A maneuver named `step` (the name is what design.maneuvers refers to).
  step:
    # Step steer: ramp from 0 to the amplitude, then hold.
    type: step_steer
    # Straight driving before the steering starts, s (default 0.5); 0 with the 0.3 s ramp
    # reproduces the gains (14).
    start_time_s: 0.0
    # Duration of the ramp from 0 to the amplitude, s (0 = ideal step).
    ramp_time_s: 0.3
  # A maneuver named `elk`: the paper's obstacle-avoidance (elk) test of section 4, Fig. 4.
  elk:
    # Rise to +A, hold, swing to -A, hold, return to 0; default timing (docs/maneuvers.md).
    type: elk

# The design set for the minimal proportional gains (section 3.2, criterion (12)): every
# maneuver at every steering fraction and speed must keep peak |LTR_d| <= limits.ltr_limit.
# Documented in detail with the gain design.
design:
  # Names of maneuvers (keys of `maneuvers` above) in the design set; at least one.
  maneuvers: [step]
  # Amplitudes as fractions of limits.max_steering_wheel_angle_deg; each 0 < x <= 1.
  steering_fractions: [1.0]
  # Design speeds, m/s; each <= limits.max_speed_mps.
  speeds_mps: [34.4]
  # Simulated time per run, s.
  duration_s: 10.0
  # Simulation time step, s.
  time_step_s: 0.001
  # Speed during braking (eq. (4) is lost in the paper's text): `braking` (m dv/dt = -|u|) or
  # `constant`.
  speed_dynamics: braking
  # How a gain is judged: `simulation` (the design set) or `certified` (a bound).
  criterion: simulation

# Output of the generated C header.
output:
  # Scalar type of the C tables: `float` (Cortex-M4 FPU, half the flash) or `double`.
  c_scalar: float
