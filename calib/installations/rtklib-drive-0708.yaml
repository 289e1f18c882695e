# Installation of the real drive rtklib-drive-0708 (roof-mounted low-cost IMU + u-blox RTK, 2025-07-08).
# Values from the publisher's configuration quoted in ../shared/data/rtklib-drive-0708/README.md.
# Frames: vehicle v forward-right-down; IMU b = the sensor's own axes. Schema: docs/importers.md.
schema_version: 1
description: "rtklib-drive-0708: roof-mounted low-cost MEMS IMU and u-blox RTK receiver (publisher's configuration)"
vehicle: land                      # a car: the heading follows the course over ground, the non-holonomic constraint applies
sensor:
  model: "rtklib-drive-0708 low-cost MEMS IMU"
  serial: "rtklib-drive-0708"
  gnss_receiver: "u-blox (NAV-PVT, 4 Hz, RTK)"
imu_mounting:
  # IMU axes in the vehicle frame: R_vb = R(boresight_rpy_deg) @ R(rpy_deg), R(r, p, y) = Rz(y) Ry(p) Rx(r).
  # The boresight is applied in vehicle axes (after the nominal mounting); checked on this drive:
  # the centripetal acceleration does not leak into the longitudinal specific force (docs/importers.md).
  rpy_deg: [180.0, 0.0, 180.0]
  boresight_rpy_deg: [0.0, -6.79, 5.35]
lever_arms_m:
  # points from the system origin, vehicle frame forward-right-down [m]
  imu: [0.0, 0.0, -0.65]
  gnss_antenna: [0.0, -0.05, -0.65]
time:
  # added to the IMU time stamps (--time-offset overrides).  The publisher gives -0.125 s (logging delay);
  # that fits the .pos velocity, which lags its own positions by 0.128 s (the importer now resamples the
  # velocity at the position epochs, docs/importers.md).  Against the positions the IMU needs 0.12 s more:
  # measured on this drive with bins500_graph.io.importers.timing.course_rate_offset (IMU yaw rate against
  # the GNSS course rate, 60 s windows: +0.122 s median with -0.125, +0.002 s with -0.245, every window
  # within 0.021 s; that method also sees the antenna's kinematic lead d / v ahead of the rear axle, so it
  # is a check, not the proof); independently the forward filter's own clock diagnostic moves from about
  # -100 ms to -25 ms and the forward 15 s outage metric from 4.41 to 3.76 m (tuned noise; -0.275 s: 3.72 m,
  # -0.185 s: 3.98 m); uncertain by about 30 ms (docs/real-data.md, section 1)
  imu_time_offset_s: -0.245
  # the .pos velocity is a mean over the receiver's 0.25 s epoch interval (it lags its positions by 0.128 s,
  # half the interval); resampled at the position epochs by the importer it is the mean over the two
  # intervals about the epoch: 0.5 s.  The filter and the smoother compare it with their velocity through the
  # IMU's velocity change over that window (bins500_graph/prefilter/velocity_window.py): on this drive the velocity
  # innovation RMS falls from 6.6 to 4.6 cm/s and the updates rejected at the strongest shocks are gone
  # (docs/real-data.md, section 1, session 7)
  gnss_vel_window_s: 0.5
height:
  # the .pos heights are above mean sea level; h_ellipsoid = H_msl + N
  reference: msl
  geoid_undulation_m: -17.0
