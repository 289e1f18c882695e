# Simulator sensor preset: a navigation-grade FOG IMU with an RTK receiver, for filter comparisons.
# The BINS-500 unit's residual errors and noise (bins500.yaml) without its temperature dependence and
# faults, behind an identity factory calibration (every error is residual: a peer filter that applies no
# calibration sees the same increments as ours), and GNSS fixes with 2 cm white noise, no outliers.
# Same schema as bins500.yaml; residual_* are magnitude ranges after the factory calibration.
schema_version: 1
name: navgrade
model: "navigation-grade FOG IMU (simulated)"
gnss_receiver: "simulated RTK receiver (2 cm)"
factory_calibration: navgrade-identity.yaml     # in bins500_graph/data/calib/
gyro:
  residual_bias_dph: [0.1, 0.3]
  residual_scale_ppm: [100.0, 300.0]
  residual_misalign_arcsec: [10.0, 60.0]
  residual_bias_temp_dph_per_c: [0.0, 0.0]
  residual_scale_temp_ppm_per_c: [0.0, 0.0]
  gm_sigma_dph: 0.01
  gm_tau_s: 1800.0
  arw_deg_rth: 0.004
  quantum_arcsec: 0.01
  spike_per_h: 0.0
  spike_deg: 0.0
  stuck_per_h: 0.0
  stuck_samples: [1, 1]
accel:
  residual_bias_mg: [0.05, 0.15]
  residual_scale_ppm: [50.0, 150.0]
  residual_misalign_arcsec: [10.0, 60.0]
  residual_bias_temp_mg_per_c: [0.0, 0.0]
  residual_scale_temp_ppm_per_c: [0.0, 0.0]
  gm_sigma_mg: 0.005
  gm_tau_s: 900.0
  vrw_mps_rth: 0.01
  quantum_mps: 1.0e-6
  spike_per_h: 0.0
  spike_mps: 0.0
  stuck_per_h: 0.0
  stuck_samples: [1, 1]
imu:
  dropped_per_h: 0.0
temperature:
  start_c: 25.0
  end_c: 25.0
  tau_s: 1200.0
  ripple_c: [0.0]
  ripple_period_s: [900.0]
gnss:
  sd_horizontal_m: 0.02
  sd_vertical_m: 0.02
  sd_vel_mps: 0.01
  fix: rtk_fixed
  num_sats: [12, 20]
  outlier_fraction: 0.0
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
