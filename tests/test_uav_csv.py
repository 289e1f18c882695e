"""Issue 19's UAV case end to end: an autopilot-style CSV export (IMU at 50 Hz as rates and specific force, the
GNSS held and repeated at the IMU rate, empty rows while there is no fix, no sigma columns) goes through
``bins500 import csv`` and ``bins500 evaluate`` (forward and smoother) to a finite, flagged solution.

The flight is the simulator's MEMS unit on a figure-eight with 5 Hz fixes (truth is not in the CSV: the
metrics are against the recording's GNSS); 150 s instead of the reported 489 s flight keeps the test short.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from bins500_graph.cli.app import app

IMU_RATE_HZ, GNSS_RATE_HZ = 50.0, 5.0
DURATION_S, ALIGN_S = 150.0, 30.0
NO_FIX_S = (80.0, 90.0)  # a 10 s loss of fix in flight: empty GNSS rows


def _write_uav_csv(rec, folder: Path) -> tuple[Path, int, int]:
    """The recording as an autopilot CSV export; returns (mapping path, GNSS epochs, empty rows)."""
    imu = rec.imu
    t = imu.index.to_numpy(float)
    dt = imu["dt"].to_numpy(float)
    w = imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy() / dt[:, None]
    f = imu[["dv_x", "dv_y", "dv_z"]].to_numpy() / dt[:, None]
    np.savetxt(folder / "imu.csv", np.c_[t, w, f], delimiter=",", header="t,gx,gy,gz,ax,ay,az", comments="",
               fmt="%.10g")
    g = rec.gnss
    held = np.searchsorted(g.index.to_numpy(float), t + 1e-9, side="right") - 1  # the last fix at each row
    no_fix = (held < 0) | ((t > NO_FIX_S[0]) & (t < NO_FIX_S[1]))
    lat, lon = np.degrees(g["lat"].to_numpy()), np.degrees(g["lon"].to_numpy())
    cols = [g[c].to_numpy() for c in ("h", "vel_n", "vel_e", "vel_d")]
    lines = ["t,lat,lon,alt,vn,ve,vd,fix"]
    for k, tk in enumerate(t):
        i = held[k]
        lines.append(f"{tk:.4f},,,,,,," if no_fix[k] else
                     f"{tk:.4f},{lat[i]:.9f},{lon[i]:.9f},{cols[0][i]:.3f},{cols[1][i]:.3f},{cols[2][i]:.3f},"
                     f"{cols[3][i]:.3f},3")
    (folder / "gnss.csv").write_text("\n".join(lines) + "\n")
    mapping = {"schema_version": 1,
               "imu": {"file": "imu.csv", "time": {"column": "t", "unit": "s", "epoch": "relative"},
                       "gyro": {"columns": ["gx", "gy", "gz"], "unit": "rad/s"},
                       "accel": {"columns": ["ax", "ay", "az"], "unit": "m/s^2"}},
               "gnss": {"file": "gnss.csv", "time": {"column": "t", "unit": "s", "epoch": "relative"},
                        "lat": {"column": "lat", "unit": "deg"}, "lon": {"column": "lon", "unit": "deg"},
                        "height": {"column": "alt", "unit": "m", "reference": "ellipsoid"},
                        "velocity": {"columns": ["vn", "ve", "vd"], "unit": "m/s", "frame": "ned"},
                        "fix": {"column": "fix", "codes": {0: "none", 3: "single"}}}}
    path = folder / "map.yaml"
    path.write_text(yaml.safe_dump(mapping, sort_keys=False))
    epochs = len(np.unique(held[~no_fix]))
    return path, epochs, int(no_fix.sum())


@pytest.fixture(scope="module")
def uav(tmp_path_factory, drive_factory):
    rec = drive_factory("figure8", duration_s=DURATION_S, align_s=ALIGN_S, imu_rate_hz=IMU_RATE_HZ,
                        gnss_rate_hz=GNSS_RATE_HZ, sensor="mems", seed=3)
    folder = tmp_path_factory.mktemp("uav")
    mapping, epochs, empty = _write_uav_csv(rec, folder)
    return folder, mapping, epochs, empty


def test_uav_csv_imports_and_evaluates_to_a_finite_flagged_solution(uav, valid_summary):
    from bins500_graph.io.mcap import read_recording

    folder, mapping, epochs, empty = uav
    out = folder / "uav.mcap"
    result = CliRunner().invoke(app, ["import", "csv", "--mapping", str(mapping), "-o", str(out)])
    assert result.exit_code == 0, result.output
    rec = read_recording(out)
    assert len(rec.gnss) == epochs  # the held rows reduced to the fix epochs (the 10 s loss leaves none)
    assert rec.meta.gnss_rate_hz == pytest.approx(GNSS_RATE_HZ, rel=0.01)
    repairs = {r["kind"]: r for r in rec.meta.source["repairs"]}
    assert repairs["gnss_no_fix_dropped"]["count"] == empty
    assert {"gnss_sample_and_hold_reduced", "gnss_sigma_default"} <= set(repairs)
    assert np.isfinite(rec.gnss[["sd_n", "sd_e", "sd_d"]].to_numpy()).all()

    run = folder / "run"
    result = CliRunner().invoke(app, ["evaluate", str(out), "--outage", "20", "--period", "60", "--out", str(run)])
    assert result.exit_code == 0, result.output
    s = valid_summary(run)
    assert s["reference"] == "gnss"  # the CSV carries no truth
    for block in ("forward", "smoothed"):
        assert np.isfinite(s[block]["pos_rms_h_m"]) and np.isfinite(s[block]["outage"]["20"]), (block, s[block])
    # measured (2026-12-18): GNSS-aided horizontal RMS forward 1.81 m, smoothed 1.85 m against the fixes
    # themselves (2.5 m-sigma single fixes: the RMS is mostly theirs); 20 s outages 21.5 m and 21.1 m (a MEMS
    # unit aligned for 30 s: heading and gyro bias dominate; the smoother cannot beat GNSS noise here)
    assert s["forward"]["pos_rms_h_m"] < 4.0 and s["smoothed"]["pos_rms_h_m"] < 4.0, (s["forward"], s["smoothed"])
    assert s["forward"]["outage"]["20"] < 60.0 and s["smoothed"]["outage"]["20"] < 60.0
    assert s["solver"]["ok"] is True
    kinds = s["flags"]["forward"]["by_kind"]
    assert {"gnss_no_fix_dropped", "gnss_sample_and_hold_reduced", "gnss_sigma_default"} <= set(kinds)
