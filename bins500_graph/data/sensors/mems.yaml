# Simulator sensor preset: a tactical-grade MEMS IMU (for contrast with the FOG unit).
# Same schema as bins500.yaml; residual_* are magnitude ranges after the factory calibration.
schema_version: 1
name: mems
model: "tactical MEMS IMU (simulated)"
gnss_receiver: "simulated code-DGNSS receiver"
factory_calibration: demo-unit-factory.yaml
gyro:
  residual_bias_dph: [2.0, 10.0]
  residual_scale_ppm: [300.0, 1000.0]
  residual_misalign_arcsec: [100.0, 400.0]
  residual_bias_temp_dph_per_c: [0.0, 0.1]
  residual_scale_temp_ppm_per_c: [0.0, 5.0]
  gm_sigma_dph: 1.0
  gm_tau_s: 300.0
  arw_deg_rth: 0.15
  quantum_arcsec: 0.1
  spike_per_h: 4.0
  spike_deg: 0.05
  stuck_per_h: 2.0
  stuck_samples: [1, 5]
accel:
  residual_bias_mg: [0.5, 2.0]
  residual_scale_ppm: [300.0, 1000.0]
  residual_misalign_arcsec: [100.0, 400.0]
  residual_bias_temp_mg_per_c: [0.0, 0.02]
  residual_scale_temp_ppm_per_c: [0.0, 5.0]
  gm_sigma_mg: 0.05
  gm_tau_s: 300.0
  vrw_mps_rth: 0.06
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
