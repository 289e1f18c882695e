# Factory calibration of the demo unit (a simulated BINS-500-class FOG IMU).
# Schema: calib/SCHEMA.md.  Model: raw = (I + E(T)) u + b(T),  E(T) = diag(s + s_T dT) + M,
# b(T) = b + b_T dT,  dT = T - temp_ref_c.  misalign key "ij" = M[i, j] (sensor axis i, body axis j).
# The *_sd_* blocks are the factory's 1-sigma uncertainties; the smoother uses them as priors.
schema_version: 1
unit: {model: "BINS-500 (GIUS-500 FOG IMU)", serial: "DEMO-0001"}
provenance:
  kind: factory
  created_utc: "2025-01-15T09:00:00+00:00"
  software: "bins500-graph 0.1.0"
  source_recording_sha256: null
  parent_calibration_sha256: null
  notes: >-
    Demo unit: representative factory values of a navigation-grade FOG IMU (turntable and
    thermal-chamber calibration); not a real device.
gyro:
  temp_ref_c: 25.0
  bias_dph: {x: 1.5, y: -0.8, z: 2.1}
  bias_sd_dph: {x: 0.2, y: 0.2, z: 0.2}
  scale_ppm: {x: 320.0, y: -180.0, z: 450.0}
  scale_sd_ppm: {x: 100.0, y: 100.0, z: 100.0}
  misalign_arcsec: {xy: 45.0, xz: -120.0, yx: -30.0, yz: 80.0, zx: 150.0, zy: -60.0}
  misalign_sd_arcsec: {xy: 30.0, xz: 30.0, yx: 30.0, yz: 30.0, zx: 30.0, zy: 30.0}
  bias_temp_dph_per_c: {x: 0.02, y: -0.015, z: 0.035}
  bias_temp_sd_dph_per_c: {x: 0.005, y: 0.005, z: 0.005}
  scale_temp_ppm_per_c: {x: 2.5, y: -1.5, z: 3.8}
  scale_temp_sd_ppm_per_c: {x: 0.5, y: 0.5, z: 0.5}
accel:
  temp_ref_c: 25.0
  bias_mg: {x: 2.4, y: -1.7, z: 3.1}
  bias_sd_mg: {x: 0.2, y: 0.2, z: 0.2}
  scale_ppm: {x: 250.0, y: -400.0, z: 310.0}
  scale_sd_ppm: {x: 200.0, y: 200.0, z: 200.0}
  misalign_arcsec: {xy: -40.0, xz: 90.0, yx: 25.0, yz: -110.0, zx: 70.0, zy: 35.0}
  misalign_sd_arcsec: {xy: 30.0, xz: 30.0, yx: 30.0, yz: 30.0, zx: 30.0, zy: 30.0}
  bias_temp_mg_per_c: {x: 0.012, y: -0.008, z: 0.015}
  bias_temp_sd_mg_per_c: {x: 0.003, y: 0.003, z: 0.003}
  scale_temp_ppm_per_c: {x: 1.8, y: -2.2, z: 1.2}
  scale_temp_sd_ppm_per_c: {x: 0.5, y: 0.5, z: 0.5}
observability: {}
