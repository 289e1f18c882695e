"""``bins500 identify``: noise terms and drift models of the sensors from the drive's standstills.

Writes into ``RUN/``: ``identify.json`` (every number with its confidence interval, human units in
the keys), ``summary.json`` (DESIGN.md keys, ``identify`` block), ``allan_gyro.parquet`` and
``allan_accel.parquet`` (Allan curves, intervals and fitted models; index ``tau_s``), ``offsets.parquet``
(10 s zero-offset history), ``allan.png`` (when matplotlib is available) and, with ``-o``, a
filter-configuration file (``filter`` and ``smoother`` sections plus ``provenance``) that
``bins500 forward --config`` and sweeps read.

Bias history (the smoother's layout, :data:`bins500_graph.smoother.result.BIAS_COLUMNS` with the sigmas
:data:`~bins500_graph.smoother.result.BIAS_SD_COLUMNS`): ``--bias-history PATH``, else
``--calibrate-run DIR`` (its ``smoothed_bias.parquet``, written by ``bins500 calibrate``); only when named
(a file left in ``RUN/`` never changes the output silently).  Its drift models are fitted
by :func:`bins500_graph.identify.gauss_markov.fit_drift_models` (the sigmas as measurement noise), reported under
``bias_history`` and, for the axes it holds, used for the configuration's drift model instead of the
zero-offset fits (a drive-long history constrains the correlation time far better than a standstill).

Drift density from the whole drive (:mod:`bins500_graph.identify.innovation`): for a triad whose drift
neither the standstills nor a bias history bound, and when the recording has GNSS, the forward filter runs
over the drive once per candidate random-walk density (the identified noise, the recording's factory
calibration, its own alignment, never the truth) and the density that maximises the likelihood of its GNSS
innovations is written where its profile-likelihood interval is closed (``innovations=False``:
``--no-innovations`` skips the scan).  Gyro first, then the accelerometers with the gyro's result.
"""

from __future__ import annotations

import logging
from pathlib import Path

from bins500_graph.base.errors import Bins500Error
from bins500_graph.io import run_folder
from bins500_graph import identify as idf
from bins500_graph.base.files import atomic_path, file_sha256, write_json
from bins500_graph.config import config_hash, dump_config, validate_config
from bins500_graph.identify.emit import plot_allan
from bins500_graph.io.mcap import read_recording
from bins500_graph.prefilter.stage import clean_imu
from bins500_graph.config import load_config
from bins500_graph.filter.forward import run_forward
from bins500_graph.identify.innovation import innovation_loglik, scan_density

log = logging.getLogger(__name__)


def find_bias_history(out: Path, bias_history: Path | None = None, calibrate_run: Path | None = None) -> Path | None:
    """The bias-history file to fit: the explicit path, else the calibrate run's; None when neither is named.

    A calibrate run whose ``summary.json`` says it smoothed with ``smoother.bias_model: near_constant``
    (the default for calibration) gets a warning: that history mostly reflects the smoother's prior.

    Raises
    ------
    Bins500Error  an explicitly named file (or run folder without ``smoothed_bias.parquet``) is missing.
    """
    if bias_history is not None:
        path = Path(bias_history)
        if not path.is_file():
            raise Bins500Error("bias history not found", path)
        return path
    if calibrate_run is not None:
        path = run_folder.table_path(calibrate_run, "smoothed", "bias")  # written by bins500 calibrate
        if not path.is_file():
            raise Bins500Error(f"no {path.name} in this calibrate run folder", calibrate_run)
        model = _run_bias_model(Path(calibrate_run))
        if model == "near_constant":
            log.warning("%s: smoothed with smoother.bias_model near_constant: the bias history mostly shows that "
                        "prior; rerun calibrate with gauss_markov or random_walk to identify a drift model", path)
        return path
    return None


def _run_bias_model(run_dir: Path) -> str | None:
    """``smoother.bias_model`` from a run folder's ``summary.json`` (None when absent or unreadable)."""
    try:
        return run_folder.read_summary(run_dir)["config"]["smoother"]["bias_model"]
    except (Bins500Error, KeyError, TypeError):
        return None


def read_bias_history(path: Path):
    """Read a bias history (parquet, index or column ``t_s``, increasing) and check its columns.

    Raises
    ------
    Bins500Error  unreadable file, no ``t_s``, no ``gyro_bias_*``/``accel_bias_*`` column, times not
    increasing; one line naming the file.
    """
    import numpy as np
    import pandas as pd

    try:
        df = pd.read_parquet(path)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a bad file
        raise Bins500Error(f"cannot read bias history: {type(exc).__name__}: {exc}", path) from None
    if df.index.name != "t_s":
        if "t_s" not in df.columns:
            raise Bins500Error("bias history: no t_s index or column", path)
        df = df.set_index("t_s")
    if not any(str(c).startswith(("gyro_bias_", "accel_bias_")) for c in df.columns):
        raise Bins500Error("bias history: no gyro_bias_* or accel_bias_* column", path)
    t = df.index.to_numpy(float)
    if len(t) < 5 or np.any(np.diff(t) <= 0):
        raise Bins500Error("bias history: need at least 5 rows with increasing t_s", path)
    return df


#: triad -> (drift_model key of the density, its drift key, the smoother's keys, unit)
_DENSITY_KEYS = {"gyro": ("gyro_bias_diffusion_dph_per_rth", "gyro_bias_drift_per_h", "gyro", "dph_per_rth"),
                 "accel": ("accel_bias_diffusion_mg_per_rth", "accel_bias_drift_per_h", "accel", "mg_per_rth")}


def innovation_drift(rec, clean, cfg: dict, triads) -> tuple[dict, dict]:
    """The drift density of each triad in ``triads`` from the forward filter's GNSS innovations.

    ``cfg``: the identified configuration (``filter``/``smoother`` sections and ``provenance``), changed in
    a copy where a scan is bounded.  Returns ``(cfg, scans)``, ``scans`` the per-triad
    :func:`~bins500_graph.identify.innovation.scan_density` results (densities in the key's unit).
    """
    import copy

    cfg = copy.deepcopy(cfg)
    user = rec.replace(truth=None)  # the path a real user gets: own alignment, no truth
    sections = {k: v for k, v in cfg.items() if k in ("filter", "smoother")}
    base = load_config(overrides=sections)
    scale = float(base["filter"]["drift_model"].get("drift_model_scale", 1.0))
    scans: dict = {}
    for triad in triads:
        key, drift_key, skey, unit = _DENSITY_KEYS[triad]
        start = float(base["filter"]["drift_model"][key]) * scale or float(load_config()["filter"]["drift_model"][key])

        def loglik(q, key=key, drift_key=drift_key):
            trial = copy.deepcopy(base)
            trial["filter"]["drift_model"].update({key: q / scale, drift_key: 0.0})
            res = run_forward(user, trial, imu=clean)
            out = innovation_loglik(res.innovations)
            log.info("identify: %s drift density %.4g %s: GNSS innovation log-likelihood %.3f (%d updates)",
                     triad, q, unit, out["loglik"], out["n"])
            return out["loglik"]

        scan = scan_density(loglik, start)
        scan["unit"] = unit
        scan["configured"] = start
        scans[triad] = scan
        msgs = cfg["provenance"]["drift_model_not_identified"]
        if scan["bounded"]:
            q = scan["value"]
            base["filter"]["drift_model"].update({key: q / scale, drift_key: 0.0})
            cfg["filter"]["drift_model"].update({key: q / scale, drift_key: 0.0})
            cfg.setdefault("smoother", {}).setdefault("bias", {}).update(
                {f"{skey}_drift_per_h": 0.0, f"{skey}_diffusion_{unit}": q})
            cfg["provenance"]["drift_model_not_identified"] = [m for m in msgs if not m.startswith(f"{triad} ")]
        else:
            msgs.append(f"{triad} drift density not bounded by the GNSS innovations either (the {100 * scan['level']:g} "
                        f"% likelihood interval {scan['ci']} {unit} is open); the configured coefficients are kept")
    return cfg, scans


def run(recording: Path, out: Path, output: Path | None = None, bias_history: Path | None = None,
        calibrate_run: Path | None = None, innovations: bool = True) -> dict:
    """Identify, write the run folder (and the configuration file); returns the summary dict."""

    out = Path(out)
    history_path = find_bias_history(out, bias_history, calibrate_run)  # a bad named file fails first
    history = read_bias_history(history_path) if history_path is not None else None
    out.mkdir(parents=True, exist_ok=True)
    timer = run_folder.StageTimer()
    with timer("read"):
        rec = read_recording(recording)
        rec_block = run_folder.recording_block(recording, rec)
    with timer("prefilter"):
        clean = clean_imu(rec)  # the recording's factory calibration, the default prefilter settings
    with timer("identify"):
        result = idf.identify(rec, clean)
    report = dict(result.report)
    drift_models = None
    if history is not None:
        with timer("bias_history"):
            fits = idf.fit_drift_models(history)
        human = {c: idf.drift_model_human(f, "gyro" if c.startswith("gyro") else "accel") for c, f in fits.items()}
        report["bias_history"] = {"file": str(history_path), "file_sha256": file_sha256(history_path),
                                  "rows": len(history), "span_s": float(history.index[-1] - history.index[0]),
                                  "sigma_columns": [c for c in history.columns if str(c).startswith("sd_")],
                                  "fits": human}
        drift_models = {c.replace("_bias_", "_"): h for c, h in human.items()}
    sha = rec_block["sha256"]
    provenance = {"kind": "identified", "command": "bins500 identify", "recording": str(recording),
                  "recording_sha256": sha, "segments": report["segments"], "level": report["level"],
                  "method": "overlapping Allan deviation (allantools) + Gauss-Markov REML on "
                            + ("the bias history" if drift_models else "10 s zero offsets") + "; docs/identification.md",
                  "drift_model_source": "zero_offsets" if not drift_models else
                  {"bias_history": report["bias_history"]["file"], "sha256": report["bias_history"]["file_sha256"],
                   "axes": sorted(drift_models)},
                  **run_folder.run_provenance()}
    cfg = idf.model_config(report, provenance, drift_models=drift_models)
    open_triads = [t for t, (key, *_rest) in _DENSITY_KEYS.items() if key not in cfg["filter"]["drift_model"]]
    if innovations and open_triads and rec.gnss is not None and len(rec.gnss):
        with timer("innovations"):
            cfg, scans = innovation_drift(rec, clean, cfg, open_triads)
        report["innovation_scan"] = scans
        cfg["provenance"]["drift_model_innovations"] = {
            t: {"density": sc["value"], "ci": sc["ci"], "bounded": sc["bounded"], "unit": sc["unit"],
                "points": len(sc["grid"])} for t, sc in scans.items()}
        cfg["provenance"]["method"] += ("; drift density by maximum likelihood of the forward filter's GNSS "
                                        "innovations where the standstills do not bound it")
    validate_config(cfg, f"identified configuration of {recording}")  # raises on a schema mismatch
    report["configuration"] = {k: v for k, v in cfg.items() if k != "provenance"}
    write_json(out / "identify.json", report)
    for sensor, df in result.allan.items():
        run_folder.write_table(out / f"allan_{sensor}.parquet", df)
    run_folder.write_table(out / "offsets.parquet", result.offsets)
    if output is not None:
        dump_config(cfg, output)
    try:
        _plot(result.allan, out / "allan.png")
    except ImportError:  # matplotlib is an optional extra
        log.info("matplotlib not available: no allan.png")

    def short(sensor, axis):
        e = report["axes"][f"{sensor}_{axis}"]
        u = "dph" if sensor == "gyro" else "mg"
        w = "arw_deg_rth" if sensor == "gyro" else "vrw_mps_rth"
        dm = e.get("drift_model") or {}
        return {w: e[w]["value"], f"{w}_ci": e[w]["ci"],
                f"bias_instability_{u}": (e.get(f"bias_instability_{u}") or {}).get("value"),
                f"gm_sigma_{u}": (dm.get(f"sigma_{u}") or {}).get("value"),
                "gm_tau_s": (dm.get("tau_s") or {}).get("value"), "structure": dm.get("structure")}

    summary = run_folder.build_summary("identify", recording=rec_block, timing=timer, identify={
        "segments": len(result.segments),
        "standstill_s": float((result.segments.end_s - result.segments.start_s).sum()),
        "axes": {f"{s}_{a}": short(s, a) for s in ("gyro", "accel") for a in idf.AXES},
        "configuration": str(output) if output is not None else None,
        "configuration_hash": config_hash(cfg),
        "bias_history": None if history_path is None else {
            "file": str(history_path),
            "axes": {c: {k: v for k, v in h.items() if k.startswith(("sigma_", "tau_s", "structure"))}
                     for c, h in report["bias_history"]["fits"].items()}},
        "innovation_scan": {t: {"density": sc["value"], "ci": sc["ci"], "bounded": sc["bounded"], "unit": sc["unit"]}
                            for t, sc in report.get("innovation_scan", {}).items()} or None,
    })
    run_folder.write_summary(out, summary)
    return summary


def _plot(allan, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    fig, (ax_g, ax_a) = plt.subplots(1, 2, figsize=(12, 4.5))
    plot_allan(ax_g, ax_a, allan)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
