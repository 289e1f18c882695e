"""The prefilter, strapdown and smoother sections in SI (``bins500_graph.config.<section>``): converted once
at load from the unit-bearing YAML keys, validated, frozen; the smoother builds its own layouts from them."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.units import DEG_RTH_TO_RAD_RTS, DEG_TO_RAD, DPH_TO_RPS, MG_TO_MPS2, MPS_RTH_TO_MPS_RTS
from bins500_graph.calibration.model import Calibration
from bins500_graph.config import default_config, load_config
from bins500_graph.config.prefilter import StandstillDetectorSettings, PrefilterSettings
from bins500_graph.config.smoother import SmootherSettings
from bins500_graph.config.strapdown import StrapdownSettings

RTH_TO_RTS = 1.0 / 60.0


def test_prefilter_settings_carry_every_key_of_the_section():
    section = default_config()["prefilter"]
    st = PrefilterSettings.from_config(load_config())
    # every key but the standstill detector's subsection, which StandstillDetectorSettings reads (below)
    assert {f.name for f in dataclasses.fields(st)} == set(section) - {"standstill"}
    det = StandstillDetectorSettings.from_config(load_config())
    assert {f.name for f in dataclasses.fields(det)} >= set(section["standstill"])
    assert st == PrefilterSettings.from_section(section) == PrefilterSettings()  # the defaults agree
    assert PrefilterSettings.from_config({"prefilter": {"noise_block_s": 2}}).noise_block_s == 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        st.enabled = False  # type: ignore[misc]
    with pytest.raises(Bins500Error, match="prefilter.no_such_key"):
        PrefilterSettings.from_section({"no_such_key": 1})


def test_strapdown_settings():
    assert StrapdownSettings.from_config(None) == StrapdownSettings(method="two_sample", imu_rate_hz=None)
    st = StrapdownSettings.from_config({"strapdown": {"method": "rate", "imu_rate_hz": 200}})
    assert st.method == "rate" and st.imu_rate_hz == 200.0 and isinstance(st.imu_rate_hz, float)
    assert StrapdownSettings.from_section({"imu_rate_hz": 0.0}).imu_rate_hz is None  # 0: the recorded rate
    with pytest.raises(Bins500Error, match="strapdown.method"):
        StrapdownSettings.from_section({"method": "euler"})


def test_smoother_settings_in_si():
    yaml = default_config()["smoother"]
    st = SmootherSettings.from_config(load_config())
    p = yaml["prior"]
    assert st.prior.gyro_bias_sd_rps == p["gyro_bias_sd_dph"] * DPH_TO_RPS
    assert st.prior.accel_bias_sd_mps2 == p["accel_bias_sd_mg"] * MG_TO_MPS2
    assert st.prior.gyro_scale_sd == pytest.approx(p["gyro_scale_sd_ppm"] * 1e-6, rel=1e-15)
    assert st.prior.gyro_misalign_sd_rad == pytest.approx(p["gyro_misalign_sd_arcsec"] * DEG_TO_RAD / 3600, rel=1e-15)
    assert st.prior.initial_att_sd_rad == p["initial_att_sd_deg"] * DEG_TO_RAD
    # null noise mirrors the filter's random walks
    flt = default_config()["filter"]["noise"]
    assert st.noise.gyro_arw_rad_rts == flt["gyro_arw_deg_rth"] * DEG_RTH_TO_RAD_RTS
    assert st.noise.accel_vrw_mps_rts == flt["accel_vrw_mps_rth"] * MPS_RTH_TO_MPS_RTS
    # filter (the default): the forward filter's drift model (random walks of its densities)
    dm = default_config()["filter"]["drift_model"]
    assert st.bias.model == "filter" and math.isinf(st.bias.gyro_tau_s) and math.isinf(st.bias.accel_tau_s)
    assert st.bias.gyro_diffusion_rps_per_rts == dm["gyro_bias_diffusion_dph_per_rth"] * DPH_TO_RPS * RTH_TO_RTS
    assert st.bias.accel_diffusion_mps2_per_rts == dm["accel_bias_diffusion_mg_per_rth"] * MG_TO_MPS2 * RTH_TO_RTS
    # near_constant: random walks of the near-constant densities
    b = yaml["bias"]
    nc = SmootherSettings.from_config(load_config(overrides={"smoother.bias_model": "near_constant"}))
    assert nc.bias.gyro_diffusion_rps_per_rts == b["near_constant_gyro_dph_per_rth"] * DPH_TO_RPS * RTH_TO_RTS
    co = yaml["calibration_output"]
    assert st.calibration_output.gyro_bias_instability_rps == co["gyro_bias_instability_dph"] * DPH_TO_RPS
    assert st.calibration_output.correlations_listed == co["correlations_listed"]
    assert st.gnss.robust_kernel == yaml["gnss"]["robust_kernel"] and st.solver.max_iterations == 30
    assert st.calibration_custom == () and isinstance(st.calibration_custom, tuple)


def test_smoother_settings_from_the_section_alone_and_the_filter_mirror():
    alone = SmootherSettings.from_config({"bias_model": "gauss_markov", "bias": {"gyro_drift_per_h": 2.0}})
    full = SmootherSettings.from_config({"smoother": {"bias_model": "gauss_markov", "bias": {"gyro_drift_per_h": 2.0}}})
    assert alone == full and alone.bias.gyro_tau_s == 1800.0 and math.isinf(alone.bias.accel_tau_s)
    mirror = SmootherSettings.from_config({"smoother": {"bias_model": "filter"},
                                           "filter": {"drift_model": {"drift_model_scale": 2.0,
                                                                      "gyro_bias_diffusion_dph_per_rth": 0.5}}})
    assert mirror.bias.gyro_diffusion_rps_per_rts == 2.0 * 0.5 * DPH_TO_RPS * RTH_TO_RTS
    with pytest.raises(Bins500Error, match="smoother.gnss.robust_kernel"):
        SmootherSettings.from_config({"gnss": {"robust_kernel": "tukey"}})


def test_default_prior_equals_a_file_sigma_of_the_same_value():
    """The calibration state takes a file's sigma (in the unit of the name) or the smoother's SI default:
    both conversions give the same bits, so a file that states the defaults changes nothing."""
    from bins500_graph.smoother.calibration_state import CalibrationState

    st = SmootherSettings.from_config(None)
    cs = CalibrationState.select("scale_misalign")
    p = default_config()["smoother"]["prior"]
    human = {n: p[f"{n.split('_')[0]}_{'scale' if '_scale_' in n else 'misalign'}_sd_"
                  f"{'ppm' if '_scale_' in n else 'arcsec'}"] for n in cs.names}
    from_file = cs.prior_sigmas(Calibration(sd=human), st.prior)
    from_default = cs.prior_sigmas(Calibration(), st.prior)
    np.testing.assert_array_equal(from_file, from_default)
