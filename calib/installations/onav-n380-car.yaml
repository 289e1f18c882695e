# Installation of the Honeywell HGuide n380 car drives of the onavdata package (0.2.5), 2021-03-29 and 2021-04-27.
# The case axes are forward-right-down in the car (drive description: "+X forward, +Y right, +Z down"), so the
# mounting is the identity.  The lever arm is not published ("RF1 antenna above rear-right passenger, on the
# roof rack"); this one is the median of (GNSS fix - unit's own INS position) in case axes while moving on the
# 2021-04-27 drive (bench/bench_onav.py prints it: [-1.49, 0.07, -0.70] m, spread 0.4/0.3/0.7 m).
schema_version: 1
description: "onavdata HGuide n380 car drives (case axes = vehicle FRD; lever arm estimated from the unit's solution)"
vehicle: land                      # a car: the heading follows the course over ground
sensor:
  model: "Honeywell HGuide n380"
  serial: "onavdata-n380"
  gnss_receiver: "HGuide n380 internal GNSS (single point, 1 Hz)"
imu_mounting:
  rpy_deg: [0.0, 0.0, 0.0]
lever_imu_to_ant_b_m: [-1.5, 0.05, -0.7]
height:
  reference: ellipsoid
