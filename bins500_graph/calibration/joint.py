"""Joint calibration over several drives of one unit: shared calibration, per-drive turn-on biases.

One drive makes only a few calibration parameters observable.  A unit is driven many times, on other
routes and at other temperatures; :func:`joint_calibrate` combines them in one problem whose shared
block (the unit's biases at the reference temperature, their thermal coefficients, the scale-factor
and misalignment corrections and the scale factors' thermal coefficients) is solved from each drive's
*Schur complement* on that block: the drives exchange nothing else, so the cost is that of the
single-drive calibrations plus a dense solve of a few dozen unknowns (linear in the number of drives,
and the drives may run in parallel).

Per drive ``d`` (its own smoother graph: navigation and bias states, calibration variable ``c_d``),
:func:`~bins500_graph.calibration.pipeline.calibrate` gives the solution ``x_d = (r_d, c_d)`` (``r_d``
the residual bias of the first keyframe, the variable that carries the bias prior) and its marginal
covariance ``Sigma_d``.  ``inv(Sigma_d)`` is the Schur complement of the drive's information matrix
onto ``x_d`` (all other states eliminated at the solution); the priors act on ``x_d`` alone, so the
drive's own information and information vector are, exactly in the linear model,

    S_d = inv(Sigma_d) - P_d,        eta_d = inv(Sigma_d) x_d                       (J1)

(the prior means are zero: ``P_d (x_d - 0)`` is the gradient the data balance at the solution).  The
drive's states map onto the shared block ``theta`` and its turn-on bias ``e_d``::

    r_d = b + b_T dT_d + e_d,        c_d = c + diag(s_T) dT_d   (scale elements of c)   (J2)

with ``dT_d`` the drive's mean temperature minus the factory reference, ``e_d ~ N(0, sigma_e^2)``:
``sigma_e^2 = repeatability^2 + bias_mean_sd(instability, tau, T_d)^2`` (the unit's run-to-run
repeatability: ``smoother.calibration_output.*_bias_repeatability_*`` when set, else the calibration
file's ``bias_repeatability_*`` blocks, else 0, :func:`bias_repeatability`; and the drive mean of the
in-run wander).  ``theta`` has the factory sigmas as priors.  The normal equations of
``sum_d [x_d^T S_d x_d / 2 - eta_d^T x_d] + theta^T P_theta theta / 2 + sum_d e_d^T e_d / (2 sigma_e^2)``
in ``(theta, e_1 .. e_D)`` are solved densely; the posterior covariance of ``theta`` is gated by
:func:`~bins500_graph.calibration.observability.gate` (the joint posterior) and the observable
corrections are composed with the factory file as in the single-drive pipeline (C1), the thermal
coefficients added to the factory's (``b_T,new = b_T,f + (I + E_f) db_T``: the ``E_f`` term, 1e-4 of a
1e-3 correction, is dropped).

One Gauss-Newton step on the shared block by default: the per-drive problems are linear in ``c`` to the
preintegration's first order (the IMU factor carries the calibration Jacobian) and the corrections are
1e-4.  ``outer_iterations=2`` calibrates every drive again with its prefilter applying the joint
estimate and re-solves; measured on the test drives, that second pass moves the shared block by up to
0.6 sigma (the thermal coefficients that the drives determine only through their differences;
``docs/calibration-planning.md``).

References
----------
Triggs, B., McLauchlan, P., Hartley, R., Fitzgibbon, A. (2000). Bundle adjustment - a modern synthesis,
section 6.1 (reduced camera system: Schur complement onto the shared parameters).
Golub, G. H., Van Loan, C. F. (2013). Matrix Computations, 4th ed., section 3.2.11 (Schur complements).
Maybeck, P. S. (1979). Stochastic Models, Estimation and Control, vol. 1, section 4.9.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import Recording
from bins500_graph.base.units import DPH_TO_RPS, MG_TO_MPS2, MPS2_TO_MG, PPM_TO_UNIT, RPS_TO_DPH
from bins500_graph.calibration.compose import refine_calibration
from bins500_graph.calibration.file import PARAMETER_NAMES, flat_parameters, new_provenance
from bins500_graph.calibration.model import AXIS_NAMES, TRIADS, Calibration, TriadCalibration
from bins500_graph.calibration.observability import GatingRule, Verdict, every_verdict, gate
from bins500_graph.calibration.pipeline import CalibrationRun, calibrate
from bins500_graph.calibration.posterior import BIAS_NAMES, bias_mean_sd
from bins500_graph.config import load_config
from bins500_graph.config.smoother import SmootherSettings

log = logging.getLogger(__name__)

__all__ = ["DriveContribution", "JointRun", "bias_repeatability", "joint_calibrate", "combine_drives",
           "drive_contribution"]

BIAS_TEMP_NAMES = tuple(f"gyro_bias_temp_{a}_dph_per_c" for a in AXIS_NAMES) + tuple(
    f"accel_bias_temp_{a}_mg_per_c" for a in AXIS_NAMES)


def _scale_temp_name(scale_name: str) -> str:
    triad, _, axis, _ = scale_name.split("_")
    return f"{triad}_scale_temp_{axis}_ppm_per_c"


@dataclass(frozen=True)
class DriveContribution:
    """What one drive passes to the joint problem: its information on (first-keyframe bias, corrections).

    Attributes
    ----------
    label : str  the drive's name (file name)
    names : tuple of str  ``BIAS_NAMES`` + the calibration names (unit of each name)
    information : (n, n) ndarray  ``S_d`` of (J1), the priors removed
    vector : (n,) ndarray  ``eta_d`` of (J1)
    temp_delta_c : float  mean temperature minus the factory reference [deg C]; NaN without a table
    duration_s : float  drive length (keyframes) [s]
    run : CalibrationRun or None  the single-drive calibration (not kept across processes)
    """

    label: str
    names: tuple[str, ...]
    information: np.ndarray
    vector: np.ndarray
    temp_delta_c: float
    duration_s: float
    run: CalibrationRun | None = None


def _mean_temperature(rec: Recording) -> float:
    temp = rec.temperature
    if temp is None or len(temp) == 0 or "temp_c" not in temp.columns:
        return float("nan")
    v = temp["temp_c"].to_numpy(float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def drive_contribution(run: CalibrationRun, rec: Recording, factory: Calibration, label: str,
                       offset: np.ndarray | None = None) -> DriveContribution:
    """The drive's information (J1) from its single-drive calibration.

    ``offset``: the drive's (bias, corrections) of the calibration its prefilter applied, relative to
    ``factory`` (an outer iteration primes the drives at the joint estimate); the drive's estimate is
    relative to that calibration, so ``eta_d`` gains ``S_d offset`` (first order)."""
    if run.first_covariance is None or run.first_estimate is None:
        raise Bins500Error(f"{label}: the calibration run carries no first-keyframe posterior")
    names = tuple(run.joint_names)
    cov = np.asarray(run.first_covariance, float)
    prior = np.concatenate([run.info["bias_prior_sd"], run.info["calibration_prior_sd"]])
    if prior.shape != (len(names),):
        raise Bins500Error(f"{label}: {len(names)} parameters but {prior.shape} prior sigmas")
    total = np.linalg.inv(0.5 * (cov + cov.T))
    total = 0.5 * (total + total.T)
    info = total - np.diag(1.0 / prior ** 2)
    # the drive's own information is positive semi-definite; clip the round-off of the subtraction
    w, V = np.linalg.eigh(info)
    info = (V * np.clip(w, 0.0, None)) @ V.T
    vec = total @ np.asarray(run.first_estimate, float)
    if offset is not None:
        vec = vec + info @ np.asarray(offset, float)
    temp_ref = factory.gyro.temp_ref_c
    return DriveContribution(label=label, names=names, information=info, vector=vec,
                             temp_delta_c=_mean_temperature(rec) - temp_ref,
                             duration_s=float(run.info.get("drive_s", 0.0)), run=run)


def _factory_sd(factory: Calibration, name: str) -> float | None:
    v = factory.sd.get(name)
    return float(v) if v is not None and np.isfinite(v) and v > 0 else None


@dataclass(frozen=True)
class JointSolution:
    """The shared block's estimate and posterior (unit of each name)."""

    names: tuple[str, ...]
    estimate: np.ndarray
    covariance: np.ndarray
    prior_sd: np.ndarray
    turn_on: np.ndarray  # (D, 6) per-drive turn-on bias estimates
    turn_on_sd: np.ndarray  # (D, 6) their prior sigma (repeatability with the in-run drive mean)
    repeatability: np.ndarray = field(default_factory=lambda: np.zeros(6))  # (6,) the unit's, deg/h and mg
    repeatability_source: str = ""


def bias_repeatability(settings: SmootherSettings, factory: Calibration) -> tuple[np.ndarray, str]:
    """The unit's run-to-run bias repeatability per bias (``BIAS_NAMES`` order, deg/h and mg) and its source.

    ``smoother.calibration_output.*_bias_repeatability_*`` when set (one figure per triad), else the
    calibration file's ``bias_repeatability_*`` blocks (the unit's model), else 0 (the drives' turn-on
    biases then differ only by the drive mean of the in-run wander)."""
    co = settings.calibration_output
    out = np.zeros(6)
    sources = []
    for k, (triad, value, to_human) in enumerate((("gyro", co.gyro_bias_repeatability_rps, RPS_TO_DPH),
                                                   ("accel", co.accel_bias_repeatability_mps2, MPS2_TO_MG))):
        names = BIAS_NAMES[3 * k:3 * k + 3]
        if value is not None:
            out[3 * k:3 * k + 3] = float(value) * to_human
            sources.append(f"{triad}: configuration")
        elif all(n in factory.bias_repeatability for n in names):
            out[3 * k:3 * k + 3] = [factory.bias_repeatability[n] for n in names]
            sources.append(f"{triad}: calibration file")
        else:
            sources.append(f"{triad}: none given (0)")
    return out, "; ".join(sources)


def _turn_on_sd(settings: SmootherSettings, duration_s: float, repeatability: np.ndarray) -> np.ndarray:
    co = settings.calibration_output
    g = bias_mean_sd(co.gyro_bias_instability_rps * RPS_TO_DPH, co.gyro_bias_instability_tau_s, duration_s)
    a = bias_mean_sd(co.accel_bias_instability_mps2 * MPS2_TO_MG, co.accel_bias_instability_tau_s, duration_s)
    return np.hypot(np.asarray(repeatability, float), np.r_[[g] * 3, [a] * 3])


def combine_drives(drives: Sequence[DriveContribution], factory: Calibration, settings: SmootherSettings,
                   *, bias_prior_sd: np.ndarray, calibration_prior_sd: np.ndarray,
                   thermal: bool = True) -> JointSolution:
    """Solve the joint problem (J2) from the drives' contributions.

    ``bias_prior_sd`` (6,), ``calibration_prior_sd`` (n_c,): the priors of the shared biases and
    corrections (those of the single-drive graphs).  ``thermal``: estimate the thermal coefficients
    (needs every drive's temperature and the factory sigmas of the coefficients).  The turn-on biases'
    prior: :func:`bias_repeatability` (configuration, else the calibration file) with the drive mean of
    the in-run wander.
    """
    repeatability, rep_source = bias_repeatability(settings, factory)
    if not drives:
        raise Bins500Error("joint calibration: no drives")
    names_d = drives[0].names
    if any(d.names != names_d for d in drives):
        raise Bins500Error("joint calibration: the drives estimate different parameters "
                           "(one smoother.calibration_states for all)")
    calib_names = names_d[6:]
    nc = len(calib_names)
    dT = np.array([d.temp_delta_c for d in drives])
    thermal = thermal and bool(np.all(np.isfinite(dT)))
    names: list[str] = list(BIAS_NAMES) + list(calib_names)
    prior: list[float] = list(np.asarray(bias_prior_sd, float)) + list(np.asarray(calibration_prior_sd, float))
    bias_temp_idx: list[tuple[int, int]] = []  # (column in theta, bias row 0..5)
    scale_temp_idx: list[tuple[int, int]] = []  # (column in theta, row of x_d)
    if thermal:
        for i, n in enumerate(BIAS_TEMP_NAMES):
            sd = _factory_sd(factory, n)
            if sd is not None:
                bias_temp_idx.append((len(names), i))
                names.append(n)
                prior.append(sd)
        for m, n in enumerate(calib_names):
            if "_scale_" in n:
                tn = _scale_temp_name(n)
                sd = _factory_sd(factory, tn)
                if sd is not None:
                    scale_temp_idx.append((len(names), 6 + m))
                    names.append(tn)
                    prior.append(sd)
    p = len(names)
    D = len(drives)
    n_all = p + 6 * D
    H = np.zeros((n_all, n_all))
    g = np.zeros(n_all)
    prior_arr = np.asarray(prior, float)
    H[np.arange(p), np.arange(p)] = 1.0 / prior_arr ** 2
    turn_sd = np.zeros((D, 6))
    for d, drv in enumerate(drives):
        J = np.zeros((6 + nc, n_all))
        J[np.arange(6 + nc), np.arange(6 + nc)] = 1.0
        for col, row in bias_temp_idx:
            J[row, col] = dT[d]
        for col, row in scale_temp_idx:
            J[row, col] = dT[d]
        e0 = p + 6 * d
        J[np.arange(6), e0 + np.arange(6)] = 1.0
        H += J.T @ drv.information @ J
        g += J.T @ drv.vector
        turn_sd[d] = _turn_on_sd(settings, drv.duration_s, repeatability)
        H[e0 + np.arange(6), e0 + np.arange(6)] += 1.0 / turn_sd[d] ** 2
    H = 0.5 * (H + H.T)
    try:
        L = np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        raise Bins500Error("joint calibration: the joint information matrix is not positive definite") from None
    Linv = np.linalg.inv(L)
    cov_all = Linv.T @ Linv
    z = cov_all @ g
    return JointSolution(names=tuple(names), estimate=z[:p], covariance=cov_all[:p, :p], prior_sd=prior_arr,
                         turn_on=z[p:].reshape(D, 6), turn_on_sd=turn_sd, repeatability=repeatability,
                         repeatability_source=rep_source)


def _with_thermal(cal: Calibration, corrections: Mapping[str, float]) -> Calibration:
    """Add thermal-coefficient corrections (unit of each name) to a calibration's coefficients."""
    triads = {}
    for t in TRIADS:
        tc = cal.triad(t)
        bt, st = tc.bias_temp.copy(), tc.scale_temp.copy()
        for a, axis in enumerate(AXIS_NAMES):
            bn = f"{t}_bias_temp_{axis}_{'dph' if t == 'gyro' else 'mg'}_per_c"
            if bn in corrections:
                bt[a] += corrections[bn] * (DPH_TO_RPS if t == "gyro" else MG_TO_MPS2)
            sn = f"{t}_scale_temp_{axis}_ppm_per_c"
            if sn in corrections:
                st[a] += corrections[sn] * PPM_TO_UNIT
        triads[t] = TriadCalibration(bias=tc.bias, scale=tc.scale, misalign=tc.misalign, bias_temp=bt,
                                     scale_temp=st, temp_ref_c=tc.temp_ref_c)
    return dataclasses.replace(cal, gyro=triads["gyro"], accel=triads["accel"])


@dataclass(frozen=True)
class JointRun:
    """A joint calibration: the per-drive runs, the shared solution, the gated refined calibration.

    ``table``: index :data:`PARAMETER_NAMES`, the columns of the single-drive table
    (:class:`~bins500_graph.calibration.pipeline.CalibrationRun`) plus ``observable_<label>`` and
    ``posterior_sd_<label>`` per drive (the drive's own calibration).
    """

    drives: tuple[DriveContribution, ...]
    solution: JointSolution
    refined: Calibration
    table: pd.DataFrame
    verdicts: dict[str, Verdict]
    timing_s: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


def _one_drive(args):
    rec, applied, factory, cfg, label, offset = args
    run = calibrate(rec, applied, cfg)
    c = drive_contribution(run, rec, factory, label, offset)
    return dataclasses.replace(c, run=None), run.table, run.timing_s, _solver(run)


def _solve_drives(jobs, workers: int, keep_runs: bool):
    """Calibrate every drive (in processes when ``workers > 1``): contributions, tables, timings, solvers."""
    out: tuple[list, list, list, list] = ([], [], [], [])
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
            for res in pool.map(_one_drive, jobs):
                for lst, v in zip(out, res):
                    lst.append(v)
        return out
    for rec, applied, factory, cfg, label, offset in jobs:
        run = calibrate(rec, applied, cfg)
        c = drive_contribution(run, rec, factory, label, offset)
        for lst, v in zip(out, (c if keep_runs else dataclasses.replace(c, run=None), run.table, run.timing_s,
                                _solver(run))):
            lst.append(v)
    return out


def _shared_at_drive(sol: JointSolution, names: Sequence[str], temp_delta_c: float) -> np.ndarray:
    """The shared block's (bias, corrections) at a drive's temperature (J2 without the turn-on bias)."""
    est = dict(zip(sol.names, sol.estimate))
    out = np.zeros(len(names))
    for i, n in enumerate(names):
        out[i] = est.get(n, 0.0)
        tn = (BIAS_TEMP_NAMES[BIAS_NAMES.index(n)] if n in BIAS_NAMES else
              _scale_temp_name(n) if "_scale_" in n else None)
        if tn is not None and tn in est and np.isfinite(temp_delta_c):
            out[i] += est[tn] * temp_delta_c
    return out


def _primed(factory: Calibration, sol: JointSolution) -> Calibration:
    """The factory calibration with every shared estimate composed in (the factory sigmas kept: the
    drives' priors keep their width, centred on the primed values)."""
    est = dict(zip(sol.names, sol.estimate))
    basic = {n: v for n, v in est.items() if "_temp_" not in n}
    cal = refine_calibration(factory, basic, {}, provenance=factory.provenance)
    return _with_thermal(cal, {n: v for n, v in est.items() if "_temp_" in n})


def _solver(run: CalibrationRun) -> dict[str, Any]:
    sv = run.smoothed.info.get("solver", {})
    return {k: sv.get(k) for k in ("iterations", "initial_error", "final_error", "converged", "reason", "ok")}


def joint_calibrate(recordings: Sequence[Recording], factory: Calibration, config: Mapping[str, Any] | None, *,
                    labels: Sequence[str] | None = None, provenance: Mapping[str, Any] | None = None,
                    workers: int = 1, keep_runs: bool = True, outer_iterations: int = 1) -> JointRun:
    """Calibrate the unit on several drives at once (the library behind ``bins500 calibrate REC1 REC2 ...``).

    Parameters
    ----------
    recordings : sequence of Recording  drives of one unit (each its own turn-on bias)
    factory : Calibration  the calibration every drive's prefilter applies (its sigmas are the priors)
    config : dict  merged configuration; gate thresholds and repeatability in ``smoother.calibration_output``
    labels : sequence of str, optional  drive names (default ``drive1 ...``)
    provenance : mapping, optional  provenance of the refined file
    workers : int  processes for the per-drive calibrations (1: in this process)
    keep_runs : bool  keep each drive's :class:`CalibrationRun` (``workers == 1`` only)
    outer_iterations : int  Gauss-Newton passes: after the first, every drive is calibrated again with its
        prefilter applying the joint estimate (all shared corrections, thermal included) and the shared
        block re-solved; ``info["outer_shift_sigma"]`` is each pass's largest change in posterior sigmas

    Returns
    -------
    JointRun
    """
    cfg = dict(config) if config is not None else load_config()
    if "smoother" not in cfg:
        cfg = load_config(overrides=cfg) if cfg else load_config()
    labels = list(labels) if labels is not None else [f"drive{i + 1}" for i in range(len(recordings))]
    if len(labels) != len(recordings) or not recordings:
        raise Bins500Error(f"joint calibration: {len(recordings)} recordings, {len(labels)} labels")
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    jobs = [(rec, factory, factory, cfg, lab, None) for rec, lab in zip(recordings, labels)]
    drives, tables, per_drive_timing, per_drive_solver = _solve_drives(jobs, workers, keep_runs)
    timing["drives"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    settings = SmootherSettings.from_config(cfg)
    first_table = tables[0]
    bias_prior = first_table.loc[list(BIAS_NAMES), "prior_sd"].to_numpy(float)
    calib_names = drives[0].names[6:]
    calib_prior = first_table.loc[list(calib_names), "prior_sd"].to_numpy(float)
    sol = combine_drives(drives, factory, settings, bias_prior_sd=bias_prior, calibration_prior_sd=calib_prior)
    timing["joint"] = time.perf_counter() - t0
    shifts = []
    for _ in range(1, max(int(outer_iterations), 1)):
        t1 = time.perf_counter()
        primed = _primed(factory, sol)
        jobs = [(rec, primed, factory, cfg, d.label, _shared_at_drive(sol, d.names, d.temp_delta_c))
                for rec, d in zip(recordings, drives)]
        drives, _, tm, per_drive_solver = _solve_drives(jobs, workers, keep_runs)
        for acc, t in zip(per_drive_timing, tm):
            for k, v in t.items():
                acc[k] = acc.get(k, 0.0) + v
        new = combine_drives(drives, factory, settings, bias_prior_sd=bias_prior, calibration_prior_sd=calib_prior)
        shifts.append(float(np.max(np.abs(new.estimate - sol.estimate) / np.sqrt(np.diag(new.covariance)))))
        log.info("joint calibrate: outer iteration %d moved the shared block by %.3g sigma at most", len(shifts) + 1,
                 shifts[-1])
        sol = new
        timing["drives"] += time.perf_counter() - t1
    t0 = time.perf_counter()
    rule = GatingRule.from_settings(settings.calibration_output)
    est = dict(zip(sol.names, sol.estimate))
    verdicts_est = gate(sol.names, sol.covariance, sol.prior_sd, rule,
                        estimate=[est[n] if n in factory.sd else np.nan for n in sol.names])
    post_sd = dict(zip(sol.names, np.sqrt(np.clip(np.diag(sol.covariance), 0.0, None))))
    verdicts: dict[str, Verdict] = every_verdict(
        verdicts_est, settings.calibration_states,
        thermal_why="thermal coefficient: the drives' temperatures or its factory sigma missing")
    # the sigma a new drive sees for a refined bias: the unit's posterior and the turn-on spread
    mean_turn_sd = sol.turn_on_sd.mean(axis=0)
    accepted = {n: est[n] for n, v in verdicts.items() if v.observable}
    new_sd = {}
    for n in accepted:
        s = post_sd[n]
        if n in BIAS_NAMES:
            s = float(np.hypot(s, mean_turn_sd[BIAS_NAMES.index(n)]))
        new_sd[n] = s
    obs_dict = {n: v.to_dict() for n, v in verdicts.items()}
    prov = dict(provenance) if provenance is not None else new_provenance("refined")
    prov.setdefault("joint", {"drives": [{"label": d.label, "temp_delta_c": d.temp_delta_c,
                                          "duration_s": d.duration_s} for d in drives]})
    basic = {n: v for n, v in accepted.items() if "_temp_" not in n}
    refined = refine_calibration(factory, basic, new_sd, provenance=prov, observability=obs_dict)
    refined = _with_thermal(refined, {n: v for n, v in accepted.items() if "_temp_" in n})

    f_flat, r_flat = flat_parameters(factory), flat_parameters(refined)
    rows = []
    for n in PARAMETER_NAMES:
        v = verdicts[n]
        row = {"parameter": n, "factory": f_flat[n], "refined": r_flat[n], "sd": refined.sd.get(n, np.nan),
               "correction": est.get(n, np.nan), "posterior_sd": post_sd.get(n, np.nan),
               "prior_sd": v.prior_sd if v.prior_sd is not None else factory.sd.get(n, np.nan),
               "sd_ratio": v.sd_ratio if v.sd_ratio is not None else np.nan, "observable": bool(v.observable),
               "reason": v.reason, "correlated_with": "; ".join(f"{p}:{c:+.2f}" for p, c in v.correlated_with)}
        for d, tab in zip(drives, tables):
            row[f"observable_{d.label}"] = bool(tab.loc[n, "observable"])
            row[f"posterior_sd_{d.label}"] = float(tab.loc[n, "posterior_sd"])
        rows.append(row)
    table = pd.DataFrame(rows).set_index("parameter")
    timing["joint"] += time.perf_counter() - t0
    single_any = np.zeros(len(table), bool)
    for d in drives:
        single_any |= table[f"observable_{d.label}"].to_numpy(bool)
    gained = [n for n, o, s in zip(table.index, table["observable"], single_any) if o and not s]
    n_obs = int(table["observable"].sum())
    log.info("joint calibrate: %d drives, %d of %d parameters observable (%d that no single drive makes "
             "observable: %s)", len(drives), n_obs, len(sol.names), len(gained), ", ".join(gained))
    info = {"n_drives": len(drives), "n_estimated": len(sol.names), "n_observable": n_obs,
            "gained": gained, "gate": dataclasses.asdict(rule), "per_drive_timing_s": per_drive_timing,
            "per_drive_solver": per_drive_solver,
            "turn_on_bias": {d.label: dict(zip(BIAS_NAMES, sol.turn_on[i].tolist())) for i, d in enumerate(drives)},
            "turn_on_sd": dict(zip(BIAS_NAMES, mean_turn_sd.tolist())),
            "bias_repeatability": dict(zip(BIAS_NAMES, sol.repeatability.tolist())),
            "bias_repeatability_source": sol.repeatability_source,
            "outer_iterations": max(int(outer_iterations), 1), "outer_shift_sigma": shifts}
    return JointRun(drives=tuple(drives), solution=sol, refined=refined, table=table, verdicts=verdicts,
                    timing_s=timing, info=info)
