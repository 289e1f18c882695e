"""Bias process between consecutive keyframes: first-order Gauss-Markov or near-constant drift.

Each of the six bias components (GTSAM order [acc; gyro]) follows
``db/dt = -b / tau + w``, ``E[w w^T] = q``, whose exact discretisation over ``T`` is
(``docs/smoother.md`` eq. B1)::

    r = b_j - phi b_i,    phi = exp(-T / tau),    cov(r) = sigma_ss^2 (1 - phi^2)

with the steady-state sigma ``sigma_ss``; ``tau = inf`` is a random walk ``cov = q T`` (phi = 1, the
built-in ``BetweenFactorConstantBias``), and the near-constant option is a random walk with a very
small ``q`` (a calibration drive: the bias barely moves during the drive).

References
----------
Maybeck, P. S. (1979). Stochastic Models, Estimation and Control, vol. 1, section 4.9 (the
first-order Gauss-Markov process and its discretisation).
Groves, P. D. (2013), section 14.2.6 (system noise of the bias states).
"""

from __future__ import annotations

import numpy as np

import gtsam


def make_bias_factor(key_i: int, key_j: int, phi: np.ndarray, sd: np.ndarray) -> gtsam.NonlinearFactor:
    """Between factor ``b_j - phi b_i`` with per-component 1-sigma ``sd``.

    Parameters
    ----------
    phi : (6,) ndarray  decay per component ([acc; gyro]); all ones gives the built-in factor
    sd : (6,) ndarray  1-sigma of the process noise over the interval [m/s^2, rad/s]
    """
    phi = np.asarray(phi, float)
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sd, float))
    if np.all(phi == 1.0):
        return gtsam.BetweenFactorConstantBias(int(key_i), int(key_j), gtsam.imuBias.ConstantBias(), noise)
    H_i = -np.diag(phi)
    H_j = np.eye(6)

    def error_func(this: gtsam.CustomFactor, v: gtsam.Values, H):
        err = v.atConstantBias(key_j).vector() - phi * v.atConstantBias(key_i).vector()
        if H is not None:
            H[0] = H_i.copy()
            H[1] = H_j.copy()
        return err

    return gtsam.CustomFactor(noise, [int(key_i), int(key_j)], error_func)


def bias_process(T: float, tau_s: np.ndarray, sd_ss: np.ndarray, rw_density: np.ndarray):
    """``(phi, sd)`` of one interval for each component.

    Parameters
    ----------
    T : float  [s]
    tau_s : (6,) ndarray  correlation time [s]; ``inf`` for a random walk
    sd_ss : (6,) ndarray  steady-state sigma of the Gauss-Markov components (unused where tau = inf)
    rw_density : (6,) ndarray  random-walk density [unit/sqrt(s)] (used where tau = inf)
    """
    tau_s = np.asarray(tau_s, float)
    finite = np.isfinite(tau_s)
    phi = np.ones_like(tau_s)
    phi[finite] = np.exp(-T / tau_s[finite])
    sd = np.asarray(rw_density, float) * np.sqrt(T)
    sd = np.where(finite, np.asarray(sd_ss, float) * np.sqrt(np.maximum(1.0 - phi ** 2, 0.0)), sd)
    return phi, sd
