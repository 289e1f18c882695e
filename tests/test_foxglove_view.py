"""The recording's Foxglove view: read with the mcap library and the protobuf decoder built from the schema
stored in the file (mcap-protobuf-support), compared with the recording's own GNSS and IMU."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from bins500_graph.io.mcap import read_recording, write_recording
from bins500_graph.io.mcap.foxglove_view import (IMU_VIEW_RATE_HZ, TOPIC_FOXGLOVE_FORCE, TOPIC_FOXGLOVE_GNSS,
                                                 TOPIC_FOXGLOVE_RATE)

import foxglove  # noqa: F401  (foxglove-sdk is a core dependency: fail, never skip)
mcap_protobuf = pytest.importorskip("mcap_protobuf.decoder")


@pytest.fixture(scope="module")
def recording(drive_file):
    return drive_file("figure8", duration_s=120.0, align_s=30.0, imu_rate_hz=100.0, seed=7)


def _decoded(path, topic):
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[mcap_protobuf.DecoderFactory()])
        return [(schema, channel, message, decoded)
                for schema, channel, message, decoded in reader.iter_decoded_messages(topics=[topic])]


def test_gnss_is_a_location_fix_topic(recording):
    rec = read_recording(recording)
    messages = _decoded(recording, TOPIC_FOXGLOVE_GNSS)
    assert len(messages) == len(rec.gnss)
    schema, channel, _, _ = messages[0]
    assert schema.name == "foxglove.LocationFix" and schema.encoding == "protobuf"
    assert channel.message_encoding == "protobuf"
    g = rec.gnss
    lat = np.array([d.latitude for *_, d in messages])
    lon = np.array([d.longitude for *_, d in messages])
    np.testing.assert_allclose(np.deg2rad(lat), g["lat"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.deg2rad(lon), g["lon"], rtol=0, atol=1e-15)
    np.testing.assert_array_equal([d.altitude for *_, d in messages], g["h"])
    cov = np.array([list(d.position_covariance) for *_, d in messages])
    np.testing.assert_allclose(cov[:, 0], g["sd_e"] ** 2)  # ENU: east first
    np.testing.assert_allclose(cov[:, 4], g["sd_n"] ** 2)
    np.testing.assert_allclose(cov[:, 8], g["sd_d"] ** 2)
    vel = np.array([[d.velocity.x, d.velocity.y, d.velocity.z] for *_, d in messages])
    np.testing.assert_allclose(vel, np.column_stack([g["vel_e"], g["vel_n"], -g["vel_d"]]), rtol=1e-15)
    t_ns = np.array([m.log_time for _, _, m, _ in messages])
    np.testing.assert_array_equal(t_ns, np.rint(g.index.to_numpy() * 1e9).astype(np.int64) + rec.meta.t0_ns)
    stamps = np.array([d.timestamp.seconds * 10 ** 9 + d.timestamp.nanos for *_, d in messages])
    np.testing.assert_array_equal(stamps, t_ns)


def test_imu_is_plottable(recording):
    rec = read_recording(recording)
    rates = _decoded(recording, TOPIC_FOXGLOVE_RATE)
    forces = _decoded(recording, TOPIC_FOXGLOVE_FORCE)
    assert rates[0][0].name == "foxglove.Vector3"
    duration = rec.duration_s
    assert abs(len(rates) - duration * IMU_VIEW_RATE_HZ) <= 2 and len(forces) == len(rates)
    # the mean over one window by an explicit selection of its samples
    imu = rec.imu
    t = imu.index.to_numpy()
    k = len(rates) // 2
    t_end = (rates[k][2].log_time - rec.meta.t0_ns) / 1e9
    t_prev = (rates[k - 1][2].log_time - rec.meta.t0_ns) / 1e9
    sel = (t > t_prev + 1e-6) & (t <= t_end + 1e-6)
    dt = imu["dt"].to_numpy()[sel].sum()
    np.testing.assert_allclose(rates[k][3].z, np.rad2deg(imu["dtheta_z"].to_numpy()[sel].sum() / dt), rtol=1e-12)
    np.testing.assert_allclose(forces[k][3].x, imu["dv_x"].to_numpy()[sel].sum() / dt, rtol=1e-12)


def test_readers_ignore_the_view_and_it_can_be_left_out(recording, tmp_path):
    rec = read_recording(recording)
    plain = read_recording(write_recording(tmp_path / "plain.mcap", rec, foxglove=False))
    np.testing.assert_array_equal(plain.imu.to_numpy(), rec.imu.to_numpy())
    np.testing.assert_allclose(plain.gnss.to_numpy(), rec.gnss.to_numpy(), rtol=1e-15)  # deg <-> rad: 1 ulp
    assert _decoded(tmp_path / "plain.mcap", TOPIC_FOXGLOVE_GNSS) == []


def test_without_foxglove_sdk_the_recording_is_still_written(recording, tmp_path):
    """foxglove-sdk missing (import blocked in a subprocess): a warning, no view, the recording intact."""
    code = f"""
import builtins, sys
real = builtins.__import__
def blocked(name, *a, **k):
    if name.split('.')[0] == 'foxglove':
        raise ImportError('No module named ' + repr(name))
    return real(name, *a, **k)
builtins.__import__ = blocked
from bins500_graph.io.mcap import read_recording, write_recording, read_info
rec = read_recording({str(recording)!r})
write_recording({str(tmp_path / 'x.mcap')!r}, rec)
print(sorted(c['topic'] for c in read_info({str(tmp_path / 'x.mcap')!r})['channels']))
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "foxglove" not in done.stdout and "/gnss" in done.stdout
    assert "foxglove-sdk package is missing" in done.stderr
