"""Calibration route planner: what a drive will make observable, predicted before driving.

The smoother's posterior on the calibration block depends on the data only through the Jacobians of
its factors (the trajectory and the sensor noise), not on the measured values.  :func:`plan_route`
builds the smoother's graph of a planned route (a simulated drive of the unit's preset: its IMU and
GNSS noise, GNSS outages, the alignment standstill), linearises it at the *planned trajectory* (the
simulator's truth, zero corrections; no forward filter, no solve), and takes the chain-arrow marginals
of the (bias, calibration) block (:func:`bins500_graph.calibration.posterior.posterior_blocks`, the
same computation ``bins500 calibrate`` makes at its solution).  The gate of
:mod:`bins500_graph.calibration.observability` on that covariance is the predicted verdict.

Manoeuvres (:data:`MANOEUVRES`: figure-eights, a stop, turns in place, hills) are ranked by the sd
each would give appended to the route: a manoeuvre's own information on (bias, calibration) (its
Schur complement, the priors removed; (J1) of :mod:`bins500_graph.calibration.joint`) is added to the
route's.  The manoeuvre is simulated on its own (no alignment of its own; the first pose only under the
weak gauge prior), so its navigation states do not profit from the route's: the gain is a slight
under-estimate of the gain of the manoeuvre driven at the end of the route.

References
----------
Groves, P. D. (2013), section 14.1.3 (observability of INS error states; the effect of manoeuvres).
Rothman, Y., Klein, I., Filin, S. (2014). Analytical observability analysis of INS with vehicle
constraints. Navigation 61(3), 227-236.
"""

from __future__ import annotations

import copy
import logging
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import pandas as pd

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import NAV_COLUMNS, Recording
from bins500_graph.calibration.model import Calibration
from bins500_graph.calibration.observability import GatingRule, Verdict, every_verdict, gate
from bins500_graph.calibration.pipeline import bias_prior_sd
from bins500_graph.calibration.posterior import posterior_blocks
from bins500_graph.config import load_config
from bins500_graph.config.smoother import SmootherSettings
from bins500_graph.prefilter.stage import clean_imu

log = logging.getLogger(__name__)

__all__ = ["MANOEUVRES", "Plan", "plan_route", "route_from_csv", "route_information", "simulate_route"]

#: candidate manoeuvres: name -> (simulator profile, duration [s], what it is)
MANOEUVRES: dict[str, tuple[str, float, str]] = {
    "figure8": ("figure8", 600.0, "figure-eights, 50 m loops at 10 m/s (600 s)"),
    "stop": ("static", 300.0, "a stop of 300 s"),
    "turn_in_place": ("spin", 600.0, "turns in place at 0.3 rad/s, both ways (600 s)"),
    "hills": ("hills", 600.0, "hills of 8 % grade at 15 m/s (600 s)"),
}
PLAN_TRUTH_RATE_HZ = 10.0  # rows of the planned trajectory (the linearisation point)
DEFAULT_PLAN_IMU_RATE_HZ = 20.0  # the information is a density: 20 Hz and 50 Hz agree to 0.1 % (docs/calibration-planning.md)


def simulate_route(profile, *, duration_s: float | None = None, align_s: float | None = None,
                   imu_rate_hz: float = DEFAULT_PLAN_IMU_RATE_HZ, seed: int = 0, sensor: str = "bins500",
                   origin_lla_deg: tuple[float, float, float] | None = None) -> Recording:
    """A planned route: a simulated drive of the profile (a name, or a built
    :class:`~bins500_graph.sim.profiles.Profile` such as a route CSV's) with the preset's noise (its
    truth is the plan)."""
    from bins500_graph.sim.simulate import simulate

    return simulate(profile, duration_s=duration_s, align_s=align_s, imu_rate_hz=imu_rate_hz, seed=seed,
                    sensor=sensor, truth_rate_hz=PLAN_TRUTH_RATE_HZ, origin_lla_deg=origin_lla_deg)


def route_from_csv(path, *, imu_rate_hz: float = DEFAULT_PLAN_IMU_RATE_HZ, seed: int = 0, sensor: str = "bins500",
                   origin_lla_deg: tuple[float, float, float] | None = None) -> tuple[Recording, dict]:
    """A planned route from a trajectory CSV (:mod:`bins500_graph.sim.route`): smoothed, its kinematics
    derived, the unit's IMU and GNSS simulated along it.  Returns the recording and what the smoothing did
    (``max_deviation_m``: the integrated trajectory against the CSV's positions)."""
    from bins500_graph.sim.route import deviation_m, read_route_csv, route_profile

    table = read_route_csv(path, origin_lla_deg=origin_lla_deg)
    rp = route_profile(table)
    rec = simulate_route(rp.profile, imu_rate_hz=imu_rate_hz, seed=seed, sensor=sensor, origin_lla_deg=rp.origin_lla_deg)
    tr = rec.truth
    lat, lon, h = (tr[c].to_numpy(float) for c in ("lat", "lon", "h"))
    ref_b = rec.meta.installation.lever_imu_to_vehicle_ref_b
    if ref_b is not None:  # the CSV is the path of the vehicle's reference point, the truth the IMU origin's
        from bins500_graph.base import earth
        from bins500_graph.base.transform import rpy_to_R

        d_n = rpy_to_R(*(tr[c].to_numpy(float) for c in ("roll", "pitch", "heading"))) @ np.asarray(ref_b, float)
        r_m, r_n = earth.radii(lat)
        lat, lon = lat + d_n[:, 0] / (r_m + h), lon + d_n[:, 1] / ((r_n + h) * np.cos(lat))
    info = dict(rp.info, origin_lla_deg=list(rp.origin_lla_deg),
                max_deviation_m=deviation_m(table, lat, lon, tr.index.to_numpy(float)))
    if info["max_deviation_m"] > 10.0:
        log.warning("%s: the smoothed route strays up to %.1f m from the CSV's positions (positions too "
                    "coarse for the motion)", path, info["max_deviation_m"])
    return rec, info


@dataclass(frozen=True)
class RouteInformation:
    """The route's posterior and own information on (bias, calibration) (unit of each name)."""

    names: tuple[str, ...]
    covariance: np.ndarray  # mid-route posterior, priors included
    information: np.ndarray  # the route's own information (first keyframe), priors removed
    prior_sd: np.ndarray
    last_state_sd: np.ndarray  # (9,) SI: rotation, position (body axes), velocity of the last keyframe


def _linearisation_point(rec: Recording, factory: Calibration, cfg: Mapping[str, Any]) -> pd.DataFrame:
    if rec.truth is not None and len(rec.truth):
        truth = rec.truth[list(NAV_COLUMNS)]
        t = truth.index.to_numpy(float)
        if len(t) > 2 and np.median(np.diff(t)) < 1.0 / PLAN_TRUTH_RATE_HZ:
            # the keyframes are 1 s apart: the linearisation point from the truth at 10 Hz (linear
            # interpolation error a dt^2 / 8 ~ mm, attitude by slerp) costs a tenth of the 100 Hz rows
            keep = np.unique(np.searchsorted(t, np.arange(t[0], t[-1], 1.0 / PLAN_TRUTH_RATE_HZ)))
            truth = truth.iloc[np.union1d(keep, [len(t) - 1])]
        return truth.copy()
    from bins500_graph.filter.forward import run_forward

    log.info("plan: the route has no truth; the forward filter's trajectory is the linearisation point")
    return run_forward(rec, cfg, factory).trajectory[list(NAV_COLUMNS)].copy()


def _prior_sd(names, factory: Calibration, settings: SmootherSettings, calib_prior_si: np.ndarray,
              to_human: np.ndarray) -> np.ndarray:
    return np.concatenate([bias_prior_sd(factory, settings.prior), calib_prior_si * to_human])


def route_information(rec: Recording, factory: Calibration, config: Mapping[str, Any]) -> RouteInformation:
    """Linearise the smoother's graph of ``rec`` at its planned trajectory and return the (bias,
    calibration) posterior and the route's own information."""
    settings = SmootherSettings.from_config(config)
    imu = clean_imu(rec, factory, config)
    init = _linearisation_point(rec, factory, config)
    names, blocks = posterior_blocks(rec, imu, init, settings, factory, values_initial=True)
    from bins500_graph.smoother.calibration_state import CalibrationState

    cs = CalibrationState.select(settings.calibration_states, settings.calibration_custom)
    prior = _prior_sd(names, factory, settings, blocks["prior_sd_si"], cs.to_human)
    first = blocks["first"]
    total = np.linalg.inv(0.5 * (first + first.T))
    info = 0.5 * (total + total.T) - np.diag(1.0 / prior ** 2)
    w, V = np.linalg.eigh(info)
    info = (V * np.clip(w, 0.0, None)) @ V.T
    return RouteInformation(names=tuple(names), covariance=blocks["mid"], information=info, prior_sd=prior,
                            last_state_sd=np.asarray(blocks["last_state_sd_si"], float))


def _verdicts(names, cov, prior, rule: GatingRule, settings: SmootherSettings) -> dict[str, Verdict]:
    return every_verdict(gate(names, cov, prior, rule), settings.calibration_states)


@dataclass(frozen=True)
class Plan:
    """The planner's answer.

    Attributes
    ----------
    verdicts : dict name -> Verdict  predicted gate verdict of every parameter (``posterior_sd`` the sd)
    table : DataFrame  index parameter: ``sd``, ``prior_sd``, ``sd_ratio``, ``observable``, ``reason``
    manoeuvres : DataFrame  one row per candidate, best first: ``description``, ``n_newly_observable``,
        ``newly_observable``, ``mean_sd_gain`` (mean over the estimated parameters of 1 - sd_after/sd_before)
    gains : dict  candidate -> {parameter: sd after}
    timing_s : dict
    """

    verdicts: dict[str, Verdict]
    table: pd.DataFrame
    manoeuvres: pd.DataFrame
    gains: dict[str, dict[str, float]] = field(default_factory=dict)
    timing_s: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


def _table(verdicts: Mapping[str, Verdict]) -> pd.DataFrame:
    rows = [{"parameter": n, "sd": np.nan if v.posterior_sd is None else v.posterior_sd,
             "prior_sd": np.nan if v.prior_sd is None else v.prior_sd,
             "sd_ratio": np.nan if v.sd_ratio is None else v.sd_ratio, "observable": bool(v.observable),
             "reason": v.reason} for n, v in verdicts.items()]
    return pd.DataFrame(rows).set_index("parameter")


def plan_route(rec: Recording, factory: Calibration, config: Mapping[str, Any] | None = None, *,
               manoeuvres: Mapping[str, tuple[str, float, str]] | None = None,
               imu_rate_hz: float = DEFAULT_PLAN_IMU_RATE_HZ, sensor: str = "bins500", seed: int = 0) -> Plan:
    """Predict the calibration posterior of a route and rank the manoeuvres that would add to it.

    Parameters
    ----------
    rec : Recording  the planned route (:func:`simulate_route`, or a recording: its truth, else its forward
        solution, is the trajectory)
    factory : Calibration  the unit's calibration (its sigmas are the priors)
    config : dict, optional  merged configuration (the unit's noise, the gate)
    manoeuvres : mapping, optional  candidates (default :data:`MANOEUVRES`); empty: no ranking
    imu_rate_hz, sensor, seed : the candidates' simulation
    """
    cfg = dict(config) if config is not None else load_config()
    if "smoother" not in cfg:
        cfg = load_config(overrides=cfg) if cfg else load_config()
    settings = SmootherSettings.from_config(cfg)
    rule = GatingRule.from_settings(settings.calibration_output)
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    route = route_information(rec, factory, cfg)
    timing["route"] = time.perf_counter() - t0
    verdicts = _verdicts(route.names, route.covariance, route.prior_sd, rule, settings)
    table = _table(verdicts)
    base_sd = np.sqrt(np.diag(route.covariance))
    base_obs = {n for n, v in verdicts.items() if v.observable}
    cands = MANOEUVRES if manoeuvres is None else manoeuvres
    rows, gains = [], {}
    P = np.diag(1.0 / route.prior_sd ** 2)
    # the route's information on the mid-route variables: inv(mid) - P (a constant bias: first ~ mid)
    route_info_mid = np.linalg.inv(route.covariance) - P
    # continuity: the manoeuvre starts where the route ends, its first state known as well as the route's
    # last (isotropic sigmas from that keyframe's marginal; its correlation with the calibration is dropped)
    sd = route.last_state_sd
    seg_cfg = copy.deepcopy(cfg)
    seg_cfg["smoother"]["prior"].update({"initial_att_sd_deg": float(np.degrees(sd[0:3].max())),
                                         "initial_pos_sd_m": float(sd[3:6].max()),
                                         "initial_vel_sd_mps": float(sd[6:9].max())})
    t0 = time.perf_counter()
    for name, (profile, duration, text) in cands.items():
        seg = simulate_route(profile, duration_s=duration, align_s=0.0, imu_rate_hz=imu_rate_hz, seed=seed,
                             sensor=sensor)
        ci = route_information(seg, factory, seg_cfg)
        if ci.names != route.names:
            raise Bins500Error(f"plan: manoeuvre {name} estimates other parameters than the route")
        cov = np.linalg.inv(route_info_mid + ci.information + P)
        vd = _verdicts(route.names, cov, route.prior_sd, rule, settings)
        sd = np.sqrt(np.diag(cov))
        new = [n for n, v in vd.items() if v.observable and n not in base_obs]
        gains[name] = dict(zip(route.names, sd.tolist()))
        rows.append({"manoeuvre": name, "description": text, "n_newly_observable": len(new),
                     "newly_observable": ", ".join(new), "mean_sd_gain": float(np.mean(1.0 - sd / base_sd))})
    timing["manoeuvres"] = time.perf_counter() - t0
    man = pd.DataFrame(rows, columns=["manoeuvre", "description", "n_newly_observable", "newly_observable",
                                      "mean_sd_gain"])
    if len(man):
        man = man.sort_values(["n_newly_observable", "mean_sd_gain"], ascending=False).set_index("manoeuvre")
    info = {"n_estimated": len(route.names), "n_observable": len(base_obs), "gate": rule.__dict__,
            "duration_s": float(rec.duration_s), "imu_rate_hz": float(rec.meta.sensor.imu_rate_hz)}
    return Plan(verdicts=verdicts, table=table, manoeuvres=man, gains=gains, timing_s=timing, info=info)
