"""Real-time scheduling of the engine's processes (tawe_engine.runtime.scheduling): SCHED_FIFO
and locked memory where the kernel permits them, the default scheduler and a warning where not.
Each case runs in a child process, so the test process keeps its own scheduling."""

from __future__ import annotations

import multiprocessing as mp
import os
from multiprocessing.connection import Connection

import pytest

from tawe_engine.runtime.scheduling import Scheduling, apply_scheduling, current_scheduling


def _apply(conn: Connection, priority: int, lock: bool, drop_root: bool) -> None:
    if drop_root:  # an ordinary user: no CAP_SYS_NICE, RLIMIT_RTPRIO 0 (the default)
        import resource

        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        resource.setrlimit(resource.RLIMIT_MEMLOCK, (64 * 1024, 64 * 1024))
        os.setgid(65534)
        os.setuid(65534)
    s = apply_scheduling(fifo_priority=priority, cpu=-1, lock_memory=lock)
    kernel = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, sorted(os.sched_getaffinity(0)))
    conn.send((s, kernel))


def _in_child(priority: int, lock: bool = True, drop_root: bool = False) -> tuple[Scheduling, tuple[int, int, list[int]]]:
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    p = ctx.Process(target=_apply, args=(child, priority, lock, drop_root))
    p.start()
    child.close()
    assert parent.poll(60.0), "the child did not report"
    out = parent.recv()
    p.join(5.0)
    return out  # type: ignore[no-any-return]


def test_the_report_is_what_the_kernel_says_and_a_refusal_is_a_warning() -> None:
    s, (policy, prio, cpus) = _in_child(42)
    assert s.cpus == tuple(cpus) and len(cpus) == 1 and cpus[0] == max(os.sched_getaffinity(0))
    if s.realtime:  # permitted here (root, or an rtprio grant)
        assert (s.scheduler, s.priority) == ("fifo", 42) and (policy, prio) == (os.SCHED_FIFO, 42)
        assert not any("SCHED_FIFO" in w for w in s.warnings)
    else:
        # refused: the policy it inherited (the default scheduler; SCHED_IDLE in make test's background passes)
        assert policy == os.sched_getscheduler(0) and s.scheduler == current_scheduling().scheduler and s.priority == 0
        assert any(w.startswith("SCHED_FIFO 42 not permitted") for w in s.warnings)
    assert s.memory_locked != any(w.startswith("memory not locked") for w in s.warnings)
    assert s.as_dict()["scheduler"] == s.scheduler and s.as_dict()["warnings"] == list(s.warnings)


@pytest.mark.skipif(os.geteuid() != 0, reason="dropping to an ordinary user needs root; the test above covers a refusal there")
def test_an_ordinary_user_gets_the_default_scheduler_and_says_why() -> None:
    s, (policy, prio, _) = _in_child(80, drop_root=True)
    assert not s.realtime and policy == os.sched_getscheduler(0) and prio == 0
    assert any(w.startswith("SCHED_FIFO 80 not permitted") for w in s.warnings)
    assert not s.memory_locked and any(w.startswith("memory not locked: RLIMIT_MEMLOCK") for w in s.warnings)


def test_a_priority_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError, match=r"1\.\.99"):
        apply_scheduling(fifo_priority=0)
    with pytest.raises(ValueError, match=r"1\.\.99"):
        apply_scheduling(fifo_priority=100)
    here = current_scheduling()
    assert here.scheduler in ("other", "fifo", "rr", "batch", "idle") and here.cpus
