"""The engine worker process on the wall clock: commands, e-stop timing, watchdogs, failing
safe when the parent dies (tawe_engine.runtime.worker)."""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tawe_engine.runtime.ring import TelemetryRing
from tawe_engine.runtime.worker import EngineWorker, HandleState, WorkerConfig, WorkerError, timing_summary
from tawe_engine.states import EngineState
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.sim import engine_for_scenario

pytestmark = pytest.mark.realtime  # the worker on the wall clock

ROOT = Path(__file__).resolve().parents[3]
SL = TELEMETRY.slices
SCENARIO: dict[str, Any] = {
    "run": {"duration_s": 600.0, "seed": 1},
    "tremor": [{"dof": "wfe", "freq_hz": 5.0, "amplitude_nm": 0.1}],
    "controller": {"kind": "iorac", "exo_on_s": 0.5},
}


def worker(**cfg: Any) -> EngineWorker:
    w = EngineWorker(functools.partial(engine_for_scenario, SCENARIO), WorkerConfig(**cfg))
    w.start()
    return w


def rows_until(reader: Any, pred: Any, timeout_s: float) -> np.ndarray:
    t_end = time.monotonic() + timeout_s
    out = []
    while time.monotonic() < t_end:
        rows, _ = reader.read()
        if rows.size:
            out.append(rows)
            if pred(rows):
                break
        time.sleep(0.005)
    return np.vstack(out) if out else np.empty((0, TELEMETRY.width))


def wait_for_trip(w: EngineWorker, timeout_s: float = 3.0) -> list[dict[str, Any]]:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        trips = [e for e in w.events() if e["kind"] == "trip"]
        if trips:
            return trips
        time.sleep(0.05)
    return []


def test_commands_and_estop_act_on_the_next_cycle() -> None:
    w = worker()
    try:
        assert w.ring is not None
        rd = w.ring.reader(from_start=True)
        w.wait_until_healthy()  # a busy machine can overrun the first cycles (a fault while idle)
        assert w.command("arm")["state"] == "armed"
        assert w.command("start")["state"] == "running"
        # the loop runs SCHED_FIFO 80 on the last core, its relay 70, where permitted; else a warning says so
        sch, warned = w.scheduling, [e["values"]["message"] for e in w.events() if e["kind"] == "warning"]
        assert sch is not None and sch["cpus"] == [max(os.sched_getaffinity(0))]
        assert w.process is not None and w.relay is not None and w.process.pid is not None and w.relay.pid is not None
        if sch["scheduler"] == "fifo":
            assert sch["priority"] == 80 and os.sched_getscheduler(w.process.pid) == os.SCHED_FIFO
            assert os.sched_getscheduler(w.relay.pid) == os.SCHED_FIFO and os.sched_getparam(w.relay.pid).sched_priority == 70
            assert not [m for m in warned if "SCHED_FIFO" in m]
        else:
            assert sch["priority"] == 0 and [m for m in warned if m.startswith("SCHED_FIFO 80 not permitted")]
        assert sch["memory_locked"] != any(m.startswith("memory not locked") for m in warned)
        time.sleep(0.5)
        sent_at = time.time()
        rep = w.estop("test")
        # answered after the cycle that switched torque off, with that instant
        assert rep["state"] == "estop" and sent_at <= rep["safe_epoch"] <= time.time()
        rows = rows_until(rd, lambda r: r[-1, SL["cycle"]][0] > rep["cycle"] + 3, 2.0)
        cyc = rows[:, SL["cycle"]][:, 0]
        acting = rows[cyc == rep["cycle"]][0]  # the first cycle after the e-stop arrived
        before = rows[cyc == rep["cycle"] - 1][0]
        assert before[SL["engine_state"]][0] == EngineState.RUNNING.value
        assert acting[SL["engine_state"]][0] == EngineState.ESTOP.value and acting[SL["torque_enabled"]][0] == 0.0
        assert np.all(rows[cyc >= rep["cycle"]][:, SL["u_out_nm"]] == 0.0)
        with pytest.raises(WorkerError, match="cannot start while estop"):
            w.command("start")
        ev = wait_for_trip(w)
        assert any(e["cause"] == "estop" and e["values"]["reason"] == "test" for e in ev)
        assert w.tripped is not None and (w.tripped.cycle, w.tripped.cause, w.tripped.reason) == (rep["cycle"], "estop", "test")
        assert w.tripped.safe_epoch == rep["safe_epoch"]  # the instant the answer gave
        assert w.update_parameters({"controller.k_chi": [0.3, 0.3]})["state"] == "estop"
        with pytest.raises(WorkerError, match="unknown parameter"):
            w.update_parameters({"controller.nope": 1})
        st = w.stats()
        assert st["cycles"] > 100 and st["state"] == "estop" and st["deadline_misses"] <= st["cycles"]
        tim = timing_summary(rows)
        assert 0.0 < tim["compute_us_p50"] < 4000.0 and 3000.0 < tim["period_us_p50"] < 5000.0
        assert w.state is HandleState.READY
    finally:
        w.stop()
    assert not w.alive and w.state is HandleState.STOPPED


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_terminating_signal_switches_torque_off_and_ends_the_worker_cleanly(sig: signal.Signals) -> None:
    """SIGTERM (a service manager stopping it) or SIGINT (Ctrl-C in the service's terminal reaches
    the worker's process group too) while running: the next cycle trips with the signal's name and
    records torque off, then the worker reports its end and shuts its devices down."""
    w = worker()
    try:
        assert w.ring is not None and w.process is not None and w.process.pid is not None
        rd = w.ring.reader()
        w.wait_until_healthy()
        w.command("arm")
        w.command("start")
        rows_until(rd, lambda r: r[-1, SL["torque_enabled"]][0] == 1.0, 3.0)
        os.kill(w.process.pid, sig)
        assert w.stopped.wait(10.0), "the worker did not end"
        w.process.join(5.0)
        assert w.finished_cleanly and w.fatal is None and w.process.exitcode == 0 and w.state is HandleState.STOPPED
        # the trip came as a typed message on its own cycle, with the cause and the safe instant
        assert w.tripped is not None and (w.tripped.cause, w.tripped.reason) == (
            "estop",
            f"{sig.name} received by the engine worker",
        )
        trips = [e for e in w.events() if e["kind"] == "trip"]
        assert [(t["cause"], t["values"]["reason"]) for t in trips] == [("estop", f"{sig.name} received by the engine worker")]
        assert trips[0]["values"]["from"] == "running"
        rows, _ = w.ring.reader(from_start=True).read()  # the whole run (the ring outlives the worker here)
        last, before = rows[-1], rows[-2]  # its last cycle switched torque off; the one before drove
        assert before[SL["engine_state"]][0] == EngineState.RUNNING.value and before[SL["torque_enabled"]][0] == 1.0
        assert last[SL["engine_state"]][0] == EngineState.ESTOP.value and last[SL["torque_enabled"]][0] == 0.0
        assert np.all(last[SL["u_out_nm"]] == 0.0) and last[SL["cycle"]][0] == before[SL["cycle"]][0] + 1
        assert w.tripped.cycle == last[SL["cycle"]][0]
    finally:
        w.stop(close_ring=True)


def test_heartbeat_loss_reaches_the_safe_state_within_100_ms() -> None:
    w = worker()
    try:
        assert w.ring is not None
        w.wait_until_healthy()
        w.command("arm")
        w.command("start")
        rd = w.ring.reader()
        time.sleep(0.3)
        w.suspend_heartbeat()
        rows = rows_until(rd, lambda r: np.any(r[:, SL["engine_state"]][:, 0] == EngineState.ESTOP.value), 3.0)
        assert np.any(rows[:, SL["engine_state"]][:, 0] == EngineState.ESTOP.value)
        trip = wait_for_trip(w)[0]
        assert trip["cause"] == "heartbeat"
        limit = 0.1
        # tripped on the first cycle whose heartbeat age exceeded the 100 ms limit: one cycle
        # plus this VM's scheduling stalls (tens of ms at times, docs/engine.md) at most
        assert limit < trip["values"]["age_s"] <= limit + 0.004 + 0.05
    finally:
        w.stop()


def test_a_hung_service_is_caught_within_the_hang_timeout() -> None:
    """The service stops pinging (alive but stuck): the relay keeps the engine running for
    hang_timeout_s (1 s), then goes silent, and the engine trips 100 ms later."""
    w = worker()
    try:
        assert w.ring is not None
        w.wait_until_healthy()
        w.command("arm")
        w.command("start")
        rd = w.ring.reader()
        time.sleep(0.3)
        w._heartbeats_suspended = True  # the handle's thread stops: no pings, no direct heartbeats
        t0 = time.monotonic()
        rows = rows_until(rd, lambda r: np.any(r[:, SL["engine_state"]][:, 0] == EngineState.ESTOP.value), 5.0)
        dt = time.monotonic() - t0
        assert np.any(rows[:, SL["engine_state"]][:, 0] == EngineState.ESTOP.value)
        assert 0.9 < dt < 1.8, dt
        # the events reach this process with the worker's next flush (every stats interval)
        trips = wait_for_trip(w)
        assert trips and trips[0]["cause"] == "heartbeat"
        assert w.tripped is not None and w.tripped.cause == "heartbeat"
    finally:
        w.stop()


def test_engine_goes_safe_when_its_parent_is_killed() -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    parent = subprocess.Popen(
        [sys.executable, "-m", "tests.tawe_engine.runtime._parent"], cwd=ROOT, stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert parent.stdout is not None
        name, pid = parent.stdout.readline().split()
        ring = TelemetryRing(TELEMETRY.width, name=name)
        rd = ring.reader()
        rows = rows_until(rd, lambda r: r[-1, SL["engine_state"]][0] == EngineState.RUNNING.value, 3.0)
        assert rows[-1, SL["engine_state"]][0] == EngineState.RUNNING.value
        t_kill = time.monotonic()
        parent.send_signal(signal.SIGKILL)
        rows = rows_until(rd, lambda r: np.any(r[:, SL["engine_state"]][:, 0] == EngineState.ESTOP.value), 3.0)
        t_safe = time.monotonic() - t_kill
        st = rows[:, SL["engine_state"]][:, 0]
        assert np.any(st == EngineState.ESTOP.value), "the worker did not go safe"
        first = int(np.argmax(st == EngineState.ESTOP.value))
        assert rows[first, SL["torque_enabled"]][0] == 0.0
        print(f"safe {t_safe * 1e3:.1f} ms after SIGKILL")
        assert t_safe < 0.5
        ring.close()
        # and the orphaned worker ends by itself (after its grace period)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            try:
                os.kill(int(pid), 0)
            except ProcessLookupError:
                break
            time.sleep(0.1)
        else:
            os.kill(int(pid), signal.SIGKILL)
            pytest.fail("the orphaned worker did not exit")
    finally:
        parent.kill()
        parent.wait()


def test_a_killed_worker_is_killed_not_failed() -> None:
    w = worker()
    assert w.state is HandleState.READY
    w.kill()
    assert w.state is HandleState.KILLED and not w.alive and w.stopped.is_set()
    w.stop()  # nothing left to stop: a final state stays
    assert w.state is HandleState.KILLED


def test_a_failing_setup_is_reported_not_hung() -> None:
    bad = dict(SCENARIO, subject={"d_a1_m": [0.0, 0.45, 0.0]})  # the chain cannot close
    w = EngineWorker(functools.partial(engine_for_scenario, bad), WorkerConfig())
    with pytest.raises(WorkerError, match="cannot close the chain"):
        w.start(timeout_s=60)
    assert w.state is HandleState.FAILED and w.fatal is not None and "cannot close the chain" in w.fatal
    w.kill()
    assert w.state is HandleState.FAILED  # a final state stays


def test_raise_priority_sets_an_absolute_niceness_and_never_lowers_priority() -> None:
    """In a child process (the test's own priority stays): from niceness 5, asking for 7 changes
    nothing; asking for 2 sets 2 exactly (not 5 + 2) where the user may raise priority."""
    import resource

    code = (
        "import os; from tawe_engine.runtime.scheduling import raise_priority as r; "
        "os.setpriority(os.PRIO_PROCESS, 0, 5); a = r(7); p1 = os.getpriority(os.PRIO_PROCESS, 0); "
        "b = r(2); print(a, p1, b, os.getpriority(os.PRIO_PROCESS, 0))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[:2] == ["False", "5"]
    # root (CI, this VM), or a user whose RLIMIT_NICE allows niceness 2 (ceiling 20 - rlim)
    may_raise = os.geteuid() == 0 or 20 - resource.getrlimit(resource.RLIMIT_NICE)[0] <= 2
    assert out[2:] == (["True", "2"] if may_raise else ["False", "5"])
