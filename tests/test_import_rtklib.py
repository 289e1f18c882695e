"""RTKLIB importer: exact unit and time mapping on files written here, the real drive, bad input."""

from __future__ import annotations

import calendar
import datetime as dt
import hashlib
import struct
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bins500_graph.cli.app import app
from bins500_graph.base.errors import Bins500Error
from bins500_graph.io.importers.installation import GPS_EPOCH_UNIX_S, load_installation
from bins500_graph.io.importers.rtklib import import_rtklib, read_pos, read_time_tag
from bins500_graph.base.tables import FIX_DGNSS, FIX_RTK_FIXED, FIX_RTK_FLOAT, FIX_SINGLE
from bins500_graph.base.transform import rpy_to_R
from bins500_graph.base.units import DEG_TO_RAD, G0

REPO = Path(__file__).resolve().parent.parent
DRIVE_DIR = REPO.parent / "shared" / "data" / "rtklib-drive-0708"
DRIVE_INSTALLATION = REPO / "calib" / "installations" / "rtklib-drive-0708.yaml"
ATOL_TIME_S = 2e-3  # clock fit against 1 ms ticks
ATOL_EXACT = 1e-12

POS_HEADER = ("%  GPST            latitude(deg) longitude(deg) height(m) Q  ns  sdn(m) sde(m) sdu(m) "
              "sdne(m) sdeu(m) sdun(m) age(s) ratio vn(m/s) ve(m/s) vu(m/s) sdvn sdve sdvu sdvne sdveu sdvun")
START_TIME_T = calendar.timegm((2025, 7, 8, 19, 34, 21, 0, 0, 0))  # GPST calendar, seconds since 1970
START_SEC = 0.25


def _write_tag(path: Path, records: np.ndarray, header: bytes = b"TIMETAG RTKLIB demo5") -> None:
    head = header.ljust(60, b"\0") + struct.pack("<I", 123456) + struct.pack("<Id", START_TIME_T, START_SEC)
    path.write_bytes(head + np.asarray(records, dtype="<u4").tobytes())


def _imu_rows(n: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    tick = 500_000 + np.cumsum(rng.integers(9, 12, n))  # 100 Hz with 9-11 ms jitter
    acc_g = np.column_stack([rng.normal(0.1, 0.01, n), rng.normal(0.0, 0.01, n), rng.normal(1.0, 0.01, n)])
    gyro_dps = rng.normal(0.0, 1.0, (n, 3))
    return np.round(acc_g, 4), np.round(gyro_dps, 4), tick


def _write_drive(tmp_path: Path, n: int = 400, *, crlf_logged: bool = False, pc_rate: float = 1.0005,
                 pc_offset_ms: float = 130.0):
    """IMU CSV + tag whose tick is an exact linear clock of the IMU tick, plus a 4 Hz .pos."""
    acc_g, gyro_dps, tick = _imu_rows(n)
    lines = [",".join(f"{v:.4f}" for v in np.r_[a, g]) + f",{t}" for a, g, t in zip(acc_g, gyro_dps, tick)]
    csv_path = tmp_path / "imu.csv"
    csv_path.write_bytes(("\n".join(lines) + "\n").encode())
    # one tag record per row, written when the row's newline had arrived
    row_len = np.array([len(ln) + (2 if crlf_logged else 1) for ln in lines])
    file_pos = np.cumsum(row_len)
    pc_tick = np.round(pc_offset_ms + pc_rate * (tick - tick[0])).astype(np.int64)
    _write_tag(tmp_path / "imu.csv.tag", np.column_stack([pc_tick, file_pos]))
    # GNSS epochs every 0.25 s from the start, GPST calendar time
    start = START_TIME_T + START_SEC
    epochs = start + 0.5 + 0.25 * np.arange(12)
    q = np.array([1, 1, 2, 1, 5, 4, 1, 1, 1, 2, 1, 1])
    rows = [POS_HEADER]
    for i, (t, qi) in enumerate(zip(epochs, q)):
        stamp = dt.datetime.fromtimestamp(t, dt.timezone.utc).strftime("%Y/%m/%d %H:%M:%S.%f")[:-3]
        rows.append(f"{stamp} {40.1 + 1e-6 * i:.9f} {-105.1:.9f} {1600.0 + 0.1 * i:.4f} {qi} {20 + i % 3} "
                    f"0.0100 0.0200 0.0300 0 0 0 0.0 0.0 {1.0 + i:.3f} {2.0:.3f} {0.5:.3f} 0.05 0.06 0.07 0 0 0")
    (tmp_path / "sol.pos").write_text("% program   : RTKLIB\n" + "\n".join(rows) + "\n")
    return csv_path, tmp_path / "imu.csv.tag", tmp_path / "sol.pos", (acc_g, gyro_dps, tick, epochs, q)


def _installation(tmp_path: Path, offset_s: float = -0.125) -> Path:
    path = tmp_path / "inst.yaml"
    path.write_text(f"""schema_version: 1
imu_mounting: {{rpy_deg: [180.0, 0.0, 180.0], boresight_rpy_deg: [0.0, -6.79, 5.35]}}
lever_arms_m: {{imu: [0.0, 0.0, -0.65], gnss_antenna: [0.0, -0.05, -0.65]}}
time: {{imu_time_offset_s: {offset_s}}}
height: {{reference: msl, geoid_undulation_m: -17.0}}
""")
    return path


def test_units_times_and_gnss_mapping(tmp_path):
    imu, tag, pos, (acc_g, gyro_dps, tick, epochs, q) = _write_drive(tmp_path)
    rec = import_rtklib(imu, tag, pos, installation=_installation(tmp_path))
    # time: PC clock = 130 ms + 1.0005 (tick - tick0) (ticks rounded to 1 ms), then the -0.125 s offset
    t_expected = 0.130 + 1.0005 * (tick - tick[0]) * 1e-3 - 0.125
    gps_start_s = START_TIME_T - GPS_EPOCH_UNIX_S + START_SEC
    assert abs(rec.meta.t0_ns * 1e-9 - (gps_start_s + t_expected[0])) < ATOL_TIME_S
    np.testing.assert_allclose(rec.imu.index.to_numpy(), t_expected - t_expected[0], atol=5e-4)  # 1 ms tag ticks
    assert rec.meta.time_system == "gps" and rec.meta.sensor.output == "rates"
    # units: increments = rate [SI] * dt, dt from consecutive times, first = median
    dt_s = rec.imu["dt"].to_numpy()
    np.testing.assert_allclose(dt_s[1:], np.diff(t_expected), atol=1e-5)
    assert dt_s[0] == pytest.approx(np.median(np.diff(rec.imu.index.to_numpy())), abs=ATOL_EXACT)
    np.testing.assert_allclose(rec.imu[["dv_x", "dv_y", "dv_z"]].to_numpy(), acc_g * 9.80665 * dt_s[:, None],
                               rtol=1e-12)
    np.testing.assert_allclose(rec.imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy(),
                               gyro_dps * np.pi / 180.0 * dt_s[:, None], rtol=1e-12)
    # GNSS: same epoch, exact times, MSL -> ellipsoid, NED velocity, Q -> fix
    gnss = rec.gnss
    gnss_gps_s = epochs - GPS_EPOCH_UNIX_S
    np.testing.assert_allclose(gnss.index.to_numpy() + rec.meta.t0_ns * 1e-9, gnss_gps_s, atol=1e-6)
    np.testing.assert_allclose(gnss["h"].to_numpy(), 1600.0 + 0.1 * np.arange(12) - 17.0, atol=1e-9)
    np.testing.assert_allclose(gnss["lat"].to_numpy(), (40.1 + 1e-6 * np.arange(12)) * DEG_TO_RAD, rtol=1e-14)
    np.testing.assert_allclose(gnss["vel_n"].to_numpy(), 1.0 + np.arange(12))
    assert np.all(gnss["vel_d"].to_numpy() == -0.5) and np.all(gnss["sd_d"].to_numpy() == 0.03)
    np.testing.assert_array_equal(gnss["sd_vel_e"].to_numpy(), 0.06)
    expected_fix = np.select([q == 1, q == 2, q == 5, q == 4], [FIX_RTK_FIXED, FIX_RTK_FLOAT, FIX_SINGLE, FIX_DGNSS])
    np.testing.assert_array_equal(gnss["fix"].to_numpy(), expected_fix)
    assert rec.meta.height_reference == "ellipsoid" and "-17.000" in rec.meta.source["height_conversion"]
    assert rec.meta.gnss_rate_hz == pytest.approx(4.0)
    # the --time-offset override
    rec0 = import_rtklib(imu, tag, pos, installation=_installation(tmp_path), time_offset_s=0.0)
    assert (rec0.meta.t0_ns - rec.meta.t0_ns) == pytest.approx(125_000_000, abs=1)


def test_crlf_logged_csv_positions(tmp_path):
    """A log written with CRLF and converted to LF keeps its times (tag positions count the CR)."""
    a = tmp_path / "a"
    b = tmp_path / "b"
    a.mkdir()
    b.mkdir()
    rec_lf = import_rtklib(*_write_drive(a)[:3])
    rec_crlf = import_rtklib(*_write_drive(b, crlf_logged=True)[:3])
    assert rec_crlf.meta.source["time"]["position_mapping"].startswith("CSV line ends were CRLF")
    assert rec_lf.meta.t0_ns == rec_crlf.meta.t0_ns
    np.testing.assert_allclose(rec_lf.imu.index.to_numpy(), rec_crlf.imu.index.to_numpy(), atol=1e-12)


def test_installation_file_of_the_drive():
    inst = load_installation(DRIVE_INSTALLATION)
    expected_R = rpy_to_R(0.0, -6.79 * DEG_TO_RAD, 5.35 * DEG_TO_RAD) @ rpy_to_R(np.pi, 0.0, np.pi)
    np.testing.assert_allclose(inst.R_vb, expected_R, atol=1e-15)
    np.testing.assert_allclose(inst.lever_imu_to_ant_b, expected_R.T @ np.array([0.0, -0.05, 0.0]), atol=1e-15)
    assert inst.imu_time_offset_s == -0.245  # measured, see the file and test_real_drive_imu_time_fits_the_course
    assert inst.height.reference == "msl" and inst.height.geoid_undulation_m == -17.0
    assert inst.vehicle == "land" and inst.meta().vehicle == "land"  # a car
    # the README's static specific force in IMU axes rotates to nearly straight up in the vehicle
    f_v = inst.R_vb @ np.array([1.15, 0.30, 9.86])
    assert abs(f_v[0]) < 0.05 and f_v[2] < -9.9  # |f_v_y| = 0.3 m/s^2: 1.7 deg of road camber


def _drive_files():
    names = ("imu_1934.csv", "imu_1934.csv.tag", "gnss_1934_sf.pos")
    if not all((DRIVE_DIR / n).is_file() for n in names):
        pytest.skip(f"real drive not available in {DRIVE_DIR}")
    return [DRIVE_DIR / n for n in names]


def test_real_drive_acceptance(tmp_path):
    """The imported drive agrees with its README: ~545 s, 100 Hz IMU, 4 Hz GNSS, 2,197 / 2,189 fixed."""
    from bins500_graph.io.mcap import read_info, read_recording

    imu, tag, pos = _drive_files()
    before = [hashlib.sha256(p.read_bytes()).hexdigest() for p in (imu, tag, pos)]
    out = tmp_path / "drive.mcap"
    result = CliRunner().invoke(app, ["import", "rtklib", "--imu", str(imu), "--imu-tag", str(tag),
                                      "--gnss", str(pos), "--installation", str(DRIVE_INSTALLATION),
                                      "-o", str(out)])
    assert result.exit_code == 0, result.output
    info = read_info(out)
    assert 540.0 < info["duration_s"] < 550.0
    assert info["imu_rate_hz"] == pytest.approx(100.0, abs=0.1)
    assert info["gnss_rate_hz"] == pytest.approx(4.0)
    assert info["gnss_fix_count"] == 2197 and info["gnss_fix_counts"]["rtk_fixed"] == 2189
    rec = read_recording(out)
    assert rec.meta.height_reference == "ellipsoid" and rec.meta.time_system == "gps"
    timing = rec.meta.source["time"]
    assert abs(timing["clock_drift_ppm"]) < 100 and timing["clock_residual_rms_ms"] < 8.0
    # the .pos velocity lags its own positions (measured 0.128 s, misfit 0.143 -> 0.045 m/s): resampled at
    # the position epochs; after that the GNSS table shows one jump of the solution itself, the 17 cm step
    # where the RTK solution returns from 8 float epochs to fixed (docs/real-data.md)
    from bins500_graph.io.importers.gnss import position_jumps, velocity_lag

    lag = [r for r in rec.meta.source["repairs"] if r["kind"] == "gnss_velocity_lag"]
    assert len(lag) == 1 and "lags its positions by 0.12" in lag[0]["message"]
    assert abs(velocity_lag(rec.gnss)["lag_s"]) < 0.01
    jumps = position_jumps(rec.gnss)
    fix = rec.gnss["fix"].to_numpy()
    back = np.flatnonzero((fix[1:] == FIX_RTK_FIXED) & (fix[:-1] != FIX_RTK_FIXED))[0] + 1
    assert len(jumps) == 1 and jumps[0] == rec.gnss.index[back]  # the first fixed epoch after the float run
    assert [hashlib.sha256(p.read_bytes()).hexdigest() for p in (imu, tag, pos)] == before


def test_real_drive_imu_time_fits_the_course():
    """With the installation's time offset (-0.245 s) and the velocity-lag repair, the IMU yaw rate fits the
    GNSS course rate at no shift in every 60 s window; with the publisher's -0.125 s it is 0.12 s late (the
    check includes the antenna's kinematic lead, tests/test_import_timing.py: the one-to-one move is what the
    offset changes)."""
    from bins500_graph.io.importers.timing import course_rate_offset

    imu, tag, pos = _drive_files()
    fit = course_rate_offset(import_rtklib(imu, tag, pos, installation=DRIVE_INSTALLATION))
    assert len(fit["windows"]) >= 8 and abs(fit["shift_s"]) < 0.01  # measured +0.002 s
    assert all(abs(w["shift_s"]) < 0.03 for w in fit["windows"])  # measured within 0.021 s
    late = course_rate_offset(import_rtklib(imu, tag, pos, installation=DRIVE_INSTALLATION, time_offset_s=-0.125))
    assert late["shift_s"] == pytest.approx(0.12, abs=0.015)  # measured 0.122 s


def test_real_drive_mounting_order():
    """Of the two orders of mounting and boresight, only ours keeps turns out of the forward axis.

    With the wrong order (or the nominal mounting alone) the yaw misalignment of the boresight
    leaks the centripetal acceleration ``speed * yaw_rate`` into the longitudinal specific force.
    """
    imu, tag, pos = _drive_files()
    rec = import_rtklib(imu, tag, pos, installation=DRIVE_INSTALLATION)
    t_imu = rec.imu.index.to_numpy()
    f_b = rec.imu[["dv_x", "dv_y", "dv_z"]].to_numpy() / rec.imu["dt"].to_numpy()[:, None]
    w_b = rec.imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy() / rec.imu["dt"].to_numpy()[:, None]
    g = rec.gnss
    t_g = g.index.to_numpy()
    vn, ve, vd = (g[c].to_numpy() for c in ("vel_n", "vel_e", "vel_d"))
    speed = np.hypot(vn, ve)

    def window_mean(x):  # 0.25 s means centred on the GNSS epochs
        csum = np.vstack([np.zeros((1, 3)), np.cumsum(x, axis=0)])
        i0, i1 = np.searchsorted(t_imu, t_g - 0.125), np.searchsorted(t_imu, t_g + 0.125)
        ok = i1 > i0
        out = np.full((len(t_g), 3), np.nan)
        out[ok] = (csum[i1[ok]] - csum[i0[ok]]) / (i1 - i0)[ok, None]
        return out

    fb, wb = window_mean(f_b), window_mean(w_b)
    moving = (speed > 3.0) & np.isfinite(fb[:, 0])
    a_long = np.gradient(np.sqrt(speed ** 2 + vd ** 2), t_g)
    M = rpy_to_R(np.pi, 0.0, np.pi)
    B = rpy_to_R(0.0, -6.79 * DEG_TO_RAD, 5.35 * DEG_TO_RAD)

    def leak(R_vb):
        f_v, w_v = fb @ R_vb.T, wb @ R_vb.T
        design = np.column_stack([a_long, -G0 * vd / np.maximum(speed, 0.1), speed * w_v[:, 2],
                                  np.ones_like(speed)])[moving]
        coef, *_ = np.linalg.lstsq(design, f_v[moving, 0], rcond=None)
        return coef[2]

    np.testing.assert_allclose(rec.meta.installation.R_vb, B @ M, atol=1e-15)
    assert abs(leak(B @ M)) < 0.03
    assert abs(leak(M @ B)) > 0.15 and abs(leak(M)) > 0.07


# ---------------------------------------------------------------- bad input


def _cli(args):
    return CliRunner().invoke(app, args)


def _rtklib_args(imu, tag, pos, out):
    return ["import", "rtklib", "--imu", str(imu), "--imu-tag", str(tag), "--gnss", str(pos), "-o", str(out)]


def _assert_refused(imu, tag, pos, out, bad_file, phrase):
    hashes = {p: p.read_bytes() for p in (imu, tag, pos) if p.exists()}
    result = _cli(_rtklib_args(imu, tag, pos, out))
    assert result.exit_code != 0
    text = result.output.strip()
    assert "Traceback" not in text and "internal error" not in text, text
    assert len(text.splitlines()) == 1, text
    assert str(bad_file) in text and phrase in text, text
    assert not out.exists()
    assert all(p.read_bytes() == content for p, content in hashes.items())


def _rewrite_csv(imu: Path, row: int, new: str) -> None:
    lines = imu.read_text().splitlines()
    lines[row] = new
    imu.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("case, phrase", [
    ("missing", "not found"), ("empty", "empty"), ("columns", "has 6 columns, expected 7"),
    ("non_numeric", "is not a number"), ("nan", "NaN"), ("backwards", "does not increase"),
    ("accel_mps2", "look like m/s^2"),
])
def test_bad_imu_csv(tmp_path, case, phrase):
    imu, tag, pos, _ = _write_drive(tmp_path)
    if case == "missing":
        imu.unlink()
    elif case == "empty":
        imu.write_bytes(b"")
    elif case == "columns":
        _rewrite_csv(imu, 17, "0.1,0.0,1.0,0.0,0.0,500170")
    elif case == "non_numeric":
        _rewrite_csv(imu, 5, "0.1,abc,1.0,0.0,0.0,0.0,500055")
    elif case == "nan":
        _rewrite_csv(imu, 9, "0.1,nan,1.0,0.0,0.0,0.0,500095")
    elif case == "backwards":
        lines = imu.read_text().splitlines()
        fields = lines[30].split(",")
        fields[6] = str(int(lines[29].split(",")[6]) - 5)
        _rewrite_csv(imu, 30, ",".join(fields))
    elif case == "accel_mps2":  # values already in m/s^2 while the format says g
        rows = [ln.split(",") for ln in imu.read_text().splitlines()]
        for r in rows:
            r[:3] = [f"{float(v) * 9.80665:.4f}" for v in r[:3]]
        imu.write_text("\n".join(",".join(r) for r in rows) + "\n")
    _assert_refused(imu, tag, pos, tmp_path / "out.mcap", imu, phrase)


@pytest.mark.parametrize("case, phrase", [
    ("header", "not an RTKLIB time-tag file"), ("short", "truncated"), ("missing", "not found"),
])
def test_bad_time_tag(tmp_path, case, phrase):
    imu, tag, pos, _ = _write_drive(tmp_path)
    if case == "header":
        raw = tag.read_bytes()
        tag.write_bytes(b"TIMETAG GARBAGE" + raw[15:])
    elif case == "short":
        tag.write_bytes(tag.read_bytes()[:40])
    else:
        tag.unlink()
    _assert_refused(imu, tag, pos, tmp_path / "out.mcap", tag, phrase)


@pytest.mark.parametrize("case, phrase", [
    ("no_header", "no RTKLIB column header"), ("fields", "fields, the header names"),
    ("non_numeric", "not a finite number"), ("backwards", "does not increase"), ("empty", "empty"),
])
def test_bad_pos(tmp_path, case, phrase):
    imu, tag, pos, _ = _write_drive(tmp_path)
    lines = pos.read_text().splitlines()
    if case == "no_header":
        lines = [ln for ln in lines if not ln.startswith("%  GPST")]
    elif case == "fields":
        lines[4] = " ".join(lines[4].split()[:-2])
    elif case == "non_numeric":
        parts = lines[4].split()
        parts[4] = "x1600"
        lines[4] = " ".join(parts)
    elif case == "backwards":
        lines[5], lines[6] = lines[6], lines[5]
    pos.write_text("" if case == "empty" else "\n".join(lines) + "\n")
    _assert_refused(imu, tag, pos, tmp_path / "out.mcap", pos, phrase)


def test_tag_of_another_log_is_refused(tmp_path):
    imu, tag, pos, _ = _write_drive(tmp_path, pc_rate=1.05)
    with pytest.raises(Bins500Error, match="does not seem to belong"):
        import_rtklib(imu, tag, pos)


def test_existing_output_refused_without_force(tmp_path):
    imu, tag, pos, _ = _write_drive(tmp_path)
    out = tmp_path / "out.mcap"
    out.write_bytes(b"keep me")
    result = _cli(_rtklib_args(imu, tag, pos, out))
    assert result.exit_code == 3 and "--force" in result.output
    assert out.read_bytes() == b"keep me"


def test_readers_directly(tmp_path):
    imu, tag, pos, (_, _, _, epochs, _) = _write_drive(tmp_path)
    t = read_time_tag(tag)
    assert t.version == "TIMETAG RTKLIB demo5" and t.tick_f == 123456
    assert t.start_gps_ns == (START_TIME_T - GPS_EPOCH_UNIX_S) * 1_000_000_000 + 250_000_000
    p = read_pos(pos)
    start_ns = (START_TIME_T - GPS_EPOCH_UNIX_S) * 1_000_000_000 + 750_000_000  # exact integers
    np.testing.assert_array_equal(p["gps_ns"], start_ns + 250_000_000 * np.arange(12, dtype=np.int64))
