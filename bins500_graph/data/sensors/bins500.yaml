# Simulator sensor preset: a BINS-500-class unit (fibre-optic gyros, quartz pendulous accelerometers).
# Every figure is a 1-sigma *datasheet* figure of the class, with its source (docs/sensor-defaults.md has the
# table and the references).  The filter and smoother defaults (bins500_graph/data/config/filter.yaml,
# smoother.yaml) are the same figures.  A simulated unit is not its datasheet: per unit_seed it draws every
# figure log-normally, value = figure * exp(ln_sd * n - ln_sd^2), n ~ N(0, 1) (the figure is the RMS over
# units, as a datasheet's 1 sigma describes the population), with the spreads of unit_spread (the residual
# calibration errors per component with a random sign, the noise per axis); the realised values are
# recorded in meta.true_sensor_errors.  The unit's true parameters are factory calibration + residual.
# Units are in the keys.
#
# Sources: [P] Chernodarov et al., semi-natural testing of the BINS-500 software (shared/seed): residual
# random drift of the BINS-500 FOGs 0.1-0.3 deg/h, accelerometers about 1e-4 g.  [H9] Honeywell HG9900
# brochure as quoted by NavToolkit (is4s.github.io/NavToolkit, hg9900_model): gyro bias 0.0035 deg/h,
# ARW 0.002 deg/rth, accelerometer bias 25 ug, scale factor 100 ppm (a navigation-grade RLG unit, one class
# above).  [FS] iMAR IMU-FSAS (FOG), Hindawi Math. Probl. Eng. 2013/435286 table 6: gyro bias 0.75 deg/h,
# ARW 0.1 deg/rth, accelerometer bias 1000 ug, VRW 0.03 m/s/rth (a tactical FOG unit, one class below).
# [H17] Honeywell HG1700 as quoted by NavToolkit (hg1700_model): VRW 0.065 ft/s/rth = 0.020 m/s/rth.
# [RF] navigation-grade resonant FOG, Photonics Research (m.researching.cn OJ991829ea9e19fb1c): bias
# instability 0.009 deg/h with ARW 0.0093 deg/rth.  "assumed": no published figure found; the reason is given.
schema_version: 2
name: bins500
model: "BINS-500 (GIUS-500 FOG IMU, simulated)"
gnss_receiver: "simulated code-DGNSS receiver"
factory_calibration: demo-unit-factory.yaml   # in bins500_graph/data/calib/
unit_spread:                               # standard deviation of ln(unit value / figure)
  residual_ln_sd: 0.35                     # residual calibration components: 95 % of the magnitudes within
                                           # x0.44 .. x1.76 of the figure
  white_ln_sd: 0.2                         # ARW, VRW per axis: 95 % within x0.65 .. x1.42
  gm_sigma_ln_sd: 0.3                      # in-run bias instability per axis
  gm_tau_ln_sd: 0.5                        # Gauss-Markov correlation time per axis (poorly known)
gyro:
  residual_bias_dph: 0.2                   # [P] 0.1-0.3 deg/h run-to-run residual drift: the centre as 1 sigma
  residual_scale_ppm: 200.0                # assumed: [P] gives none; between [H9] RLG 5 ppm and a MEMS 500 ppm
  residual_misalign_arcsec: 35.0           # assumed: each of the 6 off-diagonal elements after the factory
  residual_bias_temp_dph_per_c: 0.001      # assumed: residual thermal drift after the factory thermal model
  residual_scale_temp_ppm_per_c: 0.1       # assumed
  gm_sigma_dph: 0.01                       # in-run instability, first-order Gauss-Markov: between [H9] 0.0035
                                           # and [RF] 0.009 deg/h, a twentieth of [P]'s run-to-run drift
  gm_tau_s: 1800.0                         # assumed
  arw_deg_rth: 0.005                       # angle random walk: between [H9] 0.002 and [RF] 0.0093 deg/rth
  quantum_arcsec: 0.01                     # angle-increment quantum (running sum quantised)
  spike_per_h: 2.0                         # rare faults
  spike_deg: 0.01                          # added to one increment (magnitude up to this)
  stuck_per_h: 1.0
  stuck_samples: [1, 5]
accel:
  residual_bias_mg: 0.1                    # [P] about 1e-4 g
  residual_scale_ppm: 100.0                # [H9] 100 ppm
  residual_misalign_arcsec: 35.0           # assumed
  residual_bias_temp_mg_per_c: 0.0005      # assumed
  residual_scale_temp_ppm_per_c: 0.1       # assumed
  gm_sigma_mg: 0.005                       # assumed: 5 ug in-run instability, a fifth of [H9]'s 25 ug bias
  gm_tau_s: 900.0                          # assumed
  vrw_mps_rth: 0.01                        # quartz pendulous: half [H17] 0.020, a third of [FS] 0.03 m/s/rth
  quantum_mps: 1.0e-6                      # velocity-increment quantum
  spike_per_h: 2.0
  spike_mps: 0.02
  stuck_per_h: 1.0
  stuck_samples: [1, 5]
imu:
  dropped_per_h: 1.0                       # whole samples missing from the log
temperature:
  start_c: 15.0                            # warm-up from start_c towards end_c
  end_c: 35.0
  tau_s: 1200.0
  ripple_c: [0.3, 0.1]                     # small variations: sinusoids with random phase
  ripple_period_s: [900.0, 97.0]
gnss:
  sd_horizontal_m: 0.5
  sd_vertical_m: 1.0
  sd_vel_mps: 0.05
  fix: dgnss                               # none | single | dgnss | rtk_float | rtk_fixed
  num_sats: [7, 12]
  outlier_fraction: 0.005                  # multipath outliers
  outlier_m: [5.0, 30.0]
installation:
  boresight_rpy_deg: [0.5, -0.3, 1.0]      # IMU-to-vehicle mounting R_vb = Rz Ry Rx of these
  lever_imu_to_ant_m: [0.5, 0.2, -1.2]     # antenna phase centre from the IMU origin, IMU axes
  lever_imu_to_vehicle_ref_m: [-1.3, 0.0, 0.6]   # the car's reference point (rear-axle centre on the road)
                                           # from the IMU origin, IMU axes: the IMU rides 1.3 m ahead of it
odometer:                                  # wheel speed of the reference point (simulate(odometer=True))
  rate_hz: 10.0
  residual_scale_ppm: [2000.0, 10000.0]    # tyre-radius error 0.2-1 %, random sign per seed
  sd_mps: 0.02                             # white noise
  quantum_mps: 0.01                        # speed resolution
