# rtklib-drive-0708 with the gyro/accelerometer white noise at 2x the publisher's figures (issue 16's
# acceptance: forward <= 3 m, smoothed <= 0.5 m at 15 s outages every 60 s): smoothed met, forward not; docs/real-data.md, "At 2x the datasheet white noise".  Publisher: gyro 0.0038 deg/s/rtHz (0.228 deg/rth), accel 70 ug/rtHz
# (0.042 m/s/rth), gyro bias walk 3.8e-5 deg/s^2/rtHz (8.2 deg/h/rth), accel bias instability 7 ug/rtHz.
# The unit standing still with the engine running already shows 3.5x the ARW and 6.6-8.4x the VRW
# (--tune auto's standstill read-off: 0.806 deg/rth, 0.351 m/s/rth): at 2x the filter is told less white
# noise than the sensor has at rest, and its outage NEES/dof is 8-9 (bench/nhc_consistency.py).
# Used as: bins500 evaluate REC.mcap --config bench/rtklib_filter_2x.yaml --outage 15 --period 60 --out RUN/
filter:
  state_set: scale21
  alignment:
    in_motion_min_speed_mps: 3.0
    in_motion_heading_sd_deg: 5.0
    in_motion_level_sd_deg: 1.0
  noise:
    gyro_arw_deg_rth: 0.456            # 2x 0.228
    accel_vrw_mps_rth: 0.084           # 2x 0.042
  drift_model:                         # bench/rtklib_filter.yaml's drift (not limited by the acceptance): a car-
    gyro_bias_diffusion_dph_per_rth: 50.0   # mounted MEMS bias wanders with temperature and vibration; the
    accel_bias_diffusion_mg_per_rth: 0.42   # drive's 32 s of stops cannot identify a drift (identify: white only)
  nhc:                                 # the package's correlation time 0.1 s: 25 Hz carries the information of
    rate_hz: 25.0                      # 5 Hz, finer spaced (forward 5.84 m; 5 Hz: 7.77 m; 25 Hz white: 5.52 m,
    sd_lateral_mps: 0.05               # but 10 Hz white already holds the --tune auto run off the RTK track)
    sd_vertical_mps: 0.05              # the innovations' own size: NIS/dof 0.4-0.6 at 0.1 m/s
  prior:
    use_calibration_sd: false
    gyro_bias_sd_dph: 1000.0
    accel_bias_sd_mg: 30.0
    gyro_scale_sd_ppm: 10000.0
    accel_scale_sd_ppm: 15000.0
  gnss:
    pos_sd_floor_m: 0.1                # IMU time tags from the logging PC jitter by ~10 ms (0.03 m / 0.05 m/s: 13.8 m)
    vel_sd_floor_mps: 0.1
    max_gap_s: 1.0
prefilter:
  predictor: two_sided
  predictor_half_window_samples: 4
smoother:
  bias_model: filter
  prior:
    gyro_bias_sd_dph: 1000.0
    accel_bias_sd_mg: 20.0
    gyro_scale_sd_ppm: 20000.0
    accel_scale_sd_ppm: 20000.0
    gyro_misalign_sd_arcsec: 3600.0
    accel_misalign_sd_arcsec: 3600.0
  # gnss: the package's floors (0.005 m, 0.005 m/s): the receiver's own 1-2 cm sigmas decide.  The 0.1 m floor
  # of bench/rtklib_filter.yaml assumed ~10 ms IMU time-tag jitter, but the importer times the samples by the
  # IMU's own 1 ms tick through a clock fit (docs/importers.md), not by the PC's arrival time.  Smoothed 15 s:
  # floors 0.1 / 0.05 / 0.02 / 0.01 / 0.005 m -> 0.745 / 0.583 / 0.477 / 0.418 / 0.418 m.  The forward filter
  # keeps 0.1 (told 2x, it is overconfident: 0.02 m gives 25.8 m forward)
  calibration_output:
    gyro_bias_instability_dph: 20.0
    gyro_bias_instability_tau_s: 600.0
    accel_bias_instability_mg: 0.3
    accel_bias_instability_tau_s: 600.0
