"""Prior on the calibration variable: zero correction with the factory sigmas.

The prefilter has applied the factory calibration, so the correction ``c`` has prior mean zero and
the factory 1-sigma of each selected parameter (``docs/smoother.md`` eq. C1): ``r = c``.  Also the
weak priors that fix the gauge of the first keyframe's bias (the factory bias sigmas).

References
----------
Groves, P. D. (2013), section 14.2.6 (initial error covariance from the sensor specification).
"""

from __future__ import annotations

import numpy as np

import gtsam


def make_calibration_prior(calib_key: int, sd: np.ndarray) -> gtsam.NonlinearFactor:
    """``c ~ N(0, diag(sd^2))`` (SI, the variable's order)."""
    sd = np.asarray(sd, float)
    return gtsam.PriorFactorVector(int(calib_key), np.zeros(sd.size), gtsam.noiseModel.Diagonal.Sigmas(sd))


def make_bias_prior(bias_key: int, sd_acc: np.ndarray, sd_gyro: np.ndarray) -> gtsam.NonlinearFactor:
    """Residual bias ``b ~ N(0, .)`` after the prefilter; order [acc; gyro]."""
    sd = np.concatenate([np.asarray(sd_acc, float), np.asarray(sd_gyro, float)])
    return gtsam.PriorFactorConstantBias(int(bias_key), gtsam.imuBias.ConstantBias(),
                                         gtsam.noiseModel.Diagonal.Sigmas(sd))
