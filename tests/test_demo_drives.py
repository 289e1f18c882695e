"""The demo's two drives simulated in parallel processes are the drives simulated one after the other.

Short versions of the two demo drives (the real ones take about 20 s each at 1 kHz) written to a temporary
folder by :func:`ensure_demo_recordings`, read back and compared with :func:`simulate` run here, array for
array; a current file is reused, not simulated again.
"""

import numpy as np
import pytest

from bins500_graph.io.mcap import read_recording
from bins500_graph.sim import simulate as S


@pytest.fixture
def short_demo_drives(tmp_path, monkeypatch):
    drives = {"demo": {"file": "demo.mcap", "profile": "demo", "seed": 0, "duration_s": 150.0, "align_s": 60.0,
                       "imu_rate_hz": 100.0},
              "calibration": {"file": "demo-calibration.mcap", "profile": "figure8", "seed": 7, "duration_s": 150.0,
                              "align_s": 60.0, "imu_rate_hz": 100.0, "gnss_rate_hz": 10.0}}
    monkeypatch.setattr(S, "DEMO_DRIVES", drives)
    monkeypatch.setattr(S, "demo_recording_path", lambda drive="demo": tmp_path / drives[drive]["file"])
    return drives


def test_parallel_demo_drives_equal_the_sequential_ones(short_demo_drives):
    paths = S.ensure_demo_recordings(("calibration", "demo"))
    assert [p.name for p in paths] == ["demo-calibration.mcap", "demo.mcap"]
    for name, path in zip(("calibration", "demo"), paths):
        spec = {k: v for k, v in short_demo_drives[name].items() if k != "file"}
        ref = S.simulate(spec.pop("profile"), unit_seed=S.DEMO_UNIT_SEED, **spec)
        got = read_recording(path)
        for table in ("imu", "gnss", "truth"):
            a, b = getattr(got, table), getattr(ref, table)
            assert list(a.columns) == list(b.columns)
            np.testing.assert_array_equal(a.index.to_numpy(), b.index.to_numpy())
            np.testing.assert_allclose(a.to_numpy(float), b.to_numpy(float), rtol=0, atol=1e-9)
    mtimes = [p.stat().st_mtime_ns for p in paths]
    assert S.ensure_demo_recordings(("calibration", "demo")) == paths  # current files: reused
    assert [p.stat().st_mtime_ns for p in paths] == mtimes
