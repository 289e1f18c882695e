# Forward filter (bins500_graph/filter/): alignment, robust error-state Kalman filter, outputs.
# Defaults; the keys define the schema.  Units are in the keys; converted to SI once on load.
model: phi                           # phi (NED phi-angle error model) or bins500-17 (the paper's 17-state
                                     # wander-azimuth model, bins500_graph/filter/wander17/)
state_set: full33                    # nav15, scale21, scale_misalign27, misalign27, scale_zmisalign29, full33
                                     # (bins500_graph/filter/state.py).  full33: the accelerometer
                                     # misalignments (35 arcsec = 170 urad) are as large as the tilt the filter
                                     # resolves; left out (scale_misalign27) they made it overconfident in tilt
                                     # (Monte-Carlo NEES/dof 3.4 on the demo drive, bench/bench_nees.py)
output_rate_hz: 10.0                 # trajectory output rate [Hz] (also written at GNSS epochs)
covariance_rate_hz: 10.0             # covariance propagation rate [Hz] (plus each measurement epoch)
alignment:
  coarse_s: null                     # end of coarse alignment from the start [s]; null = recording meta
  fine_s: null                       # end of fine alignment from the start [s]; null = recording meta
  min_static_fine_s: 60.0            # shorter standstill than this: in-motion alignment
  min_levelling_s: 1.0               # shortest standstill used for levelling [s]
  standstill_speed_mps: 0.3          # GNSS speed below this counts as standing still [m/s]
  fine_update_interval_s: 1.0        # zero-velocity / known-position / Earth-rate update step [s]
  zupt_sd_mps: 0.002                 # zero-velocity observation sigma [m/s]
  alignment_point_sd_m: 0.05         # known-position observation sigma [m]
  earth_rate_observation: true       # the paper's observation (1)
  earth_rate_noise_scale: 1.0        # its sigma = scale * gyro ARW * sqrt(step)
  in_motion_min_speed_mps: null      # also faster than this [m/s]; null: the course sigma alone decides
  in_motion_course_sd_max_deg: 3.0   # heading from the first GNSS epoch whose course over ground is known
                                     # to this: course sigma = velocity sigma / speed, so the minimum
                                     # speed follows from the receiver (0.05 m/s: 0.95 m/s; RTK default
                                     # 0.1 m/s: 1.9 m/s; positions only, 2 cm at 1 Hz: 0.3 m/s)
  in_motion_heading_sd_deg: 2.0      # land vehicle: heading minus course sigma (sideslip, residual
                                     # mounting yaw), added to the course sigma
  in_motion_heading_sd_free_deg: 30.0   # pedestrian, air, marine or unknown vehicle: the heading need not
                                     # follow the course (a handheld unit, crab angle); the GNSS velocity
                                     # updates narrow it over the next tens of seconds
  in_motion_level_sd_deg: 0.5        # tilt sigma after levelling on a short standstill
  no_standstill_level_window_s: 2.0  # no standstill: level on the mean specific force over this [s];
                                     # sigma from the mean GNSS acceleration over it (atan(a / g))
  no_standstill_level_sd_deg: 3.0    # ... the tilt sigma where GNSS cannot tell that acceleration
  standstill_gyro_bias: true         # in-motion: gyro bias = standstill mean rate (vertical Earth rate
                                     # removed, sigma Earth rate cos(lat)) when the prior sigma exceeds
                                     # 10 x Earth rate (MEMS) or the mean rate is 5 sigma beyond what the
                                     # prior and the Earth rate allow (flagged filter/prior_inconsistent)
  standstill_accel_bias: true        # in-motion: accelerometer error along the vertical = |f| - g at the
                                     # standstill when it is 5 sigma beyond the prior (flagged; the
                                     # accelerometer bias sigma widened to it)
  coarse_att_sd_floor_deg: 0.01      # lower bound of the coarse-alignment attitude sigma
# Noise, drift and priors: the published figures of the BINS-500 class, 1 sigma, not the simulator's unit
# (docs/sensor-defaults.md: the table, the sources, what is assumed).  [P] the BINS-500 paper (shared/seed):
# FOG residual drift 0.1-0.3 deg/h, accelerometers about 1e-4 g; [H9] Honeywell HG9900 (navigation-grade
# RLG): ARW 0.002 deg/rth, bias 0.0035 deg/h, accelerometer scale factor 100 ppm; [RF] a navigation-grade
# FOG: bias instability 0.009 deg/h at ARW 0.0093 deg/rth; [H17] HG1700 VRW 0.020 m/s/rth; [FS] iMAR
# IMU-FSAS VRW 0.03 m/s/rth.  `filter.tune: auto` (or --tune auto) replaces noise and drift_model by what
# the drive's standstills identify.
tune: none                           # none, or auto: ARW/VRW (and the bias drift where the standstills
                                     # bound it) identified from the drive's standstills before the run
noise:
  gyro_arw_deg_rth: 0.005            # angle random walk [deg/sqrt(h)]: between [H9] 0.002 and [RF] 0.0093
  accel_vrw_mps_rth: 0.01            # velocity random walk [(m/s)/sqrt(h)]: below [H17] 0.020 and [FS] 0.03
drift_model:
  drift_model_scale: 1.0             # multiplies every drift and diffusion coefficient (sweeps)
  gyro_bias_drift_per_h: 0.0         # Gauss-Markov coefficient beta = 1/tau [1/h]; 0 = random walk
  gyro_bias_diffusion_dph_per_rth: 0.02     # driving-noise density sqrt(q) [(deg/h)/sqrt(h)]: sqrt(2 sigma^2 / tau)
                                     # of the class's in-run instability 0.01 deg/h ([H9] 0.0035, [RF] 0.009)
                                     # over an assumed 1800 s
  accel_bias_drift_per_h: 0.0        # [1/h]
  accel_bias_diffusion_mg_per_rth: 0.015    # [mg/sqrt(h)]: 0.005 mg over 900 s (assumed: a fifth of [H9]'s 25 ug)
  scale_diffusion_ppm_per_rth: 0.0   # scale-factor random walk [ppm/sqrt(h)] (both triads)
  misalign_diffusion_arcsec_per_rth: 0.0    # misalignment random walk [arcsec/sqrt(h)]
prior:                               # residual sensor errors at start, 1-sigma (after the calibration applied)
  use_calibration_sd: false          # true: take the calibration file's sigmas where it has them (a unit's
                                     # file may be tighter than its class: the demo unit's states 100 ppm)
  gyro_bias_sd_dph: 0.2              # [P] 0.1-0.3 deg/h: the centre
  accel_bias_sd_mg: 0.1              # [P] about 1e-4 g
  gyro_scale_sd_ppm: 200.0           # assumed ([P] gives none): between [H9]'s RLG 5 ppm and a MEMS 500 ppm
  accel_scale_sd_ppm: 100.0          # [H9] 100 ppm
  gyro_misalign_sd_arcsec: 35.0      # assumed: residual after a factory calibration
  accel_misalign_sd_arcsec: 35.0     # assumed
init_truth:                          # init = truth: sigma of the initial navigation state
  pos_sd_m: 0.01
  vel_sd_mps: 0.005
  att_sd_deg: 0.005
gnss:
  use_position: true
  use_velocity: true
  min_fix: 1                         # lowest fix code used (1 single, 2 dgnss, 3 rtk float, 4 fixed)
  pos_sd_scale: 1.0                  # multiplies the receiver's position sigma
  vel_sd_scale: 1.0
  pos_sd_floor_m: 0.005
  vel_sd_floor_mps: 0.005
  vel_sd_default_mps: null           # where the receiver gives a velocity but no sigma; null: the
                                     # documented defaults by fix type (docs/importers.md), as for positions
  vel_window_s: null                 # the receiver's velocity is the mean velocity over this window about
                                     # its epoch [s]: the update compares it with the filter's velocity
                                     # through the IMU's velocity change over the window
                                     # (prefilter/velocity_window.py); null: the installation's
                                     # time.gnss_vel_window_s (0 where it has none: the velocity at the epoch)
  max_gap_s: 2.5                     # longer without a used GNSS update: mode ins_autonomous
nhc:                                 # non-holonomic constraint of land vehicles (docs/land-vehicle-aiding.md):
                                     # the vehicle reference point's lateral and vertical velocities are zero
  enabled: auto                      # auto: where the recording's installation.vehicle is land; true; false
  rate_hz: 2.0                       # updates per second, between GNSS epochs and through GNSS outages [Hz].
                                     # Measured (session 7, docs/land-vehicle-aiding.md "Update rate"): 5 Hz
                                     # is consistent and better on the rtklib drive (15 s outages 10.88 ->
                                     # 7.70 m at 2x its datasheet noise, tuned 3.76 -> 3.42 m) and the
                                     # simulated land drives, but the forward gains more than the smoother
                                     # (keyframes 1 s): issue 5's smoothed <= 0.25 forward fails on
                                     # tests/test_evaluate_smoothed.py (0.085 / 0.336 m = 0.254); kept at 2
  sd_lateral_mps: 0.1                # 1-sigma of the lateral velocity (tyre slip, vibration) [m/s]
  sd_vertical_mps: 0.1               # 1-sigma of the vertical velocity (suspension, road) [m/s]
  correlation_time_s: 0.1            # correlation time of those violations [s]; 0: white.  Updates closer
                                     # than 2 tau are not independent: each sigma is widened by
                                     # sqrt(max(1, 2 tau rate)) (the filter at rate_hz, the smoother at its
                                     # keyframe spacing), so that faster updates add no information.  0.1 s:
                                     # the smallest that keeps the rtklib drive's --tune auto run consistent
                                     # (10 Hz white: 3 RTK fixes rejected at 465.75-466.25 s, the constraint
                                     # pulling the filter off at 11.7 m/s; 0.1 s or 5 Hz: none), and the
                                     # heave/pitch mode of a car body (1-1.5 Hz: 1 / (2 pi f) = 0.1-0.16 s)
  unknown_ref_lever_m: 2.0           # reference point unknown: the prior 1-sigma of its lever-arm states
                                     # (reference_point_states), else the IMU origin with the sigmas widened
                                     # by |omega x| this lever (e.g. 0.5 m/s at 15 deg/s) [m]
  reference_point_states: true       # reference point unknown: estimate the lever arm from the IMU to it
                                     # (3 states, IMU axes; the lateral velocity omega x l in turns shows it)
  min_speed_mps: 1.0                 # slower: no update (stops are the standstill detector's) [m/s]
  min_distance_m: 5.0                # the first metres after the navigation start: no update [m]
  max_yaw_rate_dps: 90.0             # faster yaw (a skid or spin): no update [deg/s]
  max_lateral_accel_mps2: 6.0        # larger centripetal acceleration |v_x omega_z| (a skid): no update
  reject_reversing: true             # backwards faster than min_speed_mps: no update
  mount_states: true                 # estimate the residual mounting pitch and heading (boresight) of R_vb
  mount_sd_deg: 1.0                  # their prior 1-sigma [deg]
  mount_diffusion_deg_per_rth: 0.0   # their random walk [deg/sqrt(h)]
odometer:                            # wheel speed of the reference point (the recording's odometer table)
  enabled: auto                      # auto: where the recording has an odometer table; true; false
  rate_hz: 2.0                       # at most this many updates per second [Hz]
  sd_mps: 0.05                       # 1-sigma where the table gives none [m/s]
  sd_floor_mps: 0.01                 # lower bound of the sigma [m/s]
  scale_state: true                  # estimate the odometer scale-factor error
  scale_sd_ppm: 20000.0              # its prior 1-sigma (tyre radius) [ppm]
  scale_diffusion_ppm_per_rth: 0.0   # its random walk [ppm/sqrt(h)]
standstill:                          # zero-velocity and zero-angular-rate updates at the standstills the
                                     # prefilter stage found (prefilter.standstill), any vehicle
  enabled: true
  rate_hz: 1.0                       # updates per second of standstill [Hz]
  zupt_sd_mps: 0.005                 # zero-velocity sigma [m/s]
  zaru: true                         # zero angular rate: the gyros measure Earth rate plus bias
  zaru_sd_floor_dph: 1.0             # lower bound of its sigma (sway at a stop) [deg/h]; the sigma is
                                     # hypot(gyro ARW / sqrt(interval), this)
  max_speed_mps: 1.0                 # the filter faster than this (and 3 sigma): no update (a cruise that
                                     # the IMU cannot tell from a stop) [m/s]
robust:
  enabled: true
  gate_inflate_prob: 0.999           # chi-square quantile above which R is inflated by NIS/gate
  gate_reject_prob: 0.999999         # chi-square quantile above which the update is rejected
  max_consecutive_rejections: 10     # then accept with inflation (divergence, not an outlier)
  monitor_window: 60                 # updates in the NIS running mean
  monitor_threshold: 5.0             # running mean NIS/dof above this inflates the nav covariance
  pos_sd_max_m: 1.0e+5                # covariance bounds (divergence guard)
  vel_sd_max_mps: 1000.0
  att_sd_max_deg: 30.0
  sd_min_fraction: 1.0e-6            # lower bound of each sigma as a fraction of its initial value
  # divergence protection (bins500_graph/filter/recovery.py, docs/reliability.md): a filter locked out
  # of its aiding by its own optimistic covariance is re-initialised from GNSS
  reinit_after_rejections: 8         # GNSS epochs of one kind in a row beyond the reject gate, and ...
  reinit_nis_factor: 10.0            # ... their innovations of one sign in an axis, or their median NIS
                                     # above this many times the gate: re-initialise (flagged filter/reinit)
  reinit_att_sd_deg: 2.0             # tilt sigma after a re-initialisation, at least
  reinit_heading_sd_deg: 10.0        # heading sigma after one where the course is not good enough, at least
  reinit_sensor_sd_factor: 10.0      # sensor sigmas widened to max(current, prior) x this ** (k-th one)
  nonfinite_reset: true              # a non-finite state resets from the next GNSS fix (flagged
                                     # filter/nonfinite_reset); false: stop with a one-line error
_schema:
  model: {choices: [phi, bins500-17]}
  tune: {choices: [none, auto]}
  state_set: {choices: [nav15, scale21, scale_misalign27, misalign27, scale_zmisalign29, full33]}
  output_rate_hz: {min: 0.0}
  covariance_rate_hz: {min: 0.0}
  alignment.coarse_s: {type: float, nullable: true, min: 0.0}
  alignment.fine_s: {type: float, nullable: true, min: 0.0}
  alignment.in_motion_min_speed_mps: {type: float, nullable: true, min: 0.0}
  alignment.in_motion_course_sd_max_deg: {min: 0.0}
  alignment.no_standstill_level_window_s: {min: 0.0}
  gnss.min_fix: {min: 0, max: 4}
  gnss.vel_sd_default_mps: {type: float, nullable: true, min: 0.0}
  robust.gate_inflate_prob: {min: 0.0, max: 1.0}
  robust.gate_reject_prob: {min: 0.0, max: 1.0}
  robust.reinit_after_rejections: {min: 1}
  robust.reinit_sensor_sd_factor: {min: 1.0}
  nhc.enabled: {type: switch, choices: [auto, true, false]}
  nhc.rate_hz: {min: 0.0}
  nhc.correlation_time_s: {min: 0.0}
  odometer.enabled: {type: switch, choices: [auto, true, false]}
  odometer.rate_hz: {min: 0.0}
  standstill.rate_hz: {min: 0.0}
