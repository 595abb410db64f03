"""A stand-in for the lab service in the SIGKILL test: starts a worker, arms it, prints the
ring name and the worker's pid, then waits to be killed."""

from __future__ import annotations

import functools
import sys
import time

from tawe_engine.runtime.worker import EngineWorker, WorkerConfig
from tawe_lab.sim import engine_for_scenario
from tests.tawe_engine.runtime.test_worker import SCENARIO

if __name__ == "__main__":
    w = EngineWorker(functools.partial(engine_for_scenario, SCENARIO), WorkerConfig())
    w.start()
    w.wait_until_healthy()
    w.command("arm")
    w.command("start")
    assert w.ring is not None and w.process is not None
    sys.stdout.write(f"{w.ring.name} {w.process.pid}\n")
    sys.stdout.flush()
    time.sleep(600)
