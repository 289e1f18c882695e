"""Issue 16, items 4-5, acceptance at reduced size: a 1.4 m/s MEMS walk aligns in motion without alignment
configuration (heading within 3 sigma over 10 seeds), and every case of the issue's failure table gives a
finite, flagged solution or a one-line error with a non-zero exit code, on synthetic recordings that
reproduce them: a GNSS file without sigma columns (CSV import, CLI), a speed that never exceeds 2 m/s, a
course never good enough (error), the default configuration on a low-cost MEMS unit with 4 Hz RTK (the
real rtklib drive's divergence-then-reject-all).  The singular smoother is in ``tests/test_never_nan.py``.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
import yaml

from bins500_graph.evaluation.metrics import navigation_errors
from bins500_graph.filter.forward import run_forward
from bins500_graph.sim.simulate import simulate

#: what the filter is told about the simulator's MEMS preset (data/sensors/mems.yaml): round datasheet-like
#: figures, not the preset's values (ARW 0.15 deg/rth, VRW 0.06 m/s/rth, bias 2-10 deg/h and 0.5-2 mg,
#: scale and misalignment 300-1000 ppm / 100-400 arcsec, Gauss-Markov 1 deg/h and 0.05 mg over 300 s)
MEMS_DATASHEET = {"filter": {
    "noise": {"gyro_arw_deg_rth": 0.2, "accel_vrw_mps_rth": 0.08},
    "drift_model": {"gyro_bias_diffusion_dph_per_rth": 2.0, "accel_bias_diffusion_mg_per_rth": 0.1},
    "prior": {"gyro_bias_sd_dph": 10.0, "accel_bias_sd_mg": 2.0, "gyro_scale_sd_ppm": 1000.0,
              "accel_scale_sd_ppm": 1000.0, "gyro_misalign_sd_arcsec": 400.0, "accel_misalign_sd_arcsec": 400.0}}}
WALK_S = 90.0  # reduced: the alignment at ~8 s, then 80 s of walking with turns
WALK_SEEDS = range(10)


def _bins500(*args):
    return subprocess.run([sys.executable, "-m", "bins500_graph.cli.app", *args], capture_output=True, text=True,
                          timeout=900)


def _one_line_error(proc):
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert "Traceback" not in proc.stderr and len(lines) == 1, proc.stderr
    return lines[0]


# ------------------------------------------------------------------------------------------------ walk


@pytest.mark.parametrize("seed", WALK_SEEDS)
def test_mems_walk_aligns_in_motion_heading_within_three_sigma(seed):
    """Before: refused ("the GNSS speed never exceeds 5.0 m/s").  Now the minimum speed follows from the
    receiver's velocity sigma (0.05 m/s: course to 3 deg from 0.95 m/s) and the heading sigma from the
    vehicle (pedestrian: 30 deg, narrowed by the GNSS updates).  Measured over the 10 seeds (90 s): largest
    |heading error| / sigma after the alignment 2.54, heading sigma at the end 0.59-1.80 deg, |error| at the
    end at most 0.63 deg."""
    rec = simulate("walk", duration_s=WALK_S, imu_rate_hz=100.0, gnss_rate_hz=1.0, seed=seed, sensor="mems")
    speed = np.hypot(rec.truth["vel_n"], rec.truth["vel_e"])
    assert speed.max() < 2.0  # the failure table's "speed that never exceeds 2 m/s"
    res = run_forward(rec, MEMS_DATASHEET)
    al = res.info["alignment"]
    assert al["kind"] == "in_motion" and al["vehicle"] == "pedestrian"
    assert al["min_speed_mps"] < 1.0 < al["speed_mps"]
    err = navigation_errors(res.trajectory, rec.truth)
    after = err.index[err.index > res.t_nav_start_s]
    h = np.abs(err.loc[after, "heading"].to_numpy())
    sd = res.trajectory.loc[after, "sd_att_d"].to_numpy()
    assert np.all(np.isfinite(h)) and np.all(h <= 3.0 * sd)
    assert np.degrees(sd[-1]) < 2.5  # the walk's turns and speed changes make the heading observable
    assert np.degrees(h[-1]) < 3.0 * np.degrees(sd[-1])
    assert not res.info.get("reinit")


def test_walk_with_the_default_configuration_aligns_and_stays_finite():
    """The same walk with no configuration at all (the filter told the FOG defaults: a unit 40x better
    than this one): it aligns in motion, says that the standstill contradicts the sensor prior, and gives a
    finite trajectory whose position stays on the GNSS."""
    rec = simulate("walk", duration_s=WALK_S, imu_rate_hz=100.0, gnss_rate_hz=1.0, seed=1, sensor="mems")
    res = run_forward(rec, None)
    assert res.info["alignment"]["kind"] == "in_motion"
    nav = res.trajectory[["lat", "lon", "h", "vel_n", "vel_e", "vel_d", "roll", "pitch", "heading"]]
    assert np.all(np.isfinite(nav.to_numpy()))
    assert "prior_inconsistent" in set(res.flags["kind"])
    err = navigation_errors(res.trajectory, rec.truth)
    assert err.loc[err.index > res.t_nav_start_s, "pos_h"].max() < 3.0  # measured 0.5 m


def test_course_never_good_enough_is_a_one_line_error(tmp_path):
    """A receiver whose velocity sigma (1 m/s) would need 19 m/s for a 3 deg course, on a walk without a
    standstill: exit code 2 and one line naming the speed reached and the speed needed."""
    from bins500_graph.io.mcap import write_recording

    rec = simulate("walk", duration_s=60.0, align_s=1.0, imu_rate_hz=100.0, gnss_rate_hz=1.0, seed=2, sensor="mems")
    g = rec.gnss.copy()
    for c in ("sd_vel_n", "sd_vel_e", "sd_vel_d"):
        g[c] = 1.0
    path = tmp_path / "walk.mcap"
    write_recording(path, dataclasses.replace(rec, gnss=g))
    line = _one_line_error(_bins500("forward", str(path), "--out", str(tmp_path / "run")))
    assert "in-motion alignment" in line and "needs 19.1" in line
    assert not (tmp_path / "run" / "forward_trajectory.parquet").exists()


# ------------------------------------------------------------------------------------------------ CSV


def test_csv_import_without_sigma_columns_gives_a_finite_flagged_forward_run(tmp_path, valid_summary):
    """The failure table's phone-grade car drive: a GNSS CSV with no sigma columns.  Before: the forward
    trajectory NaN from the first update, summary.json all null, exit code 0.  Now the importer fills the
    documented defaults by fix type (a repair with a warning), the forward run is finite and its summary
    numbers are real ones."""
    rec = simulate("figure8", duration_s=180.0, align_s=10.0, imu_rate_hz=100.0, gnss_rate_hz=1.0, seed=4,
                   sensor="mems")
    imu = rec.imu
    t = imu.index.to_numpy(float)
    inc = imu[["dtheta_x", "dtheta_y", "dtheta_z", "dv_x", "dv_y", "dv_z"]].to_numpy()
    np.savetxt(tmp_path / "imu.csv", np.column_stack([t, inc]), delimiter=",", header="t,gx,gy,gz,ax,ay,az",
               comments="", fmt="%.9g")
    g = rec.gnss
    cols = np.column_stack([g.index.to_numpy(float), np.degrees(g["lat"]), np.degrees(g["lon"]), g["h"],
                            g["vel_n"], g["vel_e"], g["vel_d"]])
    np.savetxt(tmp_path / "gnss.csv", cols, delimiter=",", header="t,lat,lon,h,vn,ve,vd", comments="",
               fmt="%.12g")
    mapping = {"schema_version": 1, "sensor": {"model": "phone-grade IMU"},
               "imu": {"file": "imu.csv", "time": {"column": "t", "unit": "s", "epoch": "relative"},
                       "gyro": {"columns": ["gx", "gy", "gz"], "unit": "rad"},
                       "accel": {"columns": ["ax", "ay", "az"], "unit": "m/s"}},
               "gnss": {"file": "gnss.csv", "time": {"column": "t", "unit": "s", "epoch": "relative"},
                        "lat": {"column": "lat", "unit": "deg"}, "lon": {"column": "lon", "unit": "deg"},
                        "height": {"column": "h", "unit": "m", "reference": "ellipsoid"},
                        "velocity": {"columns": ["vn", "ve", "vd"], "unit": "m/s", "frame": "ned"}}}
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(mapping))
    out = tmp_path / "phone.mcap"
    proc = _bins500("import", "csv", "--mapping", str(tmp_path / "map.yaml"), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "sigma" in proc.stderr  # the repair's warning
    proc = _bins500("forward", str(out), "--out", str(tmp_path / "run"))
    assert proc.returncode == 0, proc.stderr
    summary = valid_summary(tmp_path / "run")
    fwd = summary["forward"]
    assert fwd["pos_rms_h_m"] is not None and np.isfinite(fwd["pos_rms_h_m"])
    # against the GNSS (no truth in a CSV import); the lever arm (1.3 m) is not in the mapping
    assert fwd["pos_rms_h_m"] < 5.0
    import pandas as pd

    traj = pd.read_parquet(tmp_path / "run" / "forward_trajectory.parquet")
    nav = traj.loc[traj.index >= 20.0, ["lat", "lon", "h", "heading"]].to_numpy()  # aligned by 11 s
    assert np.all(np.isfinite(nav))


# ------------------------------------------------------------------------------------------------ divergence


def _consumer_mems_preset(tmp_path):
    """The simulator's MEMS preset made a consumer unit like the real rtklib drive's (gyro bias 0.1-0.19
    deg/s, ARW 0.23 deg/rth, accelerometer bias 5-15 mg and scale 0.3-1.3 %) with 1-2 cm RTK fixes."""
    d = yaml.safe_load(_preset_path("mems").read_text())
    d["name"] = "consumer-mems"
    # preset schema 2: one 1-sigma figure per key, each unit drawn around it (the centres of the ranges above)
    d["gyro"].update({"residual_bias_dph": 540.0, "residual_scale_ppm": 8000.0,
                      "gm_sigma_dph": 20.0, "arw_deg_rth": 0.23})
    d["accel"].update({"residual_bias_mg": 10.0, "residual_scale_ppm": 8000.0,
                       "vrw_mps_rth": 0.042})
    d["gnss"].update({"sd_horizontal_m": 0.01, "sd_vertical_m": 0.02, "fix": "rtk_fixed", "outlier_fraction": 0.0})
    path = tmp_path / "consumer-mems.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


def _preset_path(name):
    from importlib.resources import files

    return files("bins500_graph") / "data" / "sensors" / f"{name}.yaml"


def _late_rejected_fraction(res, t_from):
    inn = res.innovations
    g = inn[(inn["kind"] == "gnss_pos") & (inn["t_s"] > t_from)]
    return float(np.mean(g["status"] == "rejected"))


def test_default_configuration_on_a_low_cost_unit_is_never_locked_out(tmp_path):
    """The real rtklib drive's pattern: the package defaults (FOG noise, 50x below the unit's) on a
    low-cost MEMS unit with 4 Hz RTK, 2 s of standstill.  With the divergence protection off
    (reinit_after_rejections out of reach) the filter's optimistic covariance rejects most fixes (measured:
    85 % of the second half, 180 s drive); with it (the default) each lock-out is re-initialised from GNSS and
    flagged filter/reinit, the rejections fall (measured 2 %) and the position stays on the fixes."""
    rec = simulate("figure8", duration_s=180.0, align_s=2.0, imu_rate_hz=100.0, gnss_rate_hz=4.0, seed=3,
                   sensor=str(_consumer_mems_preset(tmp_path)))
    off = run_forward(rec, {"filter": {"robust": {"reinit_after_rejections": 10 ** 9}}})
    assert _late_rejected_fraction(off, 90.0) > 0.5  # the lock-out reproduces
    res = run_forward(rec, None)
    assert res.info["reinit"] and all(e["kind"] == "reinit" for e in res.info["reinit"])
    reinit = res.flags[(res.flags["source"] == "filter") & (res.flags["kind"] == "reinit")]
    assert len(reinit) == len(res.info["reinit"]) and set(reinit["severity"]) == {"degraded"}
    assert _late_rejected_fraction(res, 90.0) < 0.1
    err = navigation_errors(res.trajectory, rec.truth)
    late = err.index > res.t_nav_start_s + 30.0
    assert np.all(np.isfinite(err.loc[late, "pos_h"]))
    assert err.loc[late, "pos_h"].max() < 1.0  # measured 0.24 m (300 s drive); locked out: 4.7 m
    # a re-initialisation widens the sensor sigmas, not the land-vehicle blocks: the mounting stays within its
    # prior (1 deg; widened like a sensor by 10^k it reached 1e9 x the prior and the rtklib drive diverged)
    sd_mount = res.sensor_errors[["sd_mount_pitch", "sd_mount_yaw"]].to_numpy(float)
    assert np.all(np.isfinite(sd_mount)) and np.all(sd_mount <= np.radians(1.0) * (1 + 1e-9)), sd_mount.max()
    assert np.all(sd_mount[-1] > 1e-5), sd_mount[-1]
