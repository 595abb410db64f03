"""The tawe-control study's set-up (experiments.tawe_control): the scenarios it builds and its
divergence check on one short run."""

from __future__ import annotations

import numpy as np

from experiments import tawe_control as tc
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import build_simulation, device_params, pipeline_config


def test_the_wki_case_hides_the_true_straps_from_the_engine() -> None:
    sc = parse_scenario(tc._tracking_task(known=False, duration=10.0))
    sim = build_simulation(sc)
    cfg = pipeline_config(sim)
    nominal = device_params(sc)
    assert cfg.wki_adapt and cfg.trajectory is not None
    np.testing.assert_allclose(cfg.wki.d_a1_0, nominal.l11)  # the WKI starts at the published subject
    np.testing.assert_allclose(np.subtract(sim.plant.params.l11, nominal.l11), tc.STRAP_SHIFT_M[0])  # the truth differs
    assert cfg.params.l11 == nominal.l11  # and so does the controller's model


def test_the_known_case_gives_the_engine_the_truth() -> None:
    sc = parse_scenario(tc._tracking_task(known=True, duration=10.0))
    sim = build_simulation(sc)
    cfg = pipeline_config(sim)
    assert not cfg.wki_adapt
    np.testing.assert_allclose(cfg.wki.d_a1_0, sim.plant.params.l11)


def test_tremor_cases_differ_only_in_the_controller() -> None:
    off, pas, act = (tc._tremor_task("active_fixed.toml", active=a, duration=30.0) for a in (None, False, True))
    assert off["controller"]["kind"] == "off" and pas["controller"]["kind"] == act["controller"]["kind"] == "iorac"
    assert (pas["controller"]["active"], act["controller"]["active"]) == (False, True)
    assert off["tremor"] == pas["tremor"] == act["tremor"] and off["run"] == act["run"]


def test_metrics_flag_a_growing_error_as_divergence() -> None:
    t = np.arange(0, 50.0, 1 / tc.FS)
    n = t.size
    intended = np.zeros((n, 2))

    def out(err_amp: np.ndarray) -> dict[str, object]:
        true = intended + (err_amp * np.sin(2 * np.pi * 0.5 * t))[:, None]
        ch = {"t_s": t, "sim_rho_true_rad": true, "sim_rho_intended_rad": intended, "rho_rad": true,
              "u_out_nm": np.zeros((n, 2)), "p_hat_hand_mass_kg": np.zeros(n)}  # fmt: skip
        return {"channels": ch, "trips": [], "wall_s": 1.0}

    steady = tc._metrics(out(np.full(n, 0.01)), 1.0)
    growing = tc._metrics(out(0.01 * (1 + t / 10)), 1.0)
    assert not steady["diverged"] and abs(steady["drift_ratio"] - 1.0) < 0.01
    assert growing["diverged"] and growing["drift_ratio"] > 1.5
    np.testing.assert_allclose(steady["tracking_rms_rad"]["wfe"], 0.01 / np.sqrt(2), rtol=1e-3)
