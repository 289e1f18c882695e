"""The drive simulator: profile -> exact trajectory -> ideal IMU -> sensor errors -> Recording.

:func:`simulate` builds a :class:`~bins500_graph.base.tables.Recording` whose truth is exact and whose
every injected error is recorded in ``meta.true_sensor_errors``:

``calibration``
    The unit's true total parameters (factory + residual), calibration-file form (human units).  The
    raw output is generated from exactly these (rounded-to-file) values.
``residual``
    The residual part alone (what a post-drive calibration should find relative to the factory file).
``noise``
    The unit's realised noise (drawn per ``unit_seed`` around the preset's datasheet figures, see
    :mod:`bins500_graph.sim.sensors`): ARW, VRW, Gauss-Markov sigma, correlation time, drift ``1/tau``
    and diffusion ``2 sigma^2 / tau`` per triad (summaries) and per axis (``axes``); the datasheet
    figures and the spread they were drawn with; quanta.
``faults``
    ``{"t_s", "sensor", "axis", "kind", "size", "unit"}`` per spike, stuck axis, dropped sample.
``gnss_outliers``, ``gnss_outages``, ``gnss_noise``, ``temperature``
    Multipath outliers (time, NED error), outage windows, GNSS sigmas, the temperature law.
``gm_history``, ``manoeuvres``
    The Gauss-Markov biases at 1 Hz; the planner's manoeuvre log (the truth of the drive's story).
``odometer``
    With ``odometer=True``: the wheel-speed sensor's scale-factor error, noise, quantum and rate.

Tables (index ``t_s`` from the start of the drive; epoch ``t0_ns`` 2026-06-01T08:00:00 GPST, ns since the GPS epoch):

``imu``
    Increments over the intervals ending at ``k / imu_rate_hz``, ``k = 1..N`` (dropped samples are
    missing rows; ``dt`` stays the nominal interval).
``gnss``
    Fixes exactly at ``k / gnss_rate_hz``, ``k = 0, 1, ...``, except inside the urban outages (no rows
    there: the receiver logs nothing; the windows are in ``true_sensor_errors["gnss_outages"]``).
``truth``
    At ``k / truth_rate_hz`` from ``t = 0``: :data:`~bins500_graph.base.tables.TRUTH_COLUMNS` of the IMU
    origin and axes, plus the Gauss-Markov bias during the IMU sample that ends at (or covers) ``t_s``:
    ``gyro_gm_x..z`` [rad/s] and ``accel_gm_x..z`` [m/s^2] (zero in an ideal drive).  The same history
    at 1 Hz is in ``true_sensor_errors["gm_history"]`` (``t_s``, ``gyro_dph``, ``accel_mg``), which
    survives file formats that keep only the standard truth columns.
``temperature``
    ``temp_c`` at 1 Hz from ``t = 0``.
``odometer`` (``odometer=True`` and a preset with an ``odometer`` section)
    ``speed_mps``, ``sd_mps`` at ``k / rate_hz``: the wheel speed of the reference point.

The vehicle: every profile but ``walk`` (a ``pedestrian``, :data:`bins500_graph.sim.profiles.PROFILE_VEHICLE`) is a land vehicle
(``installation.vehicle = "land"``) whose reference point, the rear-axle centre on the road, moves along
the vehicle's x axis; the IMU origin sits at the preset's ``lever_imu_to_vehicle_ref_m`` from it (exact
kinematics, :mod:`bins500_graph.sim.kinematics`), recorded as ``installation.lever_imu_to_vehicle_ref_b``.
A pedestrian has no reference point (``None``; the IMU origin moves along the path).

``--ideal`` turns every sensor and GNSS error off: raw == true increments, GNSS exact at the antenna,
no outliers, no outages, and the factory-calibration snapshot is the identity, so a prefilter is a
no-op.  The mounting ``R_vb`` and the lever arm are kept.

The alignment cyclogram is ``coarse_s = min(100, align_s / 6)`` and ``fine_s = align_s``
(``demo``: 100 s and 600 s, as in the BINS-500 paper).

References
----------
Chernodarov et al., Semi-natural testing of the BINS-500 software (the cyclogram and the unit).
Groves, P. D. (2013), chapters 4 (sensor errors), 5 (mechanization), 9 (GNSS).
"""

from __future__ import annotations

import dataclasses

import datetime as _dt
import logging
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from bins500_graph._version import __version__
from bins500_graph.calibration.model import Calibration
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.tables import (DTHETA_COLUMNS, DV_COLUMNS, GNSS_COLUMNS, InstallationMeta, Recording,
                                     RecordingMeta, SensorMeta, TRUTH_COLUMNS, make_table)
from bins500_graph.sim import profiles as _profiles
from bins500_graph.sim import sensors as _sensors
from bins500_graph.sim.gnss import simulate_gnss
from bins500_graph.sim.kinematics import MAX_ABS_LAT_DEG, Trajectory, ideal_imu
from bins500_graph.base.transform import rpy_to_R
from bins500_graph.base.units import DEG_TO_RAD, MPS2_TO_MG, RAD_TO_DEG, RPS_TO_DPH, S_TO_NS
from bins500_graph.calibration.file import calibration_from_dict, calibration_to_dict, load_calibration
from bins500_graph.io.mcap import read_info, write_recording

log = logging.getLogger(__name__)

GENERATOR_VERSION = "sim-4"  # bump when the same inputs would give different arrays
DEFAULT_ORIGIN_LLA_DEG = (55.98, 37.18, 200.0)  # Zelenograd, where the paper's unit was built
# 2026-06-01T08:00:00 GPST, counted in ns from the GPS epoch 1980-01-06 (the package convention)
_GPS_EPOCH = _dt.datetime(1980, 1, 6, tzinfo=_dt.timezone.utc)
T0_NS = int((_dt.datetime(2026, 6, 1, 8, 0, 0, tzinfo=_dt.timezone.utc) - _GPS_EPOCH).total_seconds()) * S_TO_NS
GM_COLUMNS = ("gyro_gm_x", "gyro_gm_y", "gyro_gm_z", "accel_gm_x", "accel_gm_y", "accel_gm_z")
TRUTH_SIM_COLUMNS = TRUTH_COLUMNS + GM_COLUMNS
# independent random streams (SeedSequence children), by name
# (appended names leave the earlier children unchanged)
_STREAMS = ("residual", "temperature", "gyro_gm", "accel_gm", "gyro_white", "accel_white", "faults", "gnss",
            "unit_noise", "odometer")
# the unit's own properties (follow unit_seed): residual calibration and the noise drawn around the datasheet
_UNIT_STREAMS = ("residual", "unit_noise")


def _streams(seed: int) -> dict[str, np.random.Generator]:
    children = np.random.SeedSequence([int(seed), 0xB1A5500]).spawn(len(_STREAMS))
    return {name: np.random.default_rng(child) for name, child in zip(_STREAMS, children)}


def _check_rate(value, name: str) -> float:
    try:
        rate = float(value)
    except (TypeError, ValueError):
        raise Bins500Error(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(rate) or rate <= 0.0:
        raise Bins500Error(f"{name} must be positive, got {value!r}")
    return rate


def _check_origin(origin) -> tuple[float, float, float]:
    try:
        lat, lon, h = (float(v) for v in origin)
    except (TypeError, ValueError):
        raise Bins500Error(f"origin must be (lat_deg, lon_deg, h_m), got {origin!r}") from None
    if not all(np.isfinite([lat, lon, h])) or abs(lat) >= MAX_ABS_LAT_DEG or abs(lon) > 360.0 \
            or not -1.0e4 < h < 1.0e5:
        raise Bins500Error(f"origin {origin!r} out of range (|lat| < {MAX_ABS_LAT_DEG} deg: the poles are "
                           f"excluded; |lon| <= 360 deg; -10 km < h < 100 km)")
    return lat, lon, h


def _identity_factory(factory: Calibration) -> Calibration:
    return Calibration(unit_serial=factory.unit_serial,
                       provenance={"kind": "manual", "unit_model": factory.provenance.get("unit_model", "unknown"),
                                   "notes": "identity calibration: ideal simulated drive (raw == true)"})


def simulate(profile: "str | _profiles.Profile" = "demo", *, duration_s: float | None = None, align_s: float | None = None,
             imu_rate_hz: float = 1000.0, gnss_rate_hz: float = 1.0,
             origin_lla_deg: tuple[float, float, float] | None = None, seed: int = 0,
             ideal: bool = False, sensor: str = "bins500", truth_rate_hz: float = 100.0,
             unit_seed: int | None = None, temp_offset_c: float = 0.0, odometer: bool = False) -> Recording:
    """Simulate a drive (see the module docstring for what the recording holds).

    Parameters
    ----------
    profile : {"demo", "figure8", "straight", "static", "sine", "walk", "spin", "hills"} or Profile
        A profile name, or a built :class:`~bins500_graph.sim.profiles.Profile` (a planned route from a
        CSV, :mod:`bins500_graph.sim.route`; ``duration_s``, ``align_s`` are then its own).
    duration_s, align_s : float, optional
        Total duration and initial standstill [s]; profile defaults when None.
    imu_rate_hz, gnss_rate_hz, truth_rate_hz : float
        Rates of the IMU samples, GNSS fixes and truth rows [Hz].
    origin_lla_deg : (3,) tuple, optional
        Start point of the vehicle's reference point (lat [deg], lon [deg], ellipsoidal h [m]); default
        Zelenograd.  The IMU origin starts ``lever_imu_to_vehicle_ref_b`` from it (the alignment metadata
        holds the IMU's start point).
    seed : int
        Manoeuvres, residual calibration, noise, faults and GNSS errors all follow from it.
    ideal : bool
        No sensor or GNSS errors (see the module docstring).
    sensor : str
        Preset name (``bins500``, ``mems``) or a preset YAML path.
    unit_seed : int, optional
        Draws the unit (its residual calibration and the noise parameters it realises around the
        preset's datasheet figures) from this seed instead of ``seed``: drives with the same
        ``unit_seed`` and different ``seed`` are the same unit (same true calibration, ARW, VRW,
        Gauss-Markov sigma and tau) with new manoeuvres, noise samples, temperature ripple and GNSS
        errors.  ``None`` (default): ``seed``.
    temp_offset_c : float
        Added to the preset's temperature law [deg C] (drives of one unit on a cold and a hot day:
        the thermal coefficients act through ``T - temp_ref_c``).
    odometer : bool
        Also simulate the preset's wheel-speed sensor (the ``odometer`` table); ``--ideal``: exact speed.

    Returns
    -------
    Recording

    Raises
    ------
    Bins500Error
        Bad profile, duration, rate, origin or preset; a drive that reaches a pole.
    """

    started = time.perf_counter()
    imu_rate = _check_rate(imu_rate_hz, "imu rate")
    gnss_rate = _check_rate(gnss_rate_hz, "gnss rate")
    truth_rate = _check_rate(truth_rate_hz, "truth rate")
    if gnss_rate > imu_rate:
        raise Bins500Error(f"gnss rate ({gnss_rate:g} Hz) must not exceed the imu rate ({imu_rate:g} Hz)")
    origin = _check_origin(DEFAULT_ORIGIN_LLA_DEG if origin_lla_deg is None else origin_lla_deg)
    if isinstance(profile, _profiles.Profile):
        prof = profile
        profile = prof.name
    else:
        prof = _profiles.build_profile(profile, duration_s=duration_s, align_s=align_s, seed=seed)
    preset = _sensors.load_sensor_preset(sensor)
    if ideal:
        preset = _sensors.ideal_preset(preset)
    rngs = _streams(seed)
    if unit_seed is not None:
        unit_rngs = _streams(int(unit_seed))
        rngs.update({name: unit_rngs[name] for name in _UNIT_STREAMS})

    R_vb = rpy_to_R(*preset.boresight_rpy)
    lever_b = preset.lever_imu_to_ant_b.copy()
    vehicle = _profiles.PROFILE_VEHICLE.get(profile, "land")
    ref_b = preset.lever_imu_to_vehicle_ref_b if vehicle == "land" else None
    if ref_b is None:
        ref_b = np.zeros(3)  # the IMU origin is the reference point
    traj = Trajectory.from_profile(prof, lat0=origin[0] * DEG_TO_RAD, lon0=origin[1] * DEG_TO_RAD, h0=origin[2],
                                   R_vb=R_vb, imu_offset_v=-(R_vb @ ref_b))

    # ---- ideal IMU on the sample grid
    n_imu = int(round(prof.duration_s * imu_rate))
    if n_imu < 2:
        raise Bins500Error(f"duration {prof.duration_s:g} s gives fewer than 2 IMU samples")
    t_imu = np.arange(1, n_imu + 1, dtype=np.float64) / imu_rate
    dt = np.full(n_imu, 1.0 / imu_rate)
    dtheta_true, dv_true = ideal_imu(traj, t_imu, t_prev_s=0.0)

    # ---- calibration: factory snapshot and the unit's true total parameters
    factory = load_calibration(preset.factory_calibration_path())
    temperature = _sensors.TemperatureProfile.from_preset(preset, rngs["temperature"])
    if temp_offset_c:
        temperature = dataclasses.replace(temperature, start_c=temperature.start_c + float(temp_offset_c),
                                          end_c=temperature.end_c + float(temp_offset_c))
    temp_imu = temperature.temp_c(t_imu)
    model = str(factory.provenance.get("unit_model", preset.model))
    sim_provenance = {"kind": "simulated", "unit_model": model,
                      "software": f"bins500-graph {__version__}", "generator_version": GENERATOR_VERSION,
                      "notes": f"true parameters of the simulated unit (profile {profile}, seed {seed})"}
    unit = _sensors.draw_unit_noise(preset, rngs["unit_noise"])
    gm_gyro = np.zeros((n_imu + 1, 3))
    gm_accel = np.zeros((n_imu + 1, 3))
    faults: list = []
    keep = np.ones(n_imu, dtype=bool)
    if ideal:
        factory = _identity_factory(factory)
        residual = Calibration(unit_serial=factory.unit_serial, provenance=dict(sim_provenance))
        true_total = Calibration(unit_serial=factory.unit_serial, provenance=dict(sim_provenance))
        gyro_raw, accel_raw = dtheta_true.copy(), dv_true.copy()
    else:
        residual = _sensors.with_temp_ref(_sensors.draw_residual(preset, rngs["residual"]),
                                          factory.gyro.temp_ref_c, unit_serial=factory.unit_serial,
                                          provenance=dict(sim_provenance, notes="residual = true - factory"))
        total = _sensors.combine_calibrations(factory, residual, unit_serial=factory.unit_serial,
                                              provenance=dict(sim_provenance))
        # generate from exactly the values the record holds (file form rounds to 12 digits)
        true_total = calibration_from_dict(calibration_to_dict(total))
        gm_gyro = _sensors.gauss_markov(n_imu, 1.0 / imu_rate, unit.gyro_gm_sigma, unit.gyro_gm_tau_s,
                                        rngs["gyro_gm"])
        gm_accel = _sensors.gauss_markov(n_imu, 1.0 / imu_rate, unit.accel_gm_sigma, unit.accel_gm_tau_s,
                                         rngs["accel_gm"])
        gyro_raw = _sensors.triad_output(dtheta_true, dt, temp_imu, true_total.gyro, gm_gyro[1:],
                                         unit.gyro_white, preset.gyro.quantum, rngs["gyro_white"])
        accel_raw = _sensors.triad_output(dv_true, dt, temp_imu, true_total.accel, gm_accel[1:],
                                          unit.accel_white, preset.accel.quantum, rngs["accel_white"])
        gyro_raw, accel_raw, keep, faults = _sensors.inject_faults(gyro_raw, accel_raw, t_imu, preset,
                                                                   rngs["faults"])
    imu_cols = {"dt": dt[keep]}
    for j, name in enumerate(DTHETA_COLUMNS):
        imu_cols[name] = gyro_raw[keep, j]
    for j, name in enumerate(DV_COLUMNS):
        imu_cols[name] = accel_raw[keep, j]
    imu = make_table(t_imu[keep], imu_cols, T0_NS)

    # ---- GNSS
    n_fix = int(np.floor(prof.duration_s * gnss_rate + 1e-9))
    t_fix = np.arange(0, n_fix + 1, dtype=np.float64) / gnss_rate
    outages = [] if ideal else list(prof.gnss_outages_s)
    t_kept, gnss_cols, outliers = simulate_gnss(traj, t_fix, lever_b, preset.gnss, outages, rngs["gnss"],
                                                noise=not ideal)
    gnss = make_table(t_kept, {c: gnss_cols[c] for c in GNSS_COLUMNS}, T0_NS)

    # ---- truth (IMU origin and axes) with the Gauss-Markov histories
    n_truth = int(np.floor(prof.duration_s * truth_rate + 1e-9))
    t_truth = np.arange(0, n_truth + 1, dtype=np.float64) / truth_rate
    ev = traj.evaluate(t_truth)
    # the IMU sample whose interval (t_{k-1}, t_k] covers t; row 0 of the GM arrays is the start state
    k_cover = np.clip(np.ceil(t_truth * imu_rate - 1e-6).astype(np.int64), 0, n_imu)
    truth_cols = {"lat": ev["lat"], "lon": ev["lon"], "h": ev["h"], "vel_n": ev["vel_n"][:, 0],
                  "vel_e": ev["vel_n"][:, 1], "vel_d": ev["vel_n"][:, 2], "roll": ev["roll"],
                  "pitch": ev["pitch"], "heading": ev["heading"]}
    for j, axis in enumerate("xyz"):
        truth_cols[f"gyro_gm_{axis}"] = gm_gyro[k_cover, j]
    for j, axis in enumerate("xyz"):
        truth_cols[f"accel_gm_{axis}"] = gm_accel[k_cover, j]
    truth = make_table(t_truth, truth_cols, T0_NS)

    # ---- wheel speed of the reference point (it moves along the vehicle's x axis: the profile's speed)
    odo_table, odo_truth = None, None
    if odometer:
        if preset.odometer is None:
            raise Bins500Error(f"sensor preset {preset.name!r} has no odometer section")
        rate = float(preset.odometer["rate_hz"])
        t_odo = np.arange(0, int(np.floor(prof.duration_s * rate + 1e-9)) + 1, dtype=np.float64) / rate
        _, _, speed_true = prof.accel.evaluate(t_odo)
        speed_meas, odo_truth = _sensors.odometer_output(speed_true, preset, rngs["odometer"])
        odo_table = make_table(t_odo, {"speed_mps": speed_meas,
                                       "sd_mps": np.full(len(t_odo), max(preset.odometer["sd_mps"], 1e-3))}, T0_NS)

    # ---- temperature table at 1 Hz
    t_temp = np.arange(0, int(np.floor(prof.duration_s + 1e-9)) + 1, dtype=np.float64)
    temp_table = make_table(t_temp, {"temp_c": temperature.temp_c(t_temp)}, T0_NS)

    # ---- metadata
    align = prof.align_s
    ev0 = traj.evaluate(np.array([align]))
    true_errors = {
        "calibration": calibration_to_dict(true_total),
        "residual": calibration_to_dict(residual),
        "noise": _sensors.noise_record(preset, None if ideal else unit),
        "faults": faults,
        "gnss_outliers": outliers,
        "gnss_outages": [{"start_s": s, "end_s": e} for s, e in outages],
        "gnss_noise": {"sd_horizontal_m": preset.gnss["sd_horizontal_m"] if not ideal else 0.0,
                       "sd_vertical_m": preset.gnss["sd_vertical_m"] if not ideal else 0.0,
                       "sd_vel_mps": preset.gnss["sd_vel_mps"] if not ideal else 0.0,
                       "outlier_fraction": preset.gnss["outlier_fraction"],
                       "reported_sd": "nominal preset sigmas, also for outliers and in ideal drives"},
        "temperature": temperature.to_dict(),
        "manoeuvres": prof.manoeuvres,
        "gm_history": _gm_history(prof.duration_s, imu_rate, n_imu, gm_gyro, gm_accel),
        "ideal": bool(ideal),
    }
    if odo_truth is not None:
        true_errors["odometer"] = odo_truth
    source = {
        "kind": "simulated", "generator": "bins500_graph.sim", "generator_version": GENERATOR_VERSION,
        "software": f"bins500-graph {__version__}", "profile": profile, "seed": int(seed), "ideal": bool(ideal),
        "unit_seed": int(seed if unit_seed is None else unit_seed),
        "sensor_preset": preset.name, "duration_s": prof.duration_s, "align_s": align,
        "imu_rate_hz": imu_rate, "gnss_rate_hz": gnss_rate, "truth_rate_hz": truth_rate,
        "origin_lla_deg": list(origin), "heading0_deg": prof.heading0 * RAD_TO_DEG,
        "boresight_rpy_deg": list(preset.boresight_rpy * RAD_TO_DEG),
    }
    meta = RecordingMeta(
        source=source,
        sensor=SensorMeta(model=model, serial=factory.unit_serial, imu_rate_hz=imu_rate, output="increments",
                          gnss_receiver=preset.gnss_receiver, preset=preset.name),
        installation=InstallationMeta(R_vb=R_vb, lever_imu_to_ant_b=lever_b, vehicle=vehicle,
                                      lever_imu_to_vehicle_ref_b=None if vehicle != "land" else ref_b.copy()),
        factory_calibration=calibration_to_dict(factory),
        true_sensor_errors=true_errors,
        # the alignment point is the IMU origin's (the reference point starts at the origin)
        alignment={"coarse_s": _profiles.coarse_alignment_s(align), "fine_s": align,
                   "lat_deg": float(ev0["lat"][0] * RAD_TO_DEG), "lon_deg": float(ev0["lon"][0] * RAD_TO_DEG),
                   "h_m": float(ev0["h"][0]), "heading_deg": float(ev0["heading"][0] * RAD_TO_DEG)},
        gnss_rate_hz=gnss_rate, t0_ns=T0_NS, time_system="gps", height_reference="ellipsoid")
    log.info("simulated %s (%.0f s, %d IMU samples, %d fixes) in %.1f s", profile, prof.duration_s, n_imu,
             len(t_fix), time.perf_counter() - started)
    return Recording(imu=imu, gnss=gnss, meta=meta, truth=truth, temperature=temp_table, odometer=odo_table)


def _gm_history(duration_s: float, imu_rate: float, n_imu: int, gm_gyro: np.ndarray,
                gm_accel: np.ndarray) -> dict:
    """The Gauss-Markov biases at 1 Hz in human units (JSON lists) for the metadata."""
    t = np.arange(0, int(np.floor(duration_s + 1e-9)) + 1, dtype=np.float64)
    k = np.clip(np.ceil(t * imu_rate - 1e-6).astype(np.int64), 0, n_imu)
    return {"t_s": t.tolist(), "gyro_dph": (gm_gyro[k] * RPS_TO_DPH).tolist(),
            "accel_mg": (gm_accel[k] * MPS2_TO_MG).tolist(),
            "note": "Gauss-Markov bias of the IMU sample covering t_s (row 0: the start state)"}


#: the demo's two drives of one unit (``unit_seed`` 0: the same true calibration): the demo drive (the
#: route ``bins500 demo`` navigates) and a calibration drive before it (a figure-8 at 10 Hz GNSS, the
#: manoeuvre a unit is calibrated on)
DEMO_DRIVES = {"demo": {"file": "demo.mcap", "profile": "demo", "seed": 0},
               "calibration": {"file": "demo-calibration.mcap", "profile": "figure8", "seed": 7,
                               "duration_s": 1200.0, "gnss_rate_hz": 10.0}}
DEMO_UNIT_SEED = 0


def demo_recording_path(drive: str = "demo") -> Path:
    """Where a cached demo drive lives: ``data/demo.mcap`` (``drive="calibration"``:
    ``data/demo-calibration.mcap``) in a source checkout (git-ignored), else ``~/.cache/bins500-graph/``;
    the folder is created when needed."""
    repo_data = Path(__file__).resolve().parents[2] / "data"
    folder = repo_data if repo_data.is_dir() else Path.home() / ".cache" / "bins500-graph"
    folder.mkdir(parents=True, exist_ok=True)
    return folder / DEMO_DRIVES[drive]["file"]


def _find_key(tree, key):
    if isinstance(tree, dict):
        if key in tree:
            return tree[key]
        for value in tree.values():
            found = _find_key(value, key)
            if found is not None:
                return found
    return None


def _cached_version(path: Path) -> str | None:
    """The generator version recorded in an existing demo file, None when unreadable."""

    try:
        return _find_key(read_info(path), "generator_version")
    except Exception as exc:  # noqa: BLE001 - any unreadable cache is regenerated
        log.warning("cached demo recording %s is unreadable (%s); regenerating", path, exc)
        return None


def _is_current(path: Path) -> bool:
    return path.exists() and _cached_version(path) == GENERATOR_VERSION


def ensure_demo_recordings(drives: tuple[str, ...] = ("calibration", "demo")) -> tuple[Path, ...]:
    """:func:`ensure_demo_recording` of each of ``drives``; returns their paths in that order.

    The drives to simulate (a fresh clone: both, about 20 s each at 1 kHz on one core) run in parallel, one
    process per drive up to the machine's cores, where the platform forks; else one after the other.  Each
    process writes its own file atomically, as :func:`ensure_demo_recording` does.
    """

    missing = [d for d in drives if d in DEMO_DRIVES and not _is_current(demo_recording_path(d))]
    workers = min(len(missing), os.cpu_count() or 1)
    if workers > 1 and "fork" in multiprocessing.get_all_start_methods():
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) as pool:
            list(pool.map(ensure_demo_recording, missing))
    return tuple(ensure_demo_recording(d) for d in drives)


def ensure_demo_recording(drive: str = "demo") -> Path:
    """Simulate a demo drive and write it unless a current copy exists; return its path.

    ``drive``: ``"demo"`` (the demo route, seed 0, 1800 s) or ``"calibration"`` (the same unit,
    ``unit_seed`` 0: a 1200 s figure-8 with 10 Hz GNSS, seed 7, the drive ``bins500 demo`` calibrates on);
    both at 1 kHz (:data:`DEMO_DRIVES`).
    """

    if drive not in DEMO_DRIVES:
        raise Bins500Error(f"unknown demo drive {drive!r} (available: {', '.join(DEMO_DRIVES)})")
    path = demo_recording_path(drive)
    if _is_current(path):
        return path
    log.info("simulating the %s drive of the demo unit into %s", drive, path)
    spec = {k: v for k, v in DEMO_DRIVES[drive].items() if k != "file"}
    rec = simulate(spec.pop("profile"), unit_seed=DEMO_UNIT_SEED, **spec)
    write_recording(path, rec, overwrite=True)
    return path
