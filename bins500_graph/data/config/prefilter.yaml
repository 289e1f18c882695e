# Robust prefilter of the IMU increments (bins500_graph/prefilter/robust.py).  Defaults; the keys define
# the schema.  Order of operations: non-finite repair -> dropped/stuck/noise-level checks -> spike
# check and repair -> optional smoothing -> calibration.
enabled: true
predictor: two_sided                 # two_sided (interpolating from both neighbours; replay)
                                     # or causal (extrapolating from past samples; real-time)
predictor_half_window_samples: 4     # two_sided: samples each side; causal: uses twice as many past
                                     # (causal needs 8, i.e. 16 past samples, to meet the 1 kHz targets;
                                     # with 4 its prediction noise lets repairs cascade)
predictor_degree: 2                  # degree of the local least-squares polynomial
spike_threshold_sigma: 5.5           # |normalised prediction residual| above this is a spike
max_passes: 4                        # detection/repair passes (clusters of spikes)
repair_spikes: true                  # replace spikes by their prediction
noise_block_s: 1.0                   # block of the running robust (MAD) residual sigma [s]
noise_reference_s: 30.0              # preceding span giving the reference noise level [s]
noise_jump_ratio: 3.0                # block sigma / reference above this (or below 1/this): noise_level
stuck_min_samples: 10                # an axis repeating its exact raw value this often may be stuck
stuck_probability_max: 1.0e-6        # ... flagged when the noise level makes such a run this unlikely
dropped_dt_ratio: 1.5                # gap in t_s or dt above this times the nominal dt: dropped
gyro_quantum_rad: null               # angle-increment LSB [rad]; null = detect from the data, 0 = none
accel_quantum_mps: null              # velocity-increment LSB [m/s]; null = detect, 0 = none
sigma_floor_relative: 1.0e-6         # sigma floor relative to the block's mean |increment| (ideal data)
gyro_min_noise_rad_rts: 3.0e-8      # below this measured white noise (0.0001 deg/sqrt(h), far below any real
                                     # gyro) a channel is noise-free (ideal data): no fault checks on it
accel_min_noise_mps_rts: 1.0e-6      # likewise for the accelerometers (0.1 ug/sqrt(Hz))
smoothing_order: 0                   # Butterworth order; 0 = off (smoothing delays the signal)
smoothing_cutoff_hz: 50.0            # Butterworth -3 dB frequency [Hz]
apply_calibration: true              # u = (I + E(T))^-1 (raw - b(T) dt)
standstill:                          # standstill detector (bins500_graph/prefilter/standstill.py): the GLRT
                                     # (SHOE) of Skog et al. 2010 over a sliding window, thresholds from the
                                     # filter's noise model and the initial standstill; the forward filter and
                                     # the smoother share its segments (CleanImu.standstills)
  enabled: true
  window_s: 0.5                      # detector window [s]
  stationary_quantile: 0.999         # a window at rest passes with this probability (chi-square gate)
  min_duration_s: 2.0                # shorter runs of still windows are not a standstill [s]
  trim_s: 0.25                       # trimmed from both ends of each standstill [s]
  bridge_s: 1.0                      # a window at rest fails the 0.999 gate now and then: gaps of moving
                                     # samples this short between still ones are closed [s]
  noise_scale: 1.0                   # multiplies the noise model's per-sample sigmas
  reference_min_s: 1.0               # an initial standstill this long gives the gravity and gyro references [s]
  odometer_max_speed_mps: 0.05       # where the recording has an odometer: faster is moving [m/s]
_schema:
  predictor: {choices: [two_sided, causal]}
  predictor_half_window_samples: {min: 1, max: 64}
  predictor_degree: {min: 0, max: 4}
  spike_threshold_sigma: {min: 0.0}
  max_passes: {min: 1}
  noise_block_s: {min: 0.0}
  noise_reference_s: {min: 0.0}
  noise_jump_ratio: {min: 1.0}
  stuck_min_samples: {min: 2}
  stuck_probability_max: {min: 0.0, max: 1.0}
  dropped_dt_ratio: {min: 1.0}
  gyro_quantum_rad: {type: float, nullable: true, min: 0.0}
  accel_quantum_mps: {type: float, nullable: true, min: 0.0}
  sigma_floor_relative: {min: 0.0}
  gyro_min_noise_rad_rts: {min: 0.0}
  accel_min_noise_mps_rts: {min: 0.0}
  smoothing_order: {min: 0, max: 12}
  smoothing_cutoff_hz: {min: 0.0}
  standstill.window_s: {min: 0.0}
  standstill.bridge_s: {min: 0.0}
  standstill.stationary_quantile: {min: 0.0, max: 1.0}
