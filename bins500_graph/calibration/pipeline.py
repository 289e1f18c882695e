"""Post-drive calibration: forward filter, batch smoother, observability gate, refined calibration.

:func:`calibrate` runs the pipeline of ``bins500 calibrate`` on a recording:

1. the prefilter applies the *factory* calibration ``E_f, b_f`` to the raw increments;
2. the forward filter (:func:`bins500_graph.filter.forward.run_forward`) gives the trajectory and the
   residual bias estimates that are the smoother's initial values;
3. the smoother (:func:`bins500_graph.smoother.smooth`) estimates the trajectory, the residual
   biases ``r`` (per keyframe) and the corrections ``dE`` (scale factors and misalignments)
   *relative to the factory calibration the prefilter applied*;
4. the joint posterior of the biases and ``dE`` is gated (:mod:`bins500_graph.calibration.observability`);
5. the observable corrections are composed with the factory calibration.

Composition (exact; ``docs/calibration-output.md``).  The unit's sensor model is
``raw = (I + E) u + b h``; the prefilter computes ``y = (I + E_f)^-1 (raw - b_f h)`` and the smoother
models ``y = (I + dE) u + r h``.  Substituting,

    raw = (I + E_f)(I + dE) u + (b_f + (I + E_f) r) h

so the refined calibration is

    E_new = (I + E_f)(I + dE) - I = E_f + dE + E_f dE,        b_new = b_f + (I + E_f) r       (C1)

and the prefilter's inverse ``(I + E_new)^-1 = (I + dE)^-1 (I + E_f)^-1`` applies the factory
correction first and the drive's correction after it.  The diagonal of ``E_new`` is the new scale
factor, the off-diagonal the new misalignment.  ``E_f`` is taken at the reference temperature: the
thermal terms ``s_T dT`` (about 1e-5) times ``dE`` (1e-4) are below 1e-9 and the thermal coefficients
keep their factory values (the smoother does not estimate them).  Parameters the gate rejects keep
their factory values *exactly* (the ``E_f dE`` cross term would otherwise move them by 1e-8).

The residual bias ``r`` is the mean of the smoother's bias history over the drive (the drive's
constant part with the default bias model ``filter``, a random walk of the in-run instability; with
``near_constant`` the history is flat to 1e-9 of itself); its covariance is that of the keyframe in the
middle of the drive (with a random-walk bias model larger than that of the mean: conservative).  ``r`` is in the
calibrated axes; ``(I + E_f) r`` carries it to the sensor axes of the file.  The sigma written for a
refined bias adds to the posterior sigma the spread of the drive mean of the in-run bias wander
(first-order Gauss-Markov of sigma ``s`` and correlation time ``tau`` over a drive of ``T``:
``var = 2 s^2 (tau/T)^2 (T/tau - 1 + exp(-T/tau))``, Maybeck 1979): the wander is not separable
from the constant within one drive.

References
----------
Groves, P. D. (2013). Principles of GNSS, Inertial, and Multisensor Integrated Navigation Systems,
2nd ed., section 4.4 (eq. 4.18, the sensor error model) and 14.2.7.
Maybeck, P. S. (1979). Stochastic Models, Estimation and Control, vol. 1, section 4.9.
Titterton, D., Weston, J. (2004). Strapdown Inertial Navigation Technology, 2nd ed., section 8.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import pandas as pd

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.flags import clock_flags
from bins500_graph.base.tables import Recording
from bins500_graph.base.units import MPS2_TO_MG, RPS_TO_DPH
from bins500_graph.calibration.compose import compose_triad, refine_calibration
from bins500_graph.calibration.model import Calibration
from bins500_graph.calibration.observability import GatingRule, Verdict, every_verdict, gate
from bins500_graph.calibration.posterior import (BIAS_NAMES, BIAS_TO_HUMAN, bias_mean_sd, posterior_blocks,
                                                 smoother_blocks)
from bins500_graph.config.smoother import SmootherPriorSettings, SmootherSettings
from bins500_graph.calibration.file import PARAMETER_NAMES, flat_parameters, new_provenance
from bins500_graph.config import load_config
from bins500_graph.filter.forward import run_forward
from bins500_graph.prefilter.stage import clean_imu
from bins500_graph.smoother import keyframe_integrals, smooth
from bins500_graph.smoother.initial import forward_initial

log = logging.getLogger(__name__)

__all__ = ["CalibrationRun", "calibrate", "compose_triad", "refine_calibration"]

@dataclass(frozen=True)
class CalibrationRun:
    """Everything one post-drive calibration produced.

    Attributes
    ----------
    forward : ForwardResult  the forward filter run (the smoother's initial values)
    smoothed : SmoothedResult
    refined : Calibration  factory calibration with the observable corrections composed in (C1)
    table : DataFrame
        Index :data:`~bins500_graph.calibration.file.PARAMETER_NAMES`; columns ``factory``,
        ``refined``, ``sd`` (of the refined value), ``correction`` (the smoother's estimate in the
        unit of the name; NaN when not estimated), ``posterior_sd``, ``prior_sd``, ``sd_ratio``,
        ``observable`` (bool), ``reason``, ``correlated_with`` (text ``name:+0.97; ...``).
    verdicts : dict of str -> Verdict  every parameter
    joint_names : tuple of str  the estimated parameters, order of ``joint_covariance``
    joint_covariance : (n, n) ndarray  posterior of biases (mid-drive keyframe) and corrections, in the
        unit of each name
    timing_s : dict  prefilter, forward, smoother, posterior [s]
    info : dict  t_nav_start_s, drive length, bias flatness, gate thresholds
    first_covariance : (n, n) ndarray  the same posterior for the bias of the first keyframe (the variable
        of the bias prior; the joint calibration takes the drive's information from it)
    first_estimate : (n,) ndarray  the first keyframe's bias and the corrections, unit of each name
    """

    forward: Any
    smoothed: Any
    refined: Calibration
    table: pd.DataFrame
    verdicts: dict[str, Verdict]
    joint_names: tuple[str, ...]
    joint_covariance: np.ndarray
    timing_s: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    first_covariance: np.ndarray | None = None
    first_estimate: np.ndarray | None = None


def bias_prior_sd(factory: Calibration, prior: SmootherPriorSettings) -> np.ndarray:
    """Prior sigma of each residual bias (in the unit of its name): the factory file's, else the smoother default."""
    default = {"gyro": prior.gyro_bias_sd_rps * RPS_TO_DPH, "accel": prior.accel_bias_sd_mps2 * MPS2_TO_MG}
    out = []
    for name in BIAS_NAMES:
        v = factory.sd.get(name)
        out.append(float(v) if v is not None and np.isfinite(v) and v > 0 else default[name.split("_")[0]])
    return np.array(out)


def calibrate(rec: Recording, factory: Calibration, config: Mapping[str, Any] | None, *,
              provenance: Mapping[str, Any] | None = None, gnss_mask: np.ndarray | None = None,
              on_forward=None) -> CalibrationRun:
    """Refine the factory calibration on one drive (the library behind ``bins500 calibrate``).

    Parameters
    ----------
    rec : Recording
    factory : Calibration
        The calibration the prefilter applies; its sigmas are the priors of the corrections.
    config : dict
        Merged configuration (:func:`bins500_graph.config.load_config`); the gate thresholds are
        ``smoother.calibration_output``.
    provenance : mapping, optional
        Provenance of the refined calibration (default: a ``refined`` record without hashes).
    gnss_mask : (n_gnss,) bool ndarray, optional
        False removes a GNSS fix from both the forward filter and the smoother.
    on_forward : callable, optional
        Called with the :class:`ForwardResult` as soon as it exists (the command saves it).

    Returns
    -------
    CalibrationRun

    Raises
    ------
    Bins500Error
        The forward filter or the smoother failed; the smoother did not iterate (no calibration is
        derived from an unconverged solution).
    """

    cfg = dict(config) if config is not None else load_config()
    if "smoother" not in cfg:
        cfg = load_config(overrides=cfg) if cfg else load_config()
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    # one prefilter pass: the forward filter and the smoother navigate on the same increments
    imu = clean_imu(rec, factory, cfg)
    timing["prefilter"] = time.perf_counter() - t0

    settings = SmootherSettings.from_config(cfg)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="bins500-preintegrate") as pool:
        # the smoother's keyframes and preintegrated increments need no forward solution: computed on another
        # core while the forward filter runs (the kernel releases the GIL); the same numbers either way
        integrals = pool.submit(keyframe_integrals, rec, imu, settings)
        t0 = time.perf_counter()
        fwd = run_forward(rec, cfg, factory, gnss_mask=gnss_mask, imu=imu)
        timing["forward"] = time.perf_counter() - t0
        if on_forward is not None:
            on_forward(fwd)

        t0 = time.perf_counter()
        sm = smooth(rec, imu, forward_initial(fwd), cfg, factory, gnss_mask=gnss_mask, extra_flags=clock_flags(fwd),
                    integrals=integrals.result())
        timing["smoother"] = time.perf_counter() - t0
    solver = sm.info.get("solver", {})
    if not solver.get("ok", False):
        raise Bins500Error(f"smoother did not converge ({solver.get('iterations')} iterations, error "
                           f"{solver.get('initial_error')} -> {solver.get('final_error')}): no refined calibration")

    t0 = time.perf_counter()
    # the smoother's own marginals at its solution; the rebuild (second graph build) only without them
    own = smoother_blocks(sm, settings)
    names, blocks = own if own is not None else posterior_blocks(rec, imu, sm, settings, factory,
                                                                 gnss_mask=gnss_mask)
    cov = blocks["mid"]
    timing["posterior"] = time.perf_counter() - t0
    co = settings.calibration_output
    rule = GatingRule.from_settings(co)
    bias_prior = bias_prior_sd(factory, settings.prior)
    calib_prior = sm.calibration["prior_sd"].to_numpy(float)

    # estimates in the unit of the names: bias = mean of the history, corrections from the smoother
    bias_tab = sm.bias
    bias_si = np.array([bias_tab[f"{n.rsplit('_', 1)[0]}"].to_numpy(float).mean() for n in BIAS_NAMES])
    flatness = np.array([np.ptp(bias_tab[f"{n.rsplit('_', 1)[0]}"].to_numpy(float)) for n in BIAS_NAMES])
    estimate = dict(zip(BIAS_NAMES, bias_si * BIAS_TO_HUMAN))
    estimate.update(sm.calibration_estimate())
    # the gate (steps 1-4): the corrections are the residual biases and the dE estimates; step 4 (plausibility)
    # only where the factory file states the prior sigma (a sigma-free file gets the smoother's default priors,
    # which are no statement about this unit)
    verdicts_est = gate(names, cov, np.concatenate([bias_prior, calib_prior]), rule,
                        estimate=[estimate[n] if n in factory.sd else np.nan for n in names])
    post_sd = dict(zip(names, np.sqrt(np.clip(np.diag(cov), 0.0, None))))

    # sigma of a refined bias: posterior + the drive mean of the in-run wander
    # (in the unit of the names, like the posterior sigmas it is added to)
    t_kf = bias_tab.index.to_numpy(float)
    drive_s = float(t_kf[-1] - t_kf[0]) if len(t_kf) > 1 else 0.0
    wander = {"gyro": bias_mean_sd(co.gyro_bias_instability_rps * RPS_TO_DPH, co.gyro_bias_instability_tau_s, drive_s),
              "accel": bias_mean_sd(co.accel_bias_instability_mps2 * MPS2_TO_MG, co.accel_bias_instability_tau_s,
                                    drive_s)}

    verdicts: dict[str, Verdict] = every_verdict(verdicts_est, settings.calibration_states)

    accepted = {n: estimate[n] for n, v in verdicts.items() if v.observable}
    new_sd = {}
    for n in accepted:
        s = post_sd[n]
        if n in BIAS_NAMES:
            s = float(np.hypot(s, wander[n.split("_")[0]]))
        new_sd[n] = s
    # a factory file without sigmas (every imported recording): the refined file states for each
    # estimated parameter it keeps the prior sigma the smoother used, so its sigma blocks are complete
    for n, v in verdicts.items():
        if n not in new_sd and n not in factory.sd and v.prior_sd is not None and np.isfinite(v.prior_sd):
            new_sd[n] = float(v.prior_sd)
    obs_dict = {n: v.to_dict() for n, v in verdicts.items()}
    prov = dict(provenance) if provenance is not None else new_provenance("refined")
    prov.setdefault("solver", {k: solver.get(k) for k in ("iterations", "initial_error", "final_error",
                                                          "converged", "reason", "ok")})
    refined = refine_calibration(factory, accepted, new_sd, provenance=prov, observability=obs_dict)

    f_flat, r_flat = flat_parameters(factory), flat_parameters(refined)
    rows = []
    for n in PARAMETER_NAMES:
        v = verdicts[n]
        rows.append({"parameter": n, "factory": f_flat[n], "refined": r_flat[n],
                     "sd": refined.sd.get(n, np.nan), "correction": estimate.get(n, np.nan),
                     "posterior_sd": post_sd.get(n, np.nan), "prior_sd": v.prior_sd if v.prior_sd is not None
                     else factory.sd.get(n, np.nan),
                     "sd_ratio": v.sd_ratio if v.sd_ratio is not None else np.nan, "observable": bool(v.observable),
                     "reason": v.reason,
                     "correlated_with": "; ".join(f"{p}:{c:+.2f}" for p, c in v.correlated_with)})
    table = pd.DataFrame(rows).set_index("parameter")
    n_obs = int(table["observable"].sum())
    log.info("calibrate: %d of %d estimated parameters observable: %s", n_obs, len(names),
             ", ".join(table.index[table["observable"]]))
    info = {"t_nav_start_s": fwd.t_nav_start_s, "drive_s": drive_s, "bias_flatness_human": dict(zip(
        BIAS_NAMES, (flatness * BIAS_TO_HUMAN).tolist())), "bias_wander_sd": wander,
        "gate": dataclasses.asdict(rule), "n_estimated": len(names), "n_observable": n_obs}
    info["bias_prior_sd"] = bias_prior.tolist()
    info["calibration_prior_sd"] = calib_prior.tolist()
    first = np.concatenate([np.array([bias_tab[n.rsplit('_', 1)[0]].to_numpy(float)[0] for n in BIAS_NAMES])
                            * BIAS_TO_HUMAN, np.array([estimate[n] for n in names[6:]])])
    return CalibrationRun(forward=fwd, smoothed=sm, refined=refined, table=table, verdicts=verdicts,
                          joint_names=tuple(names), joint_covariance=cov, timing_s=timing, info=info,
                          first_covariance=blocks["first"], first_estimate=first)
