"""The forward driver's error-model protocol: both models implement every member and every
measurement kind, an unknown kind is refused by name, and the filter settings arrive in SI."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.units import DEG_TO_RAD, DPH_TO_RPS, MG_TO_MPS2
from bins500_graph.config import load_config
from bins500_graph.config.filter import FilterSettings
from bins500_graph.filter import protocol
from bins500_graph.filter.driver import ERROR_MODELS
from bins500_graph.filter.sensors import MD_BETA_G, MD_Q_ARW, MD_Q_BG, MODEL_SIZE, drift_vector

KINDS = {cls.kind for cls in vars(protocol).values()
         if isinstance(cls, type) and dataclasses.is_dataclass(cls) and hasattr(cls, "kind")}
MEMBERS = [m for m in vars(protocol.ErrorModel) if not m.startswith("_")] + \
    list(protocol.ErrorModel.__annotations__)


def _model(name: str, state_set: str = "nav15"):
    st = FilterSettings.from_config({"filter": {"model": name, "state_set": state_set}})
    t = np.arange(1, 21) * 0.01
    return ERROR_MODELS[name].for_run(st, t, np.full(20, 0.01), np.zeros((20, 3)), np.zeros((20, 3)))


@pytest.mark.parametrize("name", sorted(ERROR_MODELS))
def test_every_model_has_every_member_and_measurement_kind(name):
    model = _model(name)
    assert model.name == name
    missing = [m for m in MEMBERS if not hasattr(model, m)]
    assert not missing, missing
    assert set(model.MEASUREMENTS) == KINDS, "one rows function per kind and model (filter/protocol.py)"


@pytest.mark.parametrize("name", sorted(ERROR_MODELS))
def test_unknown_measurement_kind_is_refused_by_name(name):
    @dataclasses.dataclass(frozen=True)
    class Barometer:
        kind = "barometer"
        height_m: float

    with pytest.raises(Bins500Error, match=f"'{name}' has no measurement 'barometer'"):
        _model(name).measure(Barometer(3.0))


@pytest.mark.parametrize("name", sorted(ERROR_MODELS))
def test_set_from_ned_round_trips_the_ned_state_and_covariance(name):
    model = _model(name, "scale21")
    nav = np.concatenate([[np.radians(55.0), np.radians(37.0), 150.0], [8.0, -5.0, 0.2],
                          [np.cos(0.3), 0.0, 0.0, np.sin(0.3)]])
    sd = np.linspace(1e-3, 1.0, model.ned_layout.size)
    model.set_from_ned(nav, np.diag(sd ** 2))
    np.testing.assert_allclose(model.nav_ned(), nav, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.sqrt(np.diag(model.P_ned)), sd, rtol=1e-9)
    np.testing.assert_allclose(model.sd0[-3:], sd[-3:], rtol=1e-12)


def test_filter_settings_are_si_at_load():
    raw = load_config()["filter"]
    st = FilterSettings.from_config(None)
    assert st.error_model == raw["model"] and st.state_set == raw["state_set"]
    assert st.alignment.in_motion_heading_sd_rad == raw["alignment"]["in_motion_heading_sd_deg"] * DEG_TO_RAD
    assert st.robust.att_sd_max_rad == raw["robust"]["att_sd_max_deg"] * DEG_TO_RAD
    assert st.init_truth.att_sd_rad == raw["init_truth"]["att_sd_deg"] * DEG_TO_RAD
    assert st.prior.gyro_bias_sd_rps == raw["prior"]["gyro_bias_sd_dph"] * DPH_TO_RPS
    assert st.prior.accel_bias_sd_mps2 == raw["prior"]["accel_bias_sd_mg"] * MG_TO_MPS2
    with pytest.raises(dataclasses.FrozenInstanceError):
        st.alignment.zupt_sd_mps = 1.0  # type: ignore[misc]
    drift = drift_vector(st.drift)
    assert drift.shape == (MODEL_SIZE,)
    assert drift[MD_Q_ARW] == st.drift.gyro_arw_rad_rts ** 2
    assert drift[MD_BETA_G] == st.drift.gyro_bias_beta_per_s
    # (deg/h)/sqrt(h) -> (rad/s)/sqrt(s), squared: the PSD of the gyro bias random walk
    diffusion = raw["drift_model"]["gyro_bias_diffusion_dph_per_rth"]
    assert drift[MD_Q_BG] == pytest.approx((diffusion * DPH_TO_RPS / 60.0) ** 2, rel=1e-15)


def test_filter_section_is_validated_at_load():
    with pytest.raises(Bins500Error, match="unknown key 'filter.alignment.zupt_sd'"):
        FilterSettings.from_config({"filter": {"alignment": {"zupt_sd": 0.1}}})
    st = FilterSettings.from_config({"filter": {"output_rate_hz": 5}, "strapdown": {"method": "rate"}})
    assert st.output_rate_hz == 5.0 and st.strapdown_method == "rate"
