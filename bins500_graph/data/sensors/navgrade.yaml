# Simulator sensor preset: a navigation-grade FOG IMU with an RTK receiver, for filter comparisons.
# The BINS-500 class datasheet figures of bins500.yaml (sources there and in docs/sensor-defaults.md) and
# the same unit spread, without the temperature dependence and faults, behind an identity factory
# calibration (every error is residual: a peer filter that applies no calibration sees the same increments
# as ours), and GNSS fixes with 2 cm white noise, no outliers.  A unit's realised noise is in
# meta.true_sensor_errors["noise"] (a peer told "the data's true values" reads them there).
schema_version: 2
name: navgrade
model: "navigation-grade FOG IMU (simulated)"
gnss_receiver: "simulated RTK receiver (2 cm)"
factory_calibration: navgrade-identity.yaml     # in bins500_graph/data/calib/
unit_spread:
  residual_ln_sd: 0.35
  white_ln_sd: 0.2
  gm_sigma_ln_sd: 0.3
  gm_tau_ln_sd: 0.5
gyro:
  residual_bias_dph: 0.2
  residual_scale_ppm: 200.0
  residual_misalign_arcsec: 35.0
  residual_bias_temp_dph_per_c: 0.0
  residual_scale_temp_ppm_per_c: 0.0
  gm_sigma_dph: 0.01
  gm_tau_s: 1800.0
  arw_deg_rth: 0.005
  quantum_arcsec: 0.01
  spike_per_h: 0.0
  spike_deg: 0.0
  stuck_per_h: 0.0
  stuck_samples: [1, 1]
accel:
  residual_bias_mg: 0.1
  residual_scale_ppm: 100.0
  residual_misalign_arcsec: 35.0
  residual_bias_temp_mg_per_c: 0.0
  residual_scale_temp_ppm_per_c: 0.0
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
