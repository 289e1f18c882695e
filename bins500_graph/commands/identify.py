"""``bins500 identify``: noise terms and drift models of the sensors from the drive's standstills.

Writes into ``RUN/``: ``identify.json`` (every number with its confidence interval, human units in
the keys), ``summary.json`` (DESIGN.md keys, ``identify`` block), ``allan_gyro.parquet`` and
``allan_accel.parquet`` (Allan curves, intervals and fitted models; index ``tau_s``), ``offsets.parquet``
(10 s zero-offset history), ``allan.png`` (when matplotlib is available) and, with ``-o``, a
filter-configuration file (``filter`` and ``smoother`` sections plus ``provenance``) that
``bins500 forward --config`` and sweeps read.  When ``RUN/bias_history.parquet`` exists (a bias
history in the smoother's layout, :data:`bins500_graph.smoother.result.BIAS_COLUMNS`), its drift models
are fitted too and reported under ``bias_history``.
"""

from __future__ import annotations

import logging
from pathlib import Path

log = logging.getLogger(__name__)

BIAS_HISTORY_FILE = "bias_history.parquet"


def _save_parquet(df, path: Path) -> None:
    from bins500_graph.run import atomic_path

    with atomic_path(path) as tmp:
        df.to_parquet(tmp)


def run(recording: Path, out: Path, output: Path | None = None) -> dict:
    """Identify, write the run folder (and the configuration file); returns the summary dict."""
    import pandas as pd

    from bins500_graph import identify as idf
    from bins500_graph.calibration_file import calibration_from_dict
    from bins500_graph.config import config_hash, dump_config, validate_config
    from bins500_graph.io.mcap_format import read_recording
    from bins500_graph.prefilter import prefilter
    from bins500_graph.run import Timer, file_sha256, recording_summary, run_provenance, write_json, write_summary

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timer = Timer()
    with timer("read"):
        rec = read_recording(recording)
    with timer("prefilter"):
        cal = calibration_from_dict(rec.meta.factory_calibration) if rec.meta.factory_calibration else None
        clean = prefilter(rec.imu, cal, None, rec.temperature)
    with timer("identify"):
        result = idf.identify(rec, clean.imu)
    report = dict(result.report)
    history_path = out / BIAS_HISTORY_FILE
    if history_path.is_file():
        history = pd.read_parquet(history_path)
        fits = idf.fit_drift_models(history)
        report["bias_history"] = {
            "file": str(history_path),
            "fits": {c: idf._gm_human(f, idf._HUMAN["gyro" if c.startswith("gyro") else "accel"])
                     for c, f in fits.items()}}
    sha = file_sha256(recording)
    provenance = {"kind": "identified", "command": "bins500 identify", "recording": str(recording),
                  "recording_sha256": sha, "segments": report["segments"], "level": report["level"],
                  "method": "overlapping Allan deviation (allantools) + Gauss-Markov REML on 10 s zero offsets; "
                            "docs/identification.md", **run_provenance()}
    cfg = idf.model_config(report, provenance)
    validate_config(cfg, f"identified configuration of {recording}")  # raises on a schema mismatch
    report["configuration"] = {k: v for k, v in cfg.items() if k != "provenance"}
    write_json(out / "identify.json", report)
    for sensor, df in result.allan.items():
        _save_parquet(df, out / f"allan_{sensor}.parquet")
    _save_parquet(result.offsets, out / "offsets.parquet")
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

    summary = {
        "command": "identify",
        "recording": recording_summary(recording, rec),
        "timing_s": timer.summary(stages=("read", "prefilter", "identify")),
        "forward": None, "smoothed": None, "calibration": None, "consistency": None,
        "identify": {
            "segments": len(result.segments),
            "standstill_s": float((result.segments.end_s - result.segments.start_s).sum()),
            "axes": {f"{s}_{a}": short(s, a) for s in ("gyro", "accel") for a in idf.AXES},
            "configuration": str(output) if output is not None else None,
            "configuration_hash": config_hash(cfg),
        },
    }
    write_summary(out, summary)
    return summary


def _plot(allan, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bins500_graph.identify import plot_allan
    from bins500_graph.run import atomic_path

    fig, (ax_g, ax_a) = plt.subplots(1, 2, figsize=(12, 4.5))
    plot_allan(ax_g, ax_a, allan)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
