# Filter and smoother configuration for the onavdata HGuide n380 car drives (tactical MEMS IMU, HG4930 class,
# 100 Hz increments; single-point GNSS at 1 Hz with ~0.5-1.2 m sigma).  Used by bench/bench_onav.py:
#   bins500 calibrate REC.mcap --calib FACTORY.yaml --config bench/onav_filter.yaml -o NEW.yaml --out RUN/
# Noise: the HG4930 class (gyro ARW about 0.04 deg/rth, VRW about 0.03 m/s/rth) inflated for a car floor mount.
filter:
  state_set: scale21
  alignment:
    in_motion_min_speed_mps: 3.0
    in_motion_heading_sd_deg: 5.0
    in_motion_level_sd_deg: 0.5
  noise:
    gyro_arw_deg_rth: 0.15
    accel_vrw_mps_rth: 0.1
  drift_model:
    # measured at the standstills (bench/out/onav.md): the gyro y bias rises by about 13 deg/h in the first
    # 2-4 min after switch-on (warm-up) and holds within about 2 deg/h after; 2 deg/h/rth (0.4 deg/h in 150 s)
    # could not follow it.  30 deg/h/rth: 6 deg/h (1 sigma) in 150 s.
    gyro_bias_diffusion_dph_per_rth: 30.0
    accel_bias_diffusion_mg_per_rth: 0.05
  prior:
    use_calibration_sd: false
    gyro_bias_sd_dph: 150.0          # the standstills measure 25-120 deg/h (bench/out/onav.md): 20 was 6 sigma off
    accel_bias_sd_mg: 3.0
    gyro_scale_sd_ppm: 2000.0
    accel_scale_sd_ppm: 2000.0
  gnss:
    pos_sd_floor_m: 0.3
    vel_sd_floor_mps: 0.03
prefilter:
  predictor: two_sided
  predictor_half_window_samples: 4
smoother:
  bias_model: filter
  prior:
    gyro_bias_sd_dph: 150.0          # the standstills measure 25-120 deg/h (bench/out/onav.md): 20 was 6 sigma off
    accel_bias_sd_mg: 3.0
    gyro_scale_sd_ppm: 2000.0
    accel_scale_sd_ppm: 2000.0
    gyro_misalign_sd_arcsec: 600.0
    accel_misalign_sd_arcsec: 600.0
  gnss:
    pos_sd_floor_m: 0.3
    vel_sd_floor_mps: 0.03
  calibration_output:
    gyro_bias_instability_dph: 5.0     # the drive mean of the warm-up drift is not separable from the constant
    gyro_bias_instability_tau_s: 300.0 # part: measured standstill-to-standstill changes of 2-13 deg/h
    accel_bias_instability_mg: 0.05
    accel_bias_instability_tau_s: 600.0
