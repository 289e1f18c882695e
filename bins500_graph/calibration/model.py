"""Calibration model of an IMU: per triad bias, scale factor, misalignment and thermal terms.

Model (per triad; ``u`` is the true physical quantity in the IMU body axes ``b``, rate or increment)::

    raw = (I + E(T)) u + b(T) + noise          E(T) = diag(s + s_T (T - T_ref)) + M
                                               b(T) = b + b_T (T - T_ref)

``s`` are the scale-factor errors (dimensionless; files in ppm), ``M`` the misalignment matrix with
zero diagonal (dimensionless; files in arcsec): ``M[i, j]`` is the sensitivity of sensor axis ``i`` to
body axis ``j``, file key ``<triad>_misalign_<i><j>_arcsec``.  ``M`` splits uniquely into a rotation of
the triad as a whole, the skew part ``(M - M.T) / 2`` (small angles, ``rot = [M21-M12, M02-M20,
M10-M01] / 2``), and a non-orthogonality, the symmetric part ``(M + M.T) / 2``.  ``b`` is the bias
(SI: rad/s, m/s^2; files in deg/h and mg); ``b_T``, ``s_T`` are thermal coefficients per deg C.

Calibrated (the prefilter): ``u = (I + E(T))^-1 (raw - b(T))``; for increments over ``dt`` the bias
enters as ``b(T) dt``.  The simulator uses the forward direction :meth:`TriadCalibration.raw_from_true`.

The file format (YAML, schema-versioned) lives in :mod:`bins500_graph.calibration.file`.

References
----------
Groves, P. D. (2013), section 4.4.2-4.4.5 (the inertial sensor error model, eq. 4.18).
Titterton, D., Weston, J. (2004). Strapdown Inertial Navigation Technology, 2nd ed., section 8.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

TRIADS = ("gyro", "accel")
AXIS_NAMES = ("x", "y", "z")
# off-diagonal misalignment elements in file order: (row, col)
MISALIGN_PAIRS = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))


def _zeros3() -> np.ndarray:
    return np.zeros(3)


@dataclass(frozen=True)
class TriadCalibration:
    """Deterministic error parameters of one sensor triad, SI, in IMU body axes.

    Parameters
    ----------
    bias : (3,) ndarray  [rad/s or m/s^2]
    scale : (3,) ndarray  dimensionless scale-factor error
    misalign : (3, 3) ndarray  dimensionless, zero diagonal
    bias_temp : (3,) ndarray  [bias unit / deg C]
    scale_temp : (3,) ndarray  [1 / deg C]
    temp_ref_c : float  reference temperature [deg C]
    """

    bias: np.ndarray = field(default_factory=_zeros3)
    scale: np.ndarray = field(default_factory=_zeros3)
    misalign: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    bias_temp: np.ndarray = field(default_factory=_zeros3)
    scale_temp: np.ndarray = field(default_factory=_zeros3)
    temp_ref_c: float = 25.0

    def __post_init__(self):
        for name, shape in (("bias", (3,)), ("scale", (3,)), ("misalign", (3, 3)),
                            ("bias_temp", (3,)), ("scale_temp", (3,))):
            value = np.array(getattr(self, name), dtype=float)
            if value.shape != shape:
                raise ValueError(f"TriadCalibration.{name} must have shape {shape}, got {value.shape}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if np.any(np.diag(self.misalign) != 0.0):
            raise ValueError("TriadCalibration.misalign must have a zero diagonal (scale errors go in `scale`)")

    def error_matrix(self, temp_c=None) -> np.ndarray:
        """``E(T)`` (3, 3), or (k, 3, 3) for a temperature array (k,)."""
        if temp_c is None:
            return np.diag(self.scale) + self.misalign
        d_temp = np.asarray(temp_c, float) - self.temp_ref_c
        scale = self.scale + np.multiply.outer(d_temp, self.scale_temp)
        out = np.zeros(np.shape(d_temp) + (3, 3)) + self.misalign
        idx = np.arange(3)
        out[..., idx, idx] = scale
        return out

    def bias_at(self, temp_c=None) -> np.ndarray:
        """``b(T)`` (3,) or (k, 3)."""
        if temp_c is None:
            return self.bias.copy()
        return self.bias + np.multiply.outer(np.asarray(temp_c, float) - self.temp_ref_c, self.bias_temp)

    def raw_from_true(self, true: np.ndarray, dt=None, temp_c=None) -> np.ndarray:
        """Sensor output (k, 3) from true quantities (k, 3); increments when ``dt`` (k,) is given."""
        true = np.asarray(true, float)
        err = self.error_matrix(temp_c)
        bias = self.bias_at(temp_c)
        if dt is not None:
            bias = bias * np.asarray(dt, float)[:, None]
        return true + np.einsum("...ij,...j->...i", err, true) + bias

    def true_from_raw(self, raw: np.ndarray, dt=None, temp_c=None) -> np.ndarray:
        """Inverse of :meth:`raw_from_true` (exact, per-sample matrix inverse)."""
        raw = np.asarray(raw, float)
        bias = self.bias_at(temp_c)
        if dt is not None:
            bias = bias * np.asarray(dt, float)[:, None]
        A = np.eye(3) + self.error_matrix(temp_c)
        rhs = raw - bias
        if A.ndim == 2:
            return np.linalg.solve(A, rhs.T).T
        return np.linalg.solve(A, rhs[..., None])[..., 0]

    def rotation_part(self) -> np.ndarray:
        """Small-angle rotation vector [rad] of the skew part of ``M``."""
        m = self.misalign
        return 0.5 * np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])

    def nonorthogonality_part(self) -> np.ndarray:
        """Symmetric part of ``M`` (3, 3)."""
        return 0.5 * (self.misalign + self.misalign.T)


@dataclass(frozen=True)
class Calibration:
    """Calibration of an IMU: both triads, per-parameter sigma, provenance.

    ``sd`` maps file parameter names (``gyro_bias_x_dph`` ...) to their 1-sigma in the same human
    unit; ``provenance`` and ``observability`` are carried verbatim to and from the file.
    ``bias_repeatability`` maps the bias names (``gyro_bias_x_dph`` ... ``accel_bias_z_mg``) to the unit's
    run-to-run (turn-on) bias repeatability, 1-sigma in the same unit: how far one switch-on's constant
    bias lies from the unit's (the file's ``bias_repeatability_dph`` / ``_mg`` blocks; empty: not given).
    """

    gyro: TriadCalibration = field(default_factory=TriadCalibration)
    accel: TriadCalibration = field(default_factory=TriadCalibration)
    unit_serial: str = "unknown"
    sd: dict[str, float] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)
    observability: dict[str, Any] = field(default_factory=dict)
    bias_repeatability: dict[str, float] = field(default_factory=dict)

    def triad(self, name: str) -> TriadCalibration:
        """The triad called ``"gyro"`` or ``"accel"``."""
        return {"gyro": self.gyro, "accel": self.accel}[name]


IDENTITY = Calibration()
