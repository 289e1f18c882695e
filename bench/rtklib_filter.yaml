# Filter configuration for the real rtklib-drive-0708 (low-cost MEMS IMU + u-blox RTK at 4 Hz).
# Noise from the publisher's figures (gyro 0.0038 deg/s/rtHz, accel 70 ug/rtHz, gyro bias walk
# 3.8e-5 deg/s^2/rtHz, accel bias instability 7 ug/rtHz); priors cover the visible errors (gyro bias
# 0.1-0.19 deg/s, about 1.3 % accelerometer scale/bias error).
# Used as: bins500 evaluate REC.mcap --config bench/rtklib_filter.yaml --outage 15 --period 60 --out RUN/
#          bins500 calibrate REC.mcap --calib FACTORY.yaml --config bench/rtklib_filter.yaml -o NEW.yaml --out RUN/
# (bench/bench_real_rtklib.py runs both; docs/real-data.md has the numbers).
filter:
  state_set: scale21
  alignment:
    in_motion_min_speed_mps: 3.0
    in_motion_heading_sd_deg: 5.0
    in_motion_level_sd_deg: 1.0
  noise:                             # the datasheet figures (0.228 deg/rth, 0.042 m/s/rth) let the filter
    gyro_arw_deg_rth: 3.0            # diverge in the 30-50 deg/s turns: vibration and g-sensitivity
    accel_vrw_mps_rth: 0.5           # of the car-mounted MEMS unit; these were tuned on this drive
  drift_model:
    gyro_bias_diffusion_dph_per_rth: 50.0
    accel_bias_diffusion_mg_per_rth: 0.42
  prior:
    use_calibration_sd: false
    gyro_bias_sd_dph: 1000.0
    accel_bias_sd_mg: 30.0
    gyro_scale_sd_ppm: 10000.0
    accel_scale_sd_ppm: 15000.0
  gnss:
    pos_sd_floor_m: 0.1                # IMU time tags from the logging PC jitter by ~10 ms (10 cm at 10 m/s)
    vel_sd_floor_mps: 0.1
    max_gap_s: 1.0
prefilter:
  # replay: the interpolating spike predictor.  The causal predictor (h = 8) flags the 30-50 deg/s turns of
  # this car-mounted MEMS unit as spikes and its repairs made the forward filter diverge (9,000 km).
  predictor: two_sided
  predictor_half_window_samples: 4
smoother:
  # mirror the filter's noise and drift model (a MEMS bias wanders: not the near-constant FOG model)
  bias_model: filter
  prior:
    # the identity "factory" calibration carries no sigma: these are the priors of the corrections.
    # Wide enough for a MEMS unit: the visible +1.3 % |f| error is 13,000 ppm of z scale or 13 mg of z bias.
    gyro_bias_sd_dph: 1000.0         # 0.28 deg/s
    accel_bias_sd_mg: 20.0
    gyro_scale_sd_ppm: 20000.0
    accel_scale_sd_ppm: 20000.0
    gyro_misalign_sd_arcsec: 3600.0  # 1 deg
    accel_misalign_sd_arcsec: 3600.0
  gnss:
    pos_sd_floor_m: 0.1              # as the filter: ~10 ms IMU time-tag jitter at 10 m/s
    vel_sd_floor_mps: 0.1
  calibration_output:
    gyro_bias_instability_dph: 20.0  # MEMS in-run wander (the filter's drift model over the drive)
    gyro_bias_instability_tau_s: 600.0
    accel_bias_instability_mg: 0.3
    accel_bias_instability_tau_s: 600.0
