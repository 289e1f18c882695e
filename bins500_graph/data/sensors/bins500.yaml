# Simulator sensor preset: a BINS-500-class unit (fibre-optic gyros, quartz pendulous accelerometers).
# Every "residual_*" range is the magnitude of the error left after the factory calibration; the
# simulator draws each component uniformly in [lo, hi] with a random sign (per seed).  The unit's
# true parameters are factory calibration + residual.  Units are in the keys.
schema_version: 1
name: bins500
model: "BINS-500 (GIUS-500 FOG IMU, simulated)"
gnss_receiver: "simulated code-DGNSS receiver"
factory_calibration: demo-unit-factory.yaml   # in bins500_graph/data/calib/
gyro:
  residual_bias_dph: [0.1, 0.3]            # run-to-run residual drift
  residual_scale_ppm: [100.0, 300.0]
  residual_misalign_arcsec: [10.0, 60.0]   # each of the 6 off-diagonal elements
  residual_bias_temp_dph_per_c: [0.0, 0.002]
  residual_scale_temp_ppm_per_c: [0.0, 0.2]
  gm_sigma_dph: 0.01                       # in-run bias instability: first-order Gauss-Markov
  gm_tau_s: 1800.0
  arw_deg_rth: 0.004                       # angle random walk
  quantum_arcsec: 0.01                     # angle-increment quantum (running sum quantised)
  spike_per_h: 2.0                         # rare faults
  spike_deg: 0.01                          # added to one increment (magnitude up to this)
  stuck_per_h: 1.0
  stuck_samples: [1, 5]
accel:
  residual_bias_mg: [0.05, 0.15]           # about 1e-4 g
  residual_scale_ppm: [50.0, 150.0]
  residual_misalign_arcsec: [10.0, 60.0]
  residual_bias_temp_mg_per_c: [0.0, 0.001]
  residual_scale_temp_ppm_per_c: [0.0, 0.2]
  gm_sigma_mg: 0.005                       # 5 ug bias instability
  gm_tau_s: 900.0
  vrw_mps_rth: 0.01                        # velocity random walk (about 17 ug/rtHz)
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
