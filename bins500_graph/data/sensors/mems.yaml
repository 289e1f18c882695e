# Simulator sensor preset: a tactical-grade MEMS IMU (for contrast with the FOG unit), resembling the
# Safran (Sensonor) STIM300.  Same schema as bins500.yaml: 1-sigma datasheet figures, drawn per unit_seed
# log-normally with the spreads of unit_spread (the realised values in meta.true_sensor_errors).
# Source [S3]: STIM300 datasheet (safran-navigation-timing.com, stim300-datasheets r9) as quoted by NavToolkit
# (is4s.github.io/NavToolkit, stim300_model, 10 g accelerometers): gyro bias instability 0.5 deg/h, ARW
# 0.15 deg/rth, scale factor 500 ppm, bias over static temperature 5 deg/h, misalignment 1 mrad; accelerometer
# bias instability 0.05 mg, VRW 0.06 m/s/rth, scale factor 300 ppm, bias on/off repeatability 0.75 mg,
# misalignment 1 mrad.  Sensonor's FAQ (sensonor.com, help-menu/support/faq): ARW read at tau = 1 s and bias
# instability at the minimum of a 20 h Allan curve at 25 degC.  "assumed": the datasheet gives no figure.
schema_version: 2
name: mems
model: "tactical MEMS IMU (STIM300-like, simulated)"
gnss_receiver: "simulated code-DGNSS receiver"
factory_calibration: demo-unit-factory.yaml
unit_spread:
  residual_ln_sd: 0.35
  white_ln_sd: 0.2
  gm_sigma_ln_sd: 0.3
  gm_tau_ln_sd: 0.5
gyro:
  residual_bias_dph: 5.0                   # [S3] bias over static temperature 5 deg/h
  residual_scale_ppm: 500.0                # [S3] scale-factor accuracy 500 ppm
  residual_misalign_arcsec: 206.0          # [S3] 1 mrad
  residual_bias_temp_dph_per_c: 0.05       # assumed (temperature-compensated part; [S3] 10 deg/h over gradients)
  residual_scale_temp_ppm_per_c: 2.0       # assumed
  gm_sigma_dph: 0.5                        # [S3] bias instability 0.5 deg/h
  gm_tau_s: 300.0                          # assumed
  arw_deg_rth: 0.15                        # [S3]
  quantum_arcsec: 0.1
  spike_per_h: 4.0
  spike_deg: 0.05
  stuck_per_h: 2.0
  stuck_samples: [1, 5]
accel:
  residual_bias_mg: 0.75                   # [S3] bias on/off repeatability 0.75 mg
  residual_scale_ppm: 300.0                # [S3]
  residual_misalign_arcsec: 206.0          # [S3] 1 mrad
  residual_bias_temp_mg_per_c: 0.01        # assumed
  residual_scale_temp_ppm_per_c: 2.0       # assumed
  gm_sigma_mg: 0.05                        # [S3] bias instability 0.05 mg
  gm_tau_s: 300.0                          # assumed
  vrw_mps_rth: 0.06                        # [S3]
  quantum_mps: 1.0e-5
  spike_per_h: 4.0
  spike_mps: 0.05
  stuck_per_h: 2.0
  stuck_samples: [1, 5]
imu:
  dropped_per_h: 2.0
temperature:
  start_c: 15.0
  end_c: 40.0
  tau_s: 900.0
  ripple_c: [0.5, 0.2]
  ripple_period_s: [900.0, 97.0]
gnss:
  sd_horizontal_m: 0.5
  sd_vertical_m: 1.0
  sd_vel_mps: 0.05
  fix: dgnss
  num_sats: [7, 12]
  outlier_fraction: 0.005
  outlier_m: [5.0, 30.0]
installation:
  boresight_rpy_deg: [0.5, -0.3, 1.0]
  lever_imu_to_ant_m: [0.5, 0.2, -1.2]
  lever_imu_to_vehicle_ref_m: [-1.3, 0.0, 0.6]
odometer:
  rate_hz: 10.0
  residual_scale_ppm: [2000.0, 10000.0]
  sd_mps: 0.02
  quantum_mps: 0.01
