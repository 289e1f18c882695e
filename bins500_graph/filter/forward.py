"""The forward run: alignment, robust inertial-satellite Kalman filter, autonomous navigation.

:func:`run_forward` is the library entry point; the cyclogram is :mod:`bins500_graph.filter.driver`,
the error models (``filter.model``: ``phi``, ``bins500-17``) are its plug-ins
(:mod:`bins500_graph.filter.protocol`).

References
----------
Groves, P. D. (2013), ch. 14 (INS/GNSS integration).
Chernodarov et al., the BINS-500 paper, section 2 (the cyclogram).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from bins500_graph.base.tables import Recording
from bins500_graph.calibration.model import Calibration
from bins500_graph.filter import driver
from bins500_graph.filter.result import ForwardResult
from bins500_graph.prefilter.stage import CleanImu


def run_forward(rec: Recording, config: Mapping[str, Any] | None, calibration: Calibration | None = None, *,
                gnss_mask: np.ndarray | None = None, init: str | None = None,
                imu: CleanImu | None = None) -> ForwardResult:
    """Run the forward filter over a recording.

    Parameters
    ----------
    rec : Recording
    config : dict
        Merged configuration (:func:`bins500_graph.config.load_config`); missing ``filter`` keys take
        the package defaults.  ``filter.model`` selects the error model.
    calibration : Calibration, optional
        Applied to the raw increments (default: the recording's factory snapshot).
    gnss_mask : (len(rec.gnss),) bool ndarray, optional
        False removes a GNSS row (the outage protocol).
    init : {None, "truth"}
        ``"truth"`` starts the navigation from the true state at the first truth sample (no alignment).
    imu : CleanImu, optional
        The prefilter stage's output for this recording, calibration and configuration
        (:func:`~bins500_graph.prefilter.stage.clean_imu`): given by callers that run the filter many
        times on one drive (the outage protocol, calibrate), so the prefilter runs once.

    Returns
    -------
    ForwardResult
        In the NED coordinates whatever the error model: trajectory sigmas ``sd_pos_n .. sd_att_d``,
        ``nav_cov`` (pos NED m, vel, phi).
    """
    return driver.run(rec, config, calibration, gnss_mask=gnss_mask, init=init, imu=imu)


def start_forward(rec: Recording, config: Mapping[str, Any] | None, calibration: Calibration | None = None, *,
                  imu: CleanImu | None = None) -> driver.ForwardRun:
    """A forward run with its prologue and initialisation done, to be navigated with snapshots (the outage
    protocol: :meth:`~bins500_graph.filter.driver.ForwardRun.run_aided`, then
    :meth:`~bins500_graph.filter.driver.ForwardRun.run_pattern` per GNSS mask in the order of decreasing
    first-outage time).  Parameters as :func:`run_forward`."""
    return driver.ForwardRun(rec, config, calibration, imu=imu)
