"""The smoother's initial values from a forward run (trajectory and residual bias estimates)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import NAV_COLUMNS
from bins500_graph.calibration.model import AXIS_NAMES, TRIADS

LAND_COLUMNS = ("mount_pitch", "mount_yaw", "odometer_scale",  # [rad], [-]
                "ref_lever_x", "ref_lever_y", "ref_lever_z", "sd_ref_lever_x", "sd_ref_lever_y", "sd_ref_lever_z")  # [m]


def forward_initial(forward) -> pd.DataFrame:
    """The smoother's initial values from a forward run: trajectory (``NAV_COLUMNS``) and the residual
    bias estimates in force (``gyro_bias_x..z`` [rad/s], ``accel_bias_x..z`` [m/s^2]), index ``t_s``; the final
    residual mounting and odometer scale estimates, where the run had them, in ``attrs`` (:data:`LAND_COLUMNS`)."""
    traj = forward.trajectory
    init = traj[list(NAV_COLUMNS)].copy()
    se = forward.sensor_errors
    for triad in TRIADS:
        for a in AXIS_NAMES:
            col = f"{triad}_bias_{a}"
            if col in se.columns:
                init[col] = np.interp(init.index.to_numpy(float), se.index.to_numpy(float), se[col].to_numpy(float))
    # the land-vehicle calibration the forward run ended with (residual mounting, odometer scale): the
    # smoother's land factors hold it fixed (bins500_graph.smoother.factors.land_factors)
    land = {}
    for col in LAND_COLUMNS:
        if col in se.columns and len(se):
            last = se[col].to_numpy(float)
            last = last[np.isfinite(last)]
            if len(last):
                land[col] = float(last[-1])
    init = init[np.all(np.isfinite(init[list(NAV_COLUMNS)].to_numpy(float)), axis=1)]
    if len(init) < 2:
        raise Bins500Error("forward filter gave fewer than two finite trajectory rows: nothing to smooth")
    init.attrs.update(land)
    return init


