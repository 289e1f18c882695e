"""Composition of a factory calibration with a drive's corrections (equation C1 of
:mod:`bins500_graph.calibration.pipeline`, ``docs/calibration-output.md``)."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.units import ARCSEC_TO_RAD, DPH_TO_RPS, MG_TO_MPS2, PPM_TO_UNIT
from bins500_graph.calibration.model import AXIS_NAMES, TRIADS, Calibration, TriadCalibration


def compose_triad(factory: TriadCalibration, dE: np.ndarray, residual_bias: np.ndarray,
                  refine_elements: np.ndarray | None = None,
                  refine_bias: np.ndarray | None = None) -> TriadCalibration:
    """Compose the factory calibration of one triad with the drive's corrections (C1).

    Parameters
    ----------
    factory : TriadCalibration
        The calibration the prefilter applied.
    dE : (3, 3) ndarray
        Correction of the error matrix relative to the factory calibration (dimensionless): the
        calibrated output is ``(I + dE) u + r h``.
    residual_bias : (3,) ndarray
        ``r`` [rad/s or m/s^2] in the calibrated axes.
    refine_elements : (3, 3) bool ndarray, optional
        Elements of ``E`` that take the composed value (diagonal: scale factors); the others keep the
        factory value exactly.  Default: all.
    refine_bias : (3,) bool ndarray, optional
        Bias components that take the composed value.  Default: all.

    Returns
    -------
    TriadCalibration  thermal coefficients and reference temperature of the factory
    """
    dE = np.asarray(dE, float)
    r = np.asarray(residual_bias, float)
    I3 = np.eye(3)
    A_f = I3 + factory.error_matrix()
    E_f = A_f - I3
    E_new = A_f @ (I3 + dE) - I3
    b_new = factory.bias + A_f @ r
    if refine_elements is not None:
        E_new = np.where(np.asarray(refine_elements, bool), E_new, E_f)
    if refine_bias is not None:
        b_new = np.where(np.asarray(refine_bias, bool), b_new, factory.bias)
    misalign = E_new.copy()
    np.fill_diagonal(misalign, 0.0)
    return TriadCalibration(bias=b_new, scale=np.diag(E_new).copy(), misalign=misalign,
                            bias_temp=factory.bias_temp, scale_temp=factory.scale_temp,
                            temp_ref_c=factory.temp_ref_c)


def _element_of(name: str) -> tuple[str, str, tuple[int, int] | int]:
    """(triad, group, element) of a bias/scale/misalign flat name; element (i, j) or axis index."""
    triad, group = name.split("_")[0], name.split("_")[1]
    comp = name.split("_")[2]
    if group == "misalign":
        return triad, group, (AXIS_NAMES.index(comp[0]), AXIS_NAMES.index(comp[1]))
    return triad, group, AXIS_NAMES.index(comp)


def refine_calibration(factory: Calibration, corrections: Mapping[str, float], sd: Mapping[str, float],
                       *, provenance: Mapping[str, Any] | None = None,
                       observability: Mapping[str, Any] | None = None) -> Calibration:
    """The refined calibration from corrections of accepted parameters (C1).

    Parameters
    ----------
    factory : Calibration
    corrections : mapping name -> value
        Accepted corrections in the unit of the flat name: ``gyro_bias_x_dph`` (residual bias in the
        calibrated axes), ``gyro_scale_z_ppm`` / ``accel_misalign_xy_arcsec`` (elements of ``dE``).
        Parameters absent keep their factory values.
    sd : mapping name -> sigma
        New 1-sigma per parameter (unit of the name); others keep the factory sigma.
    provenance, observability : mapping, optional
        Stored in the result (replacing the factory's).
    """
    parts = {t: {"dE": np.zeros((3, 3)), "r": np.zeros(3), "el": np.zeros((3, 3), bool), "b": np.zeros(3, bool)}
             for t in TRIADS}
    for name, value in corrections.items():
        triad, group, el = _element_of(name)
        p = parts[triad]
        if group == "bias":
            p["r"][el] = value * (DPH_TO_RPS if triad == "gyro" else MG_TO_MPS2)
            p["b"][el] = True
        elif group == "scale":
            p["dE"][el, el] = value * PPM_TO_UNIT
            p["el"][el, el] = True
        elif group == "misalign":
            p["dE"][el] = value * ARCSEC_TO_RAD
            p["el"][el] = True
        else:
            raise Bins500Error(f"refine_calibration: {name!r} is not a bias, scale or misalignment")
    triads = {t: compose_triad(factory.triad(t), parts[t]["dE"], parts[t]["r"], parts[t]["el"], parts[t]["b"])
              for t in TRIADS}
    new_sd = dict(factory.sd)
    new_sd.update({k: float(v) for k, v in sd.items()})
    return Calibration(gyro=triads["gyro"], accel=triads["accel"], unit_serial=factory.unit_serial, sd=new_sd,
                       provenance=dict(provenance if provenance is not None else factory.provenance),
                       observability=dict(observability or {}),
                       bias_repeatability=dict(factory.bias_repeatability))


