# yaml-language-server: $schema=rolldesign.schema.json
# (The line above lets editors with the YAML language server (VS Code, Neovim, ...) complete and
# check the keys as you type, from the schema file beside this spec; write it once with
# `rolldesign schema --out <this spec's directory>/rolldesign.schema.json`.)
#
# rolldesign spec: a YAML description of one vehicle, the uncertainty of its roll parameters, and
# how the rollover-prevention controller is to be designed. `rolldesign init` writes this file.
#
# This example is the vehicle of Table 2 of the MMST paper (adaptive rollover prevention by
# differential braking with multiple models, switching and tuning), with the design reading that
# reproduces its gain table (14): a step steer (0.3 s ramp, then hold) at the steering limit
# (90 deg at the steering wheel, ratio 18), designed at 124 km/h (34.4 m/s). Equation, table and
# section numbers below are those of the MMST paper.
#
# The rules: units are in the key names (mass_kg is kilograms); a misspelt or unknown key is an
# error, not a silent default; numbers must be numbers (not "1300" in quotes, not true), and
# finite. Optional keys are shown with their default value. The optional keys and sections that
# are commented out (`# key: value`) show their defaults too: uncomment one to change it (most
# editors toggle the comment of a selected block). Reference: docs/spec.md; messages:
# docs/errors.md.

# Version of this file format; this rolldesign reads version 1.
schema_version: 1
# Vehicle name: a lower-case C identifier that prefixes every macro, type and table of the
# generated header (mmst_table2 -> MMST_TABLE2_N_MODELS, mmst_table2_gain). At most 36 characters.
name: mmst_table2
# Free text, copied into the artifacts. At most 2000 characters.
description: >-
  Compact passenger car of the MMST paper, Table 2; CG height unknown in 0.50..0.85 m.

# Fixed vehicle parameters (MMST paper Table 1 notation, values of Table 2).
vehicle:
  # Vehicle mass m, kg (Table 2: 1300).
  mass_kg: 1300
  # Roll moment of inertia Jxx about the CG, kg m^2 (Table 2: 400). The roll-plane model uses
  # Jxeq = Jxx + m h^2 about the ground-level roll axis (eq. (2)).
  roll_inertia_kgm2: 400
  # Yaw moment of inertia Jzz about the CG, kg m^2 (Table 2: 1200).
  yaw_inertia_kgm2: 1200
  # Longitudinal distance lv from the CG to the front axle, m (Table 2: 1.2).
  cg_to_front_axle_m: 1.2
  # Longitudinal distance lh from the CG to the rear axle, m (Table 2: 1.3).
  cg_to_rear_axle_m: 1.3
  # Track width T, m (Table 2: 1.5). Enters the brake yaw moment B_u = [0, -T/(2 Jzz), 0, 0]
  # (eq. (3)) and the load transfer ratio LTR_d = -2 (c phi' + k phi) / (m g T) (eq. (6)).
  track_width_m: 1.5
  # Linear cornering stiffness Cv of the front axle, N/rad (Table 2: 60000).
  cornering_stiffness_front_n_per_rad: 60000
  # Linear cornering stiffness Ch of the rear axle, N/rad (Table 2: 90000).
  cornering_stiffness_rear_n_per_rad: 90000
  # Tyre-road friction mu: the differential brake capacity mu m g / 2 that synth and simulate
  # warn about (it does not limit the design; controller.max_brake_force_n does). 1.0: dry asphalt.
  # tyre_road_friction: 1.0
  # Gravitational acceleration g, m/s^2 (Table 2: 9.81; the default).
  gravity_mps2: 9.81
  # Steering-wheel angle / road-wheel angle, dimensionless (section 4: "a steering ratio of 1/18").
  steering_ratio: 18

# The uncertainty grid (section 3.1): the estimator bank has one roll-plane model (eq. (7)) per
# point of the cross product h x k x c, in the order index = (i_h * q + i_k) * d + i_c.
# Each axis is a list of strictly increasing values, or a range {from, to, step} whose step
# must land exactly on `to`. At most 1000 values per axis and 4096 models in all, and every point
# must be statically roll-stable: k > m g h.
uncertainty:
  # CG height h above the roll axis (taken at ground level), m; 0 < h < 5. Section 4:
  # {0.5, 0.55, ..., 0.85}, 8 heights.
  cg_height_m: {from: 0.50, to: 0.85, step: 0.05}
  # Suspension roll stiffness k, N m/rad (Table 2: 36000; known in the paper's simulations).
  roll_stiffness_nm_per_rad: [36000]
  # Suspension roll damping c, N m s/rad (Table 2: 5000; known in the paper's simulations).
  roll_damping_nms_per_rad: [5000]

# The operating envelope the design must cover.
limits:
  # Highest speed v_max the gains are designed for, m/s (section 4 says 40 m/s "i.e. 124 km/h";
  # 124 km/h = 34.4 m/s is the reading that reproduces the gains (14)). At most 100.
  max_speed_mps: 34.4
  # Largest steering-wheel angle delta_max, deg (section 4: 90 deg). At most 1080.
  max_steering_wheel_angle_deg: 90
  # Largest steering-wheel rate, deg/s, bounding the adversarial steering search of `verify`
  # (not in the paper; default 1000).
  max_steering_wheel_rate_degps: 1000.0
  # Bound on the peak |LTR_d| (eq. (6), criterion (12)); 1 means "no wheel lift-off". 0 < x <= 1.
  ltr_limit: 1.0

# The switched proportional law u = K a_y while |a_y| > threshold (eq. (11), (13)).
controller:
  # Lateral acceleration [a_y]_threshold above which the brake controller acts, m/s^2
  # (section 4: 4 m/s^2). >= 0.
  activation_threshold_mps2: 4.0
  # Sign of the gains in the artifacts: `physical` (u = K a_y, u > 0 brakes the right wheels,
  # stabilising K >= 0) or `paper` (the sign printed in table (14): K_paper = -K_physical).
  gain_sign: physical
  # Actuator saturation |u| <= this, N; null = unlimited (as in the paper). > 0.
  max_brake_force_n: null
  # When the law acts. The default, the papers' law: on while |a_y| > activation_threshold_mps2.
  # activation: {law: accel_threshold}
  # Or on the LTR estimated from the roll state, with hysteresis and a minimum on-time
  # (docs/spec.md#controlleractivation; activation_threshold_mps2 is then not used):
  # activation:
  #   law: roll_ltr
  #   on_level: 0.6        # off -> on when |LTR estimate| >= on_level (0 < x <= 1)
  #   off_level: 0.4       # on -> off when |LTR estimate| < off_level (<= on_level)...
  #   min_on_time_s: 0.2   # ...and the law has been on at least this long, s

# The MMST estimator bank run by the firmware (eq. (7)-(10)).
estimator:
  # Sample time of the discrete bank (zero-order hold), s. 0 < x <= 1.
  sample_time_s: 0.001
  # Weight alpha of the instantaneous identification error in the cost J (eq. (9)); section 4: 0.2.
  alpha: 0.2
  # Weight beta of the accumulated identification error in J (eq. (9)); section 4: 0.8.
  beta: 0.8
  # Forgetting factor lambda of the accumulated error in J (eq. (9)), 1/s; section 4: 0.
  forgetting_factor_per_s: 0.0
  # Power p of the error norm in J = alpha |e|^p + beta int e^(-lambda (t - s)) |e|^p ds; eq. (9)
  # is garbled in the paper's text, so this is a choice: 1 or 2.
  error_norm_power: 2
  # Model selected before any excitation: `worst_case` (highest CG, softest and least damped
  # suspension, the paper's choice, section 4) or {policy: index, index: N} for grid point N.
  initial_model: {policy: worst_case}
  # Switching (eq. (10)) refinements the paper leaves open. Costs within tie_tolerance of the
  # minimum tie and the lowest index wins (cost units, >= 0).
  tie_tolerance: 0.0
  # A candidate replaces the current model only if J_candidate < J_current - hysteresis
  # (cost units, >= 0)...
  hysteresis: 0.0
  # ...and the current model has been held at least this long, s (>= 0).
  min_dwell_time_s: 0.0
  # The plausibility gate of the firmware's step: a sample beyond a bound (or not finite) is
  # rejected, so that one absurd sample cannot bias the bank's costs.
  # plausible:
  #   max_abs_ay_mps2: 30.0    # |a_y| bound, m/s^2 (3 g); above the activation threshold
  #   max_abs_roll_rad: null   # |roll angle| bound, rad; null: 0.6 (34 deg, beyond any suspension
  #                            # roll) or twice the roll at the LTR limit at rest, the larger

# Named steering-wheel profiles for the design set (documented in docs/maneuvers.md). Each has a
# `type` (step_steer, sine, elk, double_lane_change, fishhook, sine_with_dwell, j_turn, recorded),
# a `start_time_s` (s; default 0.5) and the parameters of its type. The amplitude comes from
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
    # Rise to +A, hold, swing to -A, hold, return to 0, each move a half-cosine; its timing, s:
    type: elk
    # start_time_s: 0.5    # straight driving first
    # rise_time_s: 0.5     # 0 -> +A
    # hold_time_s: 0.5     # at +A, and again at -A
    # swing_time_s: 1.0    # +A -> -A
    # return_time_s: 0.5   # -A -> 0
  # More maneuver types, with their default timing: uncomment one and name it in
  # design.maneuvers to design for it too.
  # sine:                    # A sin(2 pi f (t - start)) for `periods` periods, then 0
  #   type: sine
  #   frequency_hz: 0.5
  #   periods: 1.0
  # double_lane_change:      # one sine period, straight for gap_time_s, the mirrored period
  #   type: double_lane_change
  #   frequency_hz: 0.5
  #   gap_time_s: 1.0
  # fishhook:                # NHTSA fishhook: to +A at rate_degps, dwell, to -A, hold, back to 0
  #   type: fishhook
  #   rate_degps: 720.0
  #   dwell_time_s: 0.25
  #   hold_time_s: 3.0
  # sine_with_dwell:         # FMVSS 126: a 0.7 Hz sine held dwell_time_s at its second peak
  #   type: sine_with_dwell
  #   frequency_hz: 0.7
  #   dwell_time_s: 0.5
  # j_turn:                  # ramp to A at rate_degps, then hold
  #   type: j_turn
  #   rate_degps: 1000.0
  # A recorded steering input is a mapping {type: recorded, file: my_input.csv}: the samples
  # (columns t_s, steering_wheel_deg; or JSON) from a file beside this spec (docs/spec.md#recorded).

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
  # The bisection on K per grid point: the bracket [0, gain_max] is halved until it is narrower
  # than tolerance (both N per m/s^2); a point that needs more than gain_max has no feasible gain.
  # bisection:
  #   gain_max: 5000.0
  #   tolerance: 0.5
  # A point with no feasible gain: `error` (nothing is written, exit 3) or `emit` (written with
  # gain_max and feasible: false, and a warning).
  # on_infeasible: error
  # Headroom for inputs outside the design set: hold it at peak |LTR_d| <= ltr_limit x
  # (1 - ltr_margin) (0 .. 0.2; `rolldesign harden --margin` sets it).
  # ltr_margin: 0.0
  # A run may stop once a Lyapunov bound proves the rest cannot raise its peak |LTR_d| by more
  # than this (LTR units, 0 .. 0.01; 0 = exact).
  # settle_tolerance: 1.0e-4

# The LMI sliding-mode design (LMI paper eq. (7)-(16), docs/sliding_mode.md), off by default.
# With every default, uncomment this one line:
# sliding_mode: {enabled: true}
# or the block below, to change a setting (its values are the defaults):
# sliding_mode:
#   enabled: false                  # true: design the sliding-mode tables too
#   gain_method: pole_placement     # `pole_placement` (K places `poles`) or `lmi` (eq. (15))
#   poles: [[-16.0, 2.0], [-16.0, -2.0], [-600.0, 2.0], [-600.0, -2.0]]   # A - B K: [re, im], 1/s
#   decay_rate_per_s: 1.0           # alpha: V = x'Px decays at least as exp(-2 alpha t)
#   max_gain_norm: null             # `lmi` only: a bound on ||K||; null = none
#   lmi_margin: 0.001               # the strict LMIs as <= -lmi_margin I
#   p_objective: min_condition_number   # which P among the feasible
#   surface_normalization: unit_surface # `unit_surface` (||B'P|| = 1) or `unit_btpb` (B'PB = 1)
#   input: yaw_moment               # the law's input: `yaw_moment` (N m) or `brake_force` (N)
#   f_bar: 0.1                      # disturbance bound ||f|| (state-derivative units)
#   eps0: 0.2                       # reaching margin: s s' <= -eps0 |s|
#   boundary_layer: 0.05            # Delta: sign(s) is replaced by sat(s / Delta)
#   speeds_mps: []                  # design speeds, m/s; empty = design.speeds_mps
#   speed_interpolation: linear_in_inverse_speed   # between design speeds; or linear_in_speed
#   robust: true                    # also one P common to every grid point and speed
#   solver:                         # Clarabel, spelled out so an upgrade cannot change the tables
#     tol_gap_abs: 1.0e-8
#     tol_gap_rel: 1.0e-8
#     tol_feas: 1.0e-8
#     max_iter: 200
#     verify_fraction: 0.5          # a margin re-verified in numpy must reach this fraction

# The adversarial steering search of `rolldesign verify` (docs/verify.md); the defaults:
# verify:
#   # Attacked controllers: proportional, robust, none, sliding. Not set: [proportional, none],
#   # and sliding too when sliding_mode is enabled.
#   # controllers: [proportional, none]
#   speeds_mps: []                  # speeds searched, m/s; empty = design.speeds_mps
#   horizon_s: 3.0                  # |LTR_d| is maximised at the end of this horizon, s
#   intervals: 300                  # piecewise-constant steering-rate intervals
#   substeps: 1                     # RK4 steps per interval in the optimal control problem
#   smoothing_mps2: [1.0, 0.3, 0.1] # widths of the smoothed activation threshold, in turn
#   starts: [design_worst, l1, global]   # initial guesses
#   refine: best                    # which starts IPOPT refines: all, best or none
#   search:                         # the global search (CMA-ES on the batched simulator)
#     population: 16                # samples per generation
#     generations: 40               # per run; 0 = the structured families only
#     runs: 2                       # runs per case, each a `global` start
#     knots: 30                     # genome: knots over horizon_s
#     families: [bang_bang, resonant, threshold_riding, linear_optimum]
#     seed: 0                       # mixed with the spec's hash into each case's seed
#   polish:                         # local CMA-ES on the exact loop around each case's best input
#     population: 16                # samples per generation
#     generations: 30               # 0 = no polish
#     sigma: 0.005                  # initial step (the knots in units of the angle limit)
#   ipopt:
#     max_iter: 200                 # per solve
#     tol: 1.0e-6

# Output of the generated C artifacts.
output:
  # Scalar type of the C tables: `float` (Cortex-M4 FPU, half the flash) or `double`.
  c_scalar: float
  # `split`: N.h with extern declarations and N.c with the tables (once in the image, linker
  # section hook, external symbols for the A2L); `header_only`: static const tables in N.h.
  c_layout: split

# (A `verification` section is written by `rolldesign harden`, never by hand: docs/harden.md.)
