# GTSAM batch smoother (bins500_graph/smoother/): ECEF factor graph, Python-driven LM, marginals.
# Defaults; the keys define the schema.  Units are in the keys; converted to SI once on load.
keyframe_interval_s: 1.0             # regular keyframe spacing [s]
keyframes_at_gnss: true              # also a keyframe at every GNSS epoch, masked ones too (snapped to an IMU sample)
compensate_rotation: true            # add 1/2 dtheta x dv to each velocity increment (DESIGN pitfall 1)
noise:                               # null: take the value of the filter section (mirror the forward filter)
  gyro_arw_deg_rth: null             # angle random walk [deg/sqrt(h)]
  accel_vrw_mps_rth: null            # velocity random walk [(m/s)/sqrt(h)]
  integration_sd_floor_rad: 1.0e-9   # added to the preintegrated rotation sigma (regularisation)
  integration_sd_floor_m: 1.0e-7     # ... to the position sigma [m]
  integration_sd_floor_mps: 1.0e-7   # ... to the velocity sigma [m/s]
bias_model: filter                   # filter (the forward filter's drift_model: the datasheet's in-run
                                     # instability), near_constant, gauss_markov, random_walk (the keys
                                     # below).  near_constant told the smoother the biases barely move while
                                     # the unit's wander: Monte-Carlo NEES/dof 1.59 on the demo drive, vertical
                                     # velocity z 2.0 (filter: 1.19, inside the 95 % band; bench/bench_nees.py)
bias:
  gyro_drift_per_h: 0.0              # Gauss-Markov beta = 1/tau [1/h]; 0 = random walk
  accel_drift_per_h: 0.0
  gyro_diffusion_dph_per_rth: 0.002  # random-walk density / GM driving noise [(deg/h)/sqrt(h)]
  accel_diffusion_mg_per_rth: 0.002  # [mg/sqrt(h)]
  near_constant_gyro_dph_per_rth: 0.0002   # near_constant: tiny random walk [(deg/h)/sqrt(h)]
  near_constant_accel_mg_per_rth: 0.0002   # [mg/sqrt(h)]
prior:                               # used where the calibration file carries no sigma: the BINS-500 class
                                     # figures of the filter section (docs/sensor-defaults.md)
  gyro_bias_sd_dph: 0.2              # residual bias after the prefilter, first keyframe: [P] 0.1-0.3 deg/h
  accel_bias_sd_mg: 0.1              # [P] about 1e-4 g
  gyro_scale_sd_ppm: 200.0           # assumed (see filter.prior)
  accel_scale_sd_ppm: 100.0          # HG9900 100 ppm
  gyro_misalign_sd_arcsec: 35.0      # assumed
  accel_misalign_sd_arcsec: 35.0     # assumed
  initial_att_sd_deg: 10.0           # weak prior on the first pose (gauge only)
  initial_pos_sd_m: 100.0
  initial_vel_sd_mps: 10.0
calibration_states: scale_misalign   # none, scale, misalign, scale_misalign, custom
calibration_custom: []               # custom: parameter names, e.g. [gyro_scale_z_ppm, gyro_misalign_xz_arcsec]
gnss:
  use_position: true
  use_velocity: true
  min_fix: 1                         # lowest fix code used
  pos_sd_scale: 1.0                  # multiplies the receiver's sigma
  vel_sd_scale: 1.0
  pos_sd_floor_m: 0.005
  vel_sd_floor_mps: 0.005
  vel_sd_default_mps: 0.05           # where the receiver gives no velocity sigma
  robust_kernel: huber               # huber, cauchy or none
  robust_threshold: 3.0              # kernel threshold on the whitened residual
  omega_window_s: 0.02               # increments averaged for omega_eb_b at an epoch [s]
  vel_window_s: null                 # the receiver's velocity is the mean over this window [s], as
                                     # filter.gnss (prefilter/velocity_window.py); null: the installation's
                                     # time.gnss_vel_window_s
alignment:
  fine_s: null                       # end of the stationary alignment from the start [s]; null = meta
  zero_velocity: true                # zero-velocity factor at each keyframe of the standstill
  zupt_sd_mps: 0.002
  zero_rotation: true                # no rotation relative to the Earth between standstill keyframes
  zero_rotation_sd_rad: 1.0e-6       # 1-sigma per keyframe interval [rad] (micro-motion of a parked car)
  known_position: true               # known-position factor when the recording gives the point
  alignment_point_sd_m: 0.05
land:                                # land-vehicle factors (docs/land-vehicle-aiding.md); the switch auto,
                                     # sigmas and gates are the filter's (filter.nhc, odometer, standstill)
  nhc: true                          # non-holonomic factor at each moving keyframe (where filter.nhc is on)
  odometer: true                     # odometer factor at each keyframe with a wheel speed (filter.odometer)
  standstill: true                   # zero velocity and zero rotation at the standstills the prefilter found
  zero_rotation_sd_rad: 1.0e-5       # zero-rotation 1-sigma between standstill keyframes [rad per interval]
solver:
  max_iterations: 30
  lambda_initial: 1.0e-9             # DESIGN pitfall 3: small initial damping converges fastest
  lambda_factor: 10.0
  lambda_max: 1.0e+10
  relative_error_tol: 1.0e-6         # stop when the error falls by less than this fraction
  absolute_error_tol: 1.0e-3         # ... or by less than this (0.5 chi-square units)
  step_tol: 1.0e-10                  # stop when the scaled step norm falls below this
covariance: true                     # marginal sigmas of trajectory, biases, calibration
calibration_output:                  # bins500 calibrate (bins500_graph/calibration/observability.py, docs/calibration-output.md)
  max_sd_ratio: 0.5                  # posterior/prior sigma above this: not observable on this drive
  max_abs_correlation: 0.9           # |correlation| above this with a non-observable parameter: not refined
  max_pair_correlation: 0.99         # |correlation| above this between two observable ones: neither refined
  max_prior_sigma: 3.0               # correction more sigma than the factory prior admits: inconsistent, not refined
  correlations_listed: 3             # strongest correlation partners named per parameter
  gyro_bias_instability_dph: 0.01    # in-run bias instability (Gauss-Markov sigma; the class figure of
                                     # filter.drift_model, docs/sensor-defaults.md): its drive mean is
  gyro_bias_instability_tau_s: 1800.0  # added to the refined bias sigma (the constant part is what
  accel_bias_instability_mg: 0.005   # the file keeps; the drive's mean of the wander is not separable)
  accel_bias_instability_tau_s: 900.0
  gyro_bias_repeatability_dph: null  # joint calibration: run-to-run (turn-on) spread of a drive's constant
  accel_bias_repeatability_mg: null  # bias about the unit's, beyond the drive mean of the wander above; the
                                     # prior tying the drives' turn-on biases. null: the calibration file's
                                     # gyro.bias_repeatability_dph / accel.bias_repeatability_mg (the unit's
                                     # model), 0 where the file has none (docs/calibration-planning.md)
_schema:
  keyframe_interval_s: {min: 0.0}
  noise.gyro_arw_deg_rth: {type: float, nullable: true, min: 0.0}
  noise.accel_vrw_mps_rth: {type: float, nullable: true, min: 0.0}
  bias_model: {choices: [near_constant, filter, gauss_markov, random_walk]}
  calibration_states: {choices: [none, scale, misalign, scale_misalign, custom]}
  gnss.min_fix: {min: 0, max: 4}
  gnss.robust_kernel: {choices: [huber, cauchy, none]}
  gnss.robust_threshold: {min: 0.0}
  alignment.fine_s: {type: float, nullable: true, min: 0.0}
  solver.max_iterations: {min: 1}
  calibration_output.max_sd_ratio: {min: 0.0}
  calibration_output.max_abs_correlation: {min: 0.0, max: 1.0}
  calibration_output.max_pair_correlation: {min: 0.0, max: 1.0}
  calibration_output.max_prior_sigma: {min: 0.0}
  calibration_output.correlations_listed: {min: 0}
  calibration_output.gyro_bias_instability_dph: {min: 0.0}
  calibration_output.gyro_bias_instability_tau_s: {min: 0.0}
  calibration_output.accel_bias_instability_mg: {min: 0.0}
  calibration_output.accel_bias_instability_tau_s: {min: 0.0}
  calibration_output.gyro_bias_repeatability_dph: {type: float, nullable: true, min: 0.0}
  calibration_output.accel_bias_repeatability_mg: {type: float, nullable: true, min: 0.0}
