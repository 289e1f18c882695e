"""MCAP recording format: round trips, info without decoding, ROS 2 cross-decode, bad files, atomicity."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from bins500_graph.cli.app import app
from bins500_graph.base.errors import Bins500Error
from bins500_graph.io.mcap.foxglove_view import FOXGLOVE_TOPICS
from bins500_graph.io.mcap import cdr, read_info, read_recording, write_recording
from bins500_graph.io.mcap import writer as mcap_writer
from bins500_graph.io.mcap.schema import BATCH_TYPES, IMU_INCREMENT_BATCH, rates_dt
from bins500_graph.base.tables import (
    DTHETA_COLUMNS,
    DV_COLUMNS,
    FIX_DGNSS,
    FIX_RTK_FIXED,
    FIX_RTK_FLOAT,
    GNSS_COLUMNS,
    IMU_COLUMNS,
    TRUTH_COLUMNS,
    InstallationMeta,
    Recording,
    RecordingMeta,
    SensorMeta,
    make_table,
)

T0_NS = 1_400_000_000_123_456_789  # GPS-like epoch with sub-second digits
ATOL_ANGLE_RAD = 1e-15  # deg <-> rad conversion in the file: last-ulp differences only (6 nm)
RTOL_RATES = 4e-16  # increment -> rate -> increment: one rounding each way

runner = CliRunner()


def synthetic_recording(duration_s: float = 3.0, imu_rate_hz: int = 1000, seed: int = 0,
                        output: str = "increments", truth: bool = True,
                        temperature: bool = True) -> Recording:
    """A seeded, physically plausible recording built directly in memory (no simulator)."""
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * imu_rate_hz))
    step_ns = 1_000_000_000 // imu_rate_hz
    t_rel_ns = np.arange(1, n + 1, dtype=np.int64) * step_ns
    t_s = t_rel_ns / 1e9
    if output == "rates":
        dt = rates_dt(t_rel_ns + T0_NS, float(imu_rate_hz))
    else:
        dt = np.full(n, step_ns / 1e9)
    omega_b = np.array([0.01, -0.02, 0.05]) + rng.normal(0.0, 1e-4, (n, 3))  # [rad/s]
    f_b = np.array([0.1, -0.2, -9.81]) + rng.normal(0.0, 1e-2, (n, 3))  # [m/s^2]
    imu_cols = {"dt": dt}
    imu_cols.update({c: omega_b[:, i] * dt for i, c in enumerate(DTHETA_COLUMNS)})
    imu_cols.update({c: f_b[:, i] * dt for i, c in enumerate(DV_COLUMNS)})
    imu = make_table(t_s, imu_cols, T0_NS)

    m = int(duration_s) + 1
    t_g = np.arange(m, dtype=float)
    gnss = {
        "lat": np.deg2rad(55.75) + 1e-7 * np.arange(m), "lon": np.deg2rad(37.62) + 2e-7 * np.arange(m),
        "h": 150.0 + rng.normal(0.0, 0.1, m),
        "vel_n": rng.normal(0.0, 1.0, m), "vel_e": rng.normal(0.0, 1.0, m), "vel_d": rng.normal(0.0, 0.1, m),
        "sd_n": np.full(m, 0.02), "sd_e": np.full(m, 0.02), "sd_d": np.full(m, 0.05),
        "sd_vel_n": np.full(m, 0.01), "sd_vel_e": np.full(m, 0.01), "sd_vel_d": np.full(m, 0.02),
        "fix": np.resize(np.array([FIX_RTK_FIXED, FIX_RTK_FLOAT, FIX_DGNSS], np.int8), m),
        "num_sats": np.resize(np.array([12, 9, 7], np.int16), m),
    }
    for c in ("vel_n", "vel_e", "vel_d", "sd_vel_n", "sd_vel_e", "sd_vel_d"):
        gnss[c][1] = np.nan  # a fix without velocity
    gnss_df = make_table(t_g, gnss, T0_NS)

    truth_df = None
    if truth:
        k = int(duration_s * 100) + 1
        t_t = np.arange(k) / 100.0
        truth_df = make_table(t_t, {
            "lat": np.deg2rad(55.75) + 1e-8 * np.arange(k), "lon": np.deg2rad(37.62) + 2e-8 * np.arange(k),
            "h": np.full(k, 150.0), "vel_n": np.full(k, 1.0), "vel_e": np.full(k, 2.0), "vel_d": np.zeros(k),
            "roll": rng.normal(0.0, 0.01, k), "pitch": rng.normal(0.0, 0.01, k),
            "heading": np.linspace(-np.pi, np.pi - 1e-3, k)}, T0_NS)
    temp_df = None
    if temperature:
        t_c = np.arange(int(duration_s * 10) + 1) / 10.0
        temp_df = make_table(t_c, {"temp_c": 25.0 + 0.01 * np.arange(len(t_c))}, T0_NS)

    meta = RecordingMeta(
        source={"kind": "simulated", "generator": "test", "seed": seed, "notes": ["built in the test"]},
        sensor=SensorMeta(model="BINS-500 FOG", serial="SN-0042", imu_rate_hz=float(imu_rate_hz),
                          output=output, gnss_receiver="test-rx", preset="bins500"),
        installation=InstallationMeta(
            R_vb=Rotation.from_euler("xyz", [0.3, -0.2, 1.7], degrees=True).as_matrix(),
            lever_imu_to_ant_b=np.array([0.52, -0.21, -1.13]), vehicle="pedestrian"),
        factory_calibration={"schema_version": 1, "unit": "SN-0042",
                             "gyro": {"bias_x_dph": 0.11, "scale_z_ppm": -35.0, "misalign_xy_arcsec": 12.5},
                             "accel": {"bias_z_mg": 0.08}, "temp_ref_c": 25.0, "history": [1, 2, 3]},
        true_sensor_errors={"gyro_bias_x_dph": 0.2, "accel_bias_z_mg": 0.1,
                            "faults": [{"t_s": 1.5, "kind": "spike"}]},
        alignment={"coarse_s": 1.0, "fine_s": 2.0},
        gnss_rate_hz=1.0, t0_ns=T0_NS, time_system="gps", height_reference="ellipsoid")
    return Recording(imu=imu, gnss=gnss_df, meta=meta, truth=truth_df, temperature=temp_df)


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def copy_without_topic(src: Path, dst: Path, topic: str) -> None:
    """Rewrite an MCAP file without one channel (everything else, metadata included, kept)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f_in, open(dst, "wb") as f_out:
        reader = make_reader(f_in)
        summary = reader.get_summary()
        writer = Writer(f_out, enable_data_crcs=True)
        writer.start(profile=reader.get_header().profile, library="test")
        ids = {}
        for ch in summary.channels.values():
            if ch.topic == topic:
                continue
            schema = summary.schemas[ch.schema_id]
            sid = writer.register_schema(schema.name, schema.encoding, schema.data)
            ids[ch.id] = writer.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))
        for _, ch, msg in reader.iter_messages():
            if ch.id in ids:
                writer.add_message(ids[ch.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        for md in reader.iter_metadata():
            writer.add_metadata(md.name, dict(md.metadata))
        writer.finish()


def assert_meta_equal(a: RecordingMeta, b: RecordingMeta) -> None:
    assert a.sensor == b.sensor
    np.testing.assert_array_equal(a.installation.R_vb, b.installation.R_vb)
    np.testing.assert_array_equal(a.installation.lever_imu_to_ant_b, b.installation.lever_imu_to_ant_b)
    assert a.installation.vehicle == b.installation.vehicle
    for name in ("source", "factory_calibration", "true_sensor_errors", "alignment", "gnss_rate_hz",
                 "t0_ns", "time_system", "height_reference"):
        assert getattr(a, name) == getattr(b, name), name


@pytest.fixture
def rec() -> Recording:
    return synthetic_recording()


@pytest.fixture
def rec_path(tmp_path, rec) -> Path:
    return write_recording(tmp_path / "drive.mcap", rec)


def test_round_trip_is_exact(rec, rec_path):
    back = read_recording(rec_path)
    # IMU: SI in the file, bit-exact
    assert list(back.imu.columns) == list(IMU_COLUMNS)
    np.testing.assert_array_equal(back.imu.index.to_numpy(), rec.imu.index.to_numpy())
    np.testing.assert_array_equal(back.imu.to_numpy(), rec.imu.to_numpy())
    assert back.imu.attrs["t0_ns"] == T0_NS
    # GNSS: degrees in the file
    assert list(back.gnss.columns) == list(GNSS_COLUMNS)
    np.testing.assert_array_equal(back.gnss.index.to_numpy(), rec.gnss.index.to_numpy())
    for c in GNSS_COLUMNS:
        if c in ("lat", "lon"):
            np.testing.assert_allclose(back.gnss[c], rec.gnss[c], rtol=0, atol=ATOL_ANGLE_RAD)
        else:
            np.testing.assert_array_equal(back.gnss[c].to_numpy(), rec.gnss[c].to_numpy())
    assert back.gnss["fix"].dtype == np.int8 and back.gnss["num_sats"].dtype == np.int16
    # truth and temperature
    np.testing.assert_array_equal(back.truth.index.to_numpy(), rec.truth.index.to_numpy())
    for c in TRUTH_COLUMNS:
        np.testing.assert_allclose(back.truth[c], rec.truth[c], rtol=0,
                                   atol=ATOL_ANGLE_RAD if c not in ("h", "vel_n", "vel_e", "vel_d") else 0)
    pd.testing.assert_frame_equal(back.temperature, rec.temperature)
    assert_meta_equal(back.meta, rec.meta)
    assert back.meta.source == rec.meta.source  # a clean recording gets no repair log


def test_vehicle_is_checked_and_defaults_to_unknown():
    assert InstallationMeta().vehicle == "unknown"
    with pytest.raises(Bins500Error, match="vehicle 'car' unknown"):
        InstallationMeta(vehicle="car")


def test_round_trip_without_truth_flag(rec_path):
    back = read_recording(rec_path, truth=False)
    assert back.truth is None and len(back.imu) == 3000


def test_file_times_are_int_ns_and_log_time_is_first_sample(rec, rec_path):
    from mcap.reader import make_reader

    with open(rec_path, "rb") as f:
        reader = make_reader(f)
        for _, channel, msg in reader.iter_messages(topics=["/imu"]):
            fields = IMU_INCREMENT_BATCH.decode(msg.data)
            assert fields["t_ns"].dtype == np.int64
            assert msg.log_time == fields["t_ns"][0]
            assert 90 <= len(fields["t_ns"]) <= 110  # ~0.1 s per message at 1 kHz
    expected_first = T0_NS + 1_000_000
    assert read_info(rec_path)["channels"][0]["message_count"] == 30
    assert int(round(rec.imu.index[0] * 1e9)) + T0_NS == expected_first


def test_rates_sensor_round_trip(tmp_path):
    rec = synthetic_recording(output="rates", truth=False, temperature=False)
    path = write_recording(tmp_path / "rates.mcap", rec)
    back = read_recording(path)
    np.testing.assert_array_equal(back.imu["dt"].to_numpy(), rec.imu["dt"].to_numpy())
    np.testing.assert_allclose(back.imu.to_numpy(), rec.imu.to_numpy(), rtol=RTOL_RATES, atol=0)
    assert back.meta.sensor.output == "rates"
    # the file holds rates, decoded here with the independent ROS 2 decoder
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        gyro_x = np.concatenate([np.asarray(m.gyro_x_rps) for _, _, _, m in
                                 reader.iter_decoded_messages(topics=["/imu"])])
    dt = rec.imu["dt"].to_numpy()
    np.testing.assert_allclose(gyro_x, rec.imu["dtheta_x"].to_numpy() / dt, rtol=RTOL_RATES)
    # writing the read recording back reproduces the rates within one rounding
    again = read_recording(write_recording(tmp_path / "rates2.mcap", back))
    np.testing.assert_allclose(again.imu.to_numpy(), rec.imu.to_numpy(), rtol=2 * RTOL_RATES, atol=0)


def test_info_matches_decoded_recording(rec, rec_path):
    info = read_info(rec_path)
    back = read_recording(rec_path)
    assert info["duration_s"] == back.duration_s
    assert info["imu_rate_hz"] == back.imu_rate_hz
    assert info["imu_sample_count"] == len(back.imu)
    assert info["gnss_fix_count"] == len(back.gnss)
    assert info["gnss_rate_hz"] == back.meta.gnss_rate_hz
    assert info["gnss_fix_counts"]["rtk_fixed"] == int((back.gnss["fix"] == FIX_RTK_FIXED).sum())
    assert info["truth_sample_count"] == len(back.truth)
    assert info["temperature_sample_count"] == len(back.temperature)
    assert info["t0_ns"] == T0_NS and info["imu_gap_count"] == 0 and info["gnss_available"]
    assert info["sensor"]["model"] == "BINS-500 FOG"
    np.testing.assert_array_equal(info["installation"]["R_vb"], rec.meta.installation.R_vb)
    assert info["factory_calibration"] == rec.meta.factory_calibration
    assert info["sha256"] == sha256(rec_path)
    assert {c["topic"] for c in info["channels"]} == {"/imu", "/gnss", "/imu/temperature", "/truth",
                                                      *FOXGLOVE_TOPICS}  # + the Foxglove view
    assert all(c["status"] == "ok" for c in info["sanity_checks"])


def test_info_never_decodes_a_sample(rec_path, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("sample decoder called")

    monkeypatch.setattr(cdr.BatchType, "decode", refuse)
    monkeypatch.setattr(cdr.BatchType, "_decode_general", refuse)
    info = read_info(rec_path)  # must not touch the decoder
    assert info["imu_sample_count"] == 3000
    with pytest.raises(Bins500Error, match="sample decoder called"):  # the patch is effective
        read_recording(rec_path)


def test_ros2_decoder_reads_identical_arrays(rec, rec_path):
    """mcap_ros2 (an independent CDR implementation) decodes our messages to the same arrays."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    fields: dict[str, dict[str, list]] = {}
    with open(rec_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics = [c.topic for c in reader.get_summary().channels.values() if c.message_encoding == "cdr"]
        for schema, channel, msg, decoded in reader.iter_decoded_messages(topics=topics):
            btype = BATCH_TYPES[schema.name]
            ours = btype.decode(msg.data)
            store = fields.setdefault(channel.topic, {})
            for name in btype.field_names:
                theirs = np.frombuffer(getattr(decoded, name), np.uint8) if name == "fix" else \
                    np.asarray(getattr(decoded, name))
                np.testing.assert_array_equal(theirs, ours[name])
                store.setdefault(name, []).append(theirs)
    imu = {k: np.concatenate(v) for k, v in fields["/imu"].items()}
    np.testing.assert_array_equal(imu["t_ns"], np.rint(rec.imu.index.to_numpy() * 1e9).astype(np.int64) + T0_NS)
    np.testing.assert_array_equal(imu["dt_s"], rec.imu["dt"].to_numpy())
    for axis in "xyz":
        np.testing.assert_array_equal(imu[f"dtheta_{axis}_rad"], rec.imu[f"dtheta_{axis}"].to_numpy())
        np.testing.assert_array_equal(imu[f"dv_{axis}_mps"], rec.imu[f"dv_{axis}"].to_numpy())
    gnss = {k: np.concatenate(v) for k, v in fields["/gnss"].items()}
    np.testing.assert_allclose(np.deg2rad(gnss["lat_deg"]), rec.gnss["lat"], rtol=0, atol=ATOL_ANGLE_RAD)
    np.testing.assert_array_equal(gnss["num_sats"], rec.gnss["num_sats"].to_numpy())


def test_schema_text_is_valid_ros2msg():
    from mcap_ros2._dynamic import generate_dynamic

    for btype in BATCH_TYPES.values():
        types = generate_dynamic(btype.name, btype.definition())
        assert btype.name in types


def test_overwrite_refused_unless_asked(tmp_path, rec):
    path = write_recording(tmp_path / "a.mcap", rec)
    before = sha256(path)
    with pytest.raises(Bins500Error) as err:
        write_recording(path, rec)
    assert err.value.exit_code == 3 and str(path) in str(err.value)
    assert sha256(path) == before
    other = synthetic_recording(seed=1)
    write_recording(path, other, overwrite=True)
    assert sha256(path) != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap"]


def test_failure_mid_write_leaves_nothing(tmp_path, rec, monkeypatch):
    import lz4.frame

    real = lz4.frame.compress
    calls = {"n": 0}

    def fail_on_second_chunk(data, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] >= 2:
            raise OSError("disk full (simulated)")
        return real(data, *args, **kwargs)

    monkeypatch.setattr(mcap_writer, "CHUNK_SIZE", 32 * 1024)
    monkeypatch.setattr(mcap_writer, "COMPRESSION", "lz4")
    monkeypatch.setattr(lz4.frame, "compress", fail_on_second_chunk)
    target = tmp_path / "out.mcap"
    with pytest.raises(OSError, match="disk full"):
        write_recording(target, rec)
    assert calls["n"] >= 2
    assert list(tmp_path.iterdir()) == []
    # an existing file survives a failed overwrite untouched
    monkeypatch.setattr(lz4.frame, "compress", real)
    write_recording(target, rec)
    before = sha256(target)
    calls["n"] = 0
    monkeypatch.setattr(lz4.frame, "compress", fail_on_second_chunk)
    with pytest.raises(OSError):
        write_recording(target, synthetic_recording(seed=3), overwrite=True)
    assert sha256(target) == before
    assert [p.name for p in tmp_path.iterdir()] == ["out.mcap"]


def test_failure_at_rename_leaves_nothing(tmp_path, rec, monkeypatch):
    def broken_link(src, dst, *a, **k):
        raise PermissionError("simulated")

    def broken_replace(src, dst, *a, **k):
        raise OSError("rename failed (simulated)")

    monkeypatch.setattr(os, "link", broken_link)
    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="rename failed"):
        write_recording(tmp_path / "x.mcap", rec)
    assert list(tmp_path.iterdir()) == []


def test_cli_info_table_and_json(rec_path):
    before = sha256(rec_path)
    result = runner.invoke(app, ["info", str(rec_path), "--json"])
    assert result.exit_code == 0, result.output
    info = json.loads(result.stdout)
    assert info["imu_rate_hz"] == 1000.0 and info["duration_s"] == pytest.approx(2.999)
    assert info["gnss_fix_count"] == 4
    table = runner.invoke(app, ["info", str(rec_path)])
    assert table.exit_code == 0
    assert "sanity checks" in table.stdout and "/imu" in table.stdout
    assert sha256(rec_path) == before


# --- bad files ------------------------------------------------------------------------------------

def _truncate(path: Path, fraction: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * fraction)])


def _flip(path: Path, positions) -> None:
    data = bytearray(path.read_bytes())
    for pos in positions:
        data[pos] ^= 0xFF
    path.write_bytes(bytes(data))


def _bad_truncated(p):
    _truncate(p, 0.5)


def _bad_truncated_tail(p):
    _truncate(p, 0.999)


def _bad_flip_data(p):
    rng = np.random.default_rng(7)
    n = p.stat().st_size
    _flip(p, rng.integers(n // 4, n // 2, 5))


def _bad_flip_summary(p):
    _flip(p, [p.stat().st_size - 120])


def _bad_flip_header(p):
    _flip(p, [12])


def _bad_text(p):
    p.write_text("lat,lon,h\n55.7,37.6,150\n")


def _bad_empty(p):
    p.write_bytes(b"")


def _bad_no_imu(p):
    src = p.with_suffix(".orig")
    p.rename(src)
    copy_without_topic(src, p, "/imu")
    src.unlink()


BAD_FILES = {
    "truncated_50pct": (_bad_truncated, "truncated"),
    "truncated_tail": (_bad_truncated_tail, "truncated"),
    "flipped_data_bytes": (_bad_flip_data, "CRC"),
    "flipped_summary_byte": (_bad_flip_summary, "CRC"),
    "flipped_header_byte": (_bad_flip_header, ""),
    "text_file": (_bad_text, "not an MCAP file"),
    "empty": (_bad_empty, "empty"),
    "no_imu_channel": (_bad_no_imu, "no IMU channel"),
}


def assert_one_line_error(result, path: Path, needle: str) -> None:
    assert result.exit_code not in (0, 1), result.output  # 1 would be an internal error
    err = result.stderr.strip()
    assert "Traceback" not in result.output and "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    assert str(path) in err and needle in err


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_file_gives_one_line_error(tmp_path, rec, case):
    damage, needle = BAD_FILES[case]
    path = tmp_path / "bad.mcap"
    write_recording(path, rec)
    damage(path)
    before = sha256(path)
    with pytest.raises(Bins500Error) as err:
        read_recording(path)
    assert str(path) in str(err.value) and needle in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(Bins500Error):
        read_info(path)
    assert_one_line_error(runner.invoke(app, ["info", str(path)]), path, needle)
    assert_one_line_error(runner.invoke(app, ["info", str(path), "--json"]), path, needle)
    assert sha256(path) == before


def test_many_random_corruptions_never_escape(tmp_path, rec):
    """Fuzz: any single flipped byte, or any cut, is a Bins500Error (or, where harmless, a clean read)."""
    path = tmp_path / "fuzz.mcap"
    write_recording(path, rec)
    data = path.read_bytes()
    rng = np.random.default_rng(11)
    for pos in rng.integers(0, len(data), 40):
        bad = bytearray(data)
        bad[pos] ^= 1 << int(rng.integers(0, 8))
        path.write_bytes(bytes(bad))
        with pytest.raises(Bins500Error):
            read_recording(path)
    for cut in rng.integers(0, len(data), 10):
        path.write_bytes(data[:cut])
        with pytest.raises(Bins500Error):
            read_info(path)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(Bins500Error, match="no such file"):
        read_recording(tmp_path / "absent.mcap")
    with pytest.raises(Bins500Error, match="directory"):
        read_info(tmp_path)


def test_foreign_mcap_is_refused(tmp_path):
    """A valid MCAP that is not a bins500 recording (no metadata) says so."""
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
        cid = w.register_channel("/chatter", "cdr", sid)
        w.add_message(cid, 1, b"\x00\x01\x00\x00\x03\x00\x00\x00hi\x00", 1)
        w.finish()
    with pytest.raises(Bins500Error, match="not a bins500 recording"):
        read_info(path)


def test_sensor_error_truth_round_trips(tmp_path):
    """The simulator's Gauss-Markov bias realisation survives the file (topic /truth/sensor_errors)."""
    from bins500_graph.base.tables import TRUTH_GM_COLUMNS
    from bins500_graph.sim.simulate import simulate

    rec = simulate("figure8", duration_s=90, align_s=30, imu_rate_hz=100, seed=5)
    path = tmp_path / "gm.mcap"
    write_recording(path, rec)
    back = read_recording(path)
    for col in TRUTH_GM_COLUMNS:
        np.testing.assert_array_equal(back.truth[col].to_numpy(), rec.truth[col].to_numpy())
    assert np.any(back.truth["gyro_gm_x"].to_numpy() != 0.0)
    topics = {c["topic"] for c in read_info(path)["channels"]}
    assert "/truth/sensor_errors" in topics


def test_batched_decode_equals_message_by_message(rec, rec_path, monkeypatch):
    """The reader decodes a chunk's equal-length messages as one run (``BatchType.decode_run``); the
    message-by-message path (``decode``, the reference) reads the very same recording bit for bit."""
    fast = read_recording(rec_path)
    monkeypatch.setattr(cdr.BatchType, "decode_run", lambda self, buf, starts, length: None)
    slow = read_recording(rec_path)
    pd.testing.assert_frame_equal(fast.imu, slow.imu, check_exact=True)
    pd.testing.assert_frame_equal(fast.gnss, slow.gnss, check_exact=True)
    pd.testing.assert_frame_equal(fast.truth, slow.truth, check_exact=True)


def test_decode_run_against_decode():
    """Messages at irregular offsets in one buffer: ``decode_run`` is ``decode`` of each, concatenated;
    a run whose sequence counts differ, or with a payload that is not CDR, is left to ``decode``."""
    rng = np.random.default_rng(3)
    msgs = []
    for _ in range(5):
        cols = {name: rng.integers(0, 1 << 40, 4) if ros == "int64" else rng.normal(size=4)
                for ros, name, _ in IMU_INCREMENT_BATCH.fields}
        msgs.append(IMU_INCREMENT_BATCH.encode(cols))
    length = len(msgs[0])
    assert all(len(m) == length for m in msgs)
    gaps = [7, 0, 13, 1, 40]  # other records between the messages
    buf, starts = b"", []
    for gap, m in zip(gaps, msgs):
        buf += bytes(rng.integers(0, 256, gap, dtype=np.uint8))
        starts.append(len(buf))
        buf += m
    starts = np.array(starts, np.int64)
    run = IMU_INCREMENT_BATCH.decode_run(buf, starts, length)
    one_by_one = [IMU_INCREMENT_BATCH.decode(buf, s, s + length) for s in starts]
    assert set(run) == set(IMU_INCREMENT_BATCH.field_names)
    for name in IMU_INCREMENT_BATCH.field_names:
        np.testing.assert_array_equal(run[name], np.concatenate([d[name] for d in one_by_one]))
        assert run[name].dtype == one_by_one[0][name].dtype
    # a message with other sequence counts but the same length: not one layout
    cols = {name: np.zeros(4) for _, name, _ in IMU_INCREMENT_BATCH.fields}
    cols["t_ns"] = np.zeros(5, np.int64)
    cols["dt_s"] = np.zeros(3)
    odd = IMU_INCREMENT_BATCH.encode(cols)
    assert len(odd) == length
    assert IMU_INCREMENT_BATCH.decode_run(msgs[0] + odd, np.array([0, length]), length) is None
    bad = b"\x01" + msgs[1][1:]  # big-endian encapsulation: decode names the problem
    assert IMU_INCREMENT_BATCH.decode_run(msgs[0] + bad, np.array([0, length]), length) is None
    with pytest.raises(cdr.CdrError, match="little-endian"):
        IMU_INCREMENT_BATCH.decode(bad)
