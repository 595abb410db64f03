"""Replay (tawe_lab.replay): a recorded run's inputs through a new pipeline, open loop, give its
outputs again exactly; other parameters change what they should and nothing else."""

from __future__ import annotations

import numpy as np
import pytest

from tawe_engine.runtime.engine import run_headless
from tawe_engine.states import EngineState
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.example_scenarios import load_example
from tawe_lab.replay import COMPARED, chunked, replay
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import build_engine, build_simulation, schedule_for

SL = TELEMETRY.slices


@pytest.fixture(scope="module")
def recorded() -> tuple[dict[str, object], np.ndarray]:
    sc = load_example("active_fixed")
    sc["run"]["duration_s"] = 12.0
    p = parse_scenario(sc)
    sched = schedule_for(p)
    sched.setdefault(2200, []).append(("command", "estop"))  # an e-stop late in the run
    res = run_headless(build_engine(build_simulation(p)), 2500, schedule=sched)
    assert res.rows[-1, SL["engine_state"]][0] == EngineState.ESTOP.value
    return sc, res.rows


def test_the_same_parameters_give_the_same_outputs(recorded: tuple[dict[str, object], np.ndarray]) -> None:
    sc, rows = recorded
    got: list[np.ndarray] = []
    res = replay(sc, {}, chunked(rows, 300), on_rows=got.append)
    assert res.cycles == rows.shape[0] and res.within(1e-9)
    assert set(res.max_abs_diff) == set(COMPARED) and {"rho_rad", "u_out_nm", "y_vol_rad", "wki_xi_a1"} <= set(COMPARED)
    out = np.vstack(got)
    for name in COMPARED:  # bit for bit here (same machine, same code)
        np.testing.assert_array_equal(out[:, SL[name]], rows[:, SL[name]], err_msg=name)
    np.testing.assert_array_equal(out[:, SL["sim_rho_true_rad"]], rows[:, SL["sim_rho_true_rad"]])  # copied truth
    kinds = [(e["kind"], e["cause"]) for e in res.events]
    assert ("command", "arm") in kinds and ("command", "start") in kinds and ("trip", "estop") in kinds


def test_another_vme_changes_the_estimate_and_what_follows_it_only(recorded: tuple[dict[str, object], np.ndarray]) -> None:
    sc, rows = recorded
    res = replay(sc, {"vme.kind": "iir"}, chunked(rows))
    d = res.max_abs_diff
    for same in ("rho_rad", "rho_dot_rad_s", "wki_xi_a1", "wki_d_a1_m", "g_dir", "engine_state"):
        assert d[same] == 0.0, same  # the inputs and the WKI do not depend on the VME
    for moved in ("y_vol_rad", "r_rad", "u_cmd_nm", "u_out_nm"):
        assert d[moved] > 1e-4, moved
    assert not res.within(1e-9)
