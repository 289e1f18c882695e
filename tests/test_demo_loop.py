"""``bins500 demo``: the calibration loop at reduced size (issue 17, item 1).

Two drives of one simulated unit (``unit_seed``: the same true calibration; new manoeuvres, noise and GNSS
errors) as in the demo (a figure-8 calibration drive with 10 Hz GNSS, then the demo route), at 200 Hz instead
of 1 kHz and with a demo-route seed the demo does not use: the demo job calibrates on the first, evaluates
the second with the factory and with the refined file, and its summary's ``calibration_gain`` must show the
refined file navigating the second drive better.  The acceptance figure of the issue (60 s forward outage
metric at least 30 % lower with the refined file) is measured here on the reduced drives; the 1 kHz demo's
figures are in docs/benchmarks.md (bench:calibration_loop).
"""

from __future__ import annotations

import pytest

from bins500_graph.io.mcap import write_recording
from bins500_graph.sim.simulate import simulate

pytestmark = pytest.mark.xdist_group("demo_loop")

UNIT = 0  # the demo unit's residual calibration (unit_seed of both cached demo drives)
RATE_HZ = 200.0
SECOND_SEED = 3  # the cached 1 kHz demo drive is seed 0


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    from bins500_graph.cli.commands import demo

    tmp = tmp_path_factory.mktemp("demo_loop")
    paths = []
    for name, profile, kw in (("cal", "figure8", {"seed": 7, "duration_s": 1200.0, "gnss_rate_hz": 10.0}),
                              ("second", "demo", {"seed": SECOND_SEED})):
        rec = simulate(profile, imu_rate_hz=RATE_HZ, unit_seed=UNIT, **kw)
        paths.append(tmp / f"{name}.mcap")
        write_recording(paths[-1], rec)
    summary = demo.run(tmp / "run", drives=tuple(paths), smoother=False, report=True)
    return tmp, paths, summary


def test_demo_summary_carries_the_calibration_gain(loop, valid_summary):
    tmp, (cal, second), returned = loop
    summary = valid_summary(tmp / "run")
    # the returned summary is the file's, but for the report's time the report adds to timing_s afterwards
    assert {k: v for k, v in summary.items() if k != "timing_s"} == {k: v for k, v in returned.items() if k != "timing_s"}
    assert "report" in summary["timing_s"]
    gain = summary["calibration_gain"]
    assert gain["recording"]["path"] == str(second) and gain["calibrated_on"] == str(cal)
    assert summary["recording"]["path"] == str(second)  # the run folder is the second drive's
    assert gain["reference"] == "truth"
    assert gain["state_set"] == "nav15" and factory_state_set(tmp) == "nav15"  # RUN/navigation_config.yaml
    for side in ("factory", "refined"):
        assert set(gain[side]["outage"]) == {"30", "60", "120"}
    # the factory side is the factory run folder's forward block, the refined side the run's own
    factory = valid_summary(tmp / "run" / "factory")
    assert gain["factory"]["outage"] == factory["forward"]["outage"]
    assert gain["refined"]["outage"] == summary["forward"]["outage"]
    assert factory["calibration_file"].endswith("factory_calibration.yaml")
    assert summary["calibration_file"].endswith("refined_calibration.yaml")
    assert gain["refined_parameters"] == [n for n, e in summary["calibration"].items() if e["observable"]]
    assert gain["refined_parameters"]


def factory_state_set(tmp):
    import json

    return json.loads((tmp / "run" / "factory" / "summary.json").read_text())["state_set"]


def test_refined_file_lowers_the_60s_outage_metric_on_the_second_drive(loop):
    """The acceptance figure at reduced size: the 60 s forward outage metric at least 30 % lower with the
    refined file.  Measured here 1.277 m -> 0.870 m (-32 %; the 1 kHz demo drive: 1.502 -> 0.916 m, -39 %,
    docs/benchmarks.md bench:calibration_loop).  The 30 s metric and the GNSS-aided heading improve too
    (0.78 -> 0.56 m, 0.093 -> 0.026 deg); the 120 s metric of this drive does not (1.92 -> 2.14 m, about nine
    outages), so it is not asserted."""
    _, _, summary = loop
    gain = summary["calibration_gain"]
    f, r = gain["factory"]["outage"]["60"], gain["refined"]["outage"]["60"]
    assert r <= 0.7 * f, (f, r)
    assert gain["reduction"]["60"] == pytest.approx(1.0 - r / f)
    assert gain["refined"]["outage"]["30"] < 0.85 * gain["factory"]["outage"]["30"], gain
    assert gain["refined"]["heading_rms_deg"] < 0.5 * gain["factory"]["heading_rms_deg"], gain


def test_refined_parameters_move_towards_the_true_unit(loop):
    """What the refined file changed, against the simulated unit's truth: the refined parameters as a whole
    are closer to the truth than the factory values (RMS over the parameters, in units of their sd)."""
    import numpy as np

    _, _, summary = loop
    rows = [e for e in summary["calibration"].values() if e["observable"]]
    z_f = np.array([(e["factory"] - e["truth"]) / e["sd"] for e in rows])
    z_r = np.array([(e["refined"] - e["truth"]) / e["sd"] for e in rows])
    assert np.sqrt(np.mean(z_r ** 2)) < 0.5 * np.sqrt(np.mean(z_f ** 2)), (z_f, z_r)


def test_report_opens_with_the_comparison(loop):
    tmp, _, summary = loop
    text = (tmp / "run" / "report.html").read_text()
    first = text.index("<section id=")
    assert text[first:].startswith('<section id="calibration-gain">')
    section = text[first:text.index("</section>", first)]
    assert "factory file" in section and "refined file" in section
    assert "60 s outages" in section
    for name in summary["calibration_gain"]["refined_parameters"]:
        assert name in section
