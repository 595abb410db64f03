"""Hardware mode end to end: the engine's worker on the real drivers (dynamixel-sdk, pyserial)
against the emulated rig (plant behind the XM430 and sensor-board emulators, another process);
the passive position protocol runs, then the servo cable is pulled mid-run."""

from __future__ import annotations

import numpy as np
import pytest

from devices.dxl.emulator import FaultCommand
from experiments.hardware_passive import T_ON, _rig_run, _scenario
from tawe_engine.states import EngineState

pytestmark = pytest.mark.realtime  # the emulated rig and the worker on the wall clock


def test_the_protocol_runs_on_the_rig_and_a_pulled_cable_reaches_the_safe_state() -> None:
    sc = _scenario(60.0)  # the rig's limits: experiments.hardware_passive.RIG_OVERRUN_LIMIT
    r = _rig_run(sc, T_ON + 5.0, arm=True, fault_at=T_ON + 3.0)
    tel = r["telemetry"]
    st = tel["engine_state"]
    run = st == EngineState.RUNNING.value
    assert run.sum() > 250  # > 1 s running on the wall clock
    # while running the goal positions were written and the servos' currents stayed in their limits
    assert np.all(np.isfinite(tel["servo_goal_rad"][run]))
    cur = np.abs(tel["servo_current_a"][run])
    assert np.nanmax(cur[:, 0]) <= 0.2 + 0.003 and np.nanmax(cur[:, 1]) <= 0.15 + 0.003  # limits ± one 2.69 mA unit
    assert np.all(np.diff(tel["frame_seq"][run]) >= 0) and tel["frame_seq"][run][-1] > tel["frame_seq"][run][0] + 200
    # the rig's servos moved the joints the goals asked for (the trace is the plant's truth)
    assert np.abs(r["trace"]["u_servo_nm"]).max() > 0.01
    # the cable: the engine latched ESTOP with a device or frame fault, soon after the pty closed
    trips = [e for e in r["events"] if e["kind"] == "trip"]
    # (or, when the bus misses come first, the supervisor's "no current reading" with torque on)
    assert trips and trips[0]["cause"] in ("device", "corrupt_frame", "current_unknown"), r["events"]
    assert st[-1] == EngineState.ESTOP.value
    assert r["fault_to_estop_s"] is not None and r["fault_to_estop_s"] < 0.5


def _first_trip(r: dict[str, object]) -> dict[str, object]:
    trips = [e for e in r["events"] if e["kind"] == "trip"]  # type: ignore[attr-defined]
    assert trips, f"no trip; events: {r['events']}"
    return dict(trips[0])


def _trip_is(r: dict[str, object], cause: str) -> dict[str, object]:
    trip = _first_trip(r)
    assert trip["cause"] == cause, f"first trip {trip}, expected {cause}; events: {r['events']}"
    return trip


def test_a_stalled_sensor_stream_with_torque_on_trips_within_stale_frame_cycles() -> None:
    sc = _scenario(60.0)
    r = _rig_run(sc, T_ON + 4.0, arm=True, fault_at=T_ON + 2.0, fault=FaultCommand("stall_board"))
    trip = _trip_is(r, "stale_frame")
    n = sc["safety"]["stale_frame_cycles"]
    assert trip["values"]["cycles_without_frame"] == float(n)  # type: ignore[index]
    assert trip["values"]["from"] == "running"  # type: ignore[index]


def test_a_servo_hardware_error_trips_from_its_alert_bit() -> None:
    """The overload bit raised on servo 1 reaches the engine through the feedback's alert bit
    (the every-25th-cycle status read would take up to 100 ms)."""
    sc = _scenario(60.0)
    r = _rig_run(sc, T_ON + 4.0, arm=True, fault_at=T_ON + 2.0, fault=FaultCommand("hw_error", dxl_id=1, bit=5))
    trip = _trip_is(r, "hardware_error")
    assert trip["values"]["bits"] == float(1 << 5)  # type: ignore[index]
    assert r["fault_to_estop_s"] is not None
