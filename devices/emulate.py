"""Emulators in their own processes (tawe_engine.runtime.processes): each opens its pty, reports the slave path
through its pipe, then serves until told to stop. ``emulated_servos`` / ``emulated_board`` are
context managers for tests and ``tawe devices selftest --emulate``."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

from devices.dxl.emulator import EmulatedServo, FaultCommand, ServoBusEmulator, serve
from devices.pty import open_pty
from devices.sensor_emulator import serve_board
from tawe_engine.runtime.processes import process_context
from tawe_engine.runtime.scheduling import Scheduling, apply_scheduling

__all__ = ["EMULATOR_RT_PRIORITY", "Emulator", "emulated_board", "emulated_servos", "hardware_like_scheduling"]

# The emulators stand for hardware, which never waits for a scheduler: they run SCHED_FIFO at this
# priority where permitted (below the engine's worker, 80, and its heartbeat relay, 70; above
# every normal process) on the first core (the worker has the last), so that load on the machine
# does not show up as a slow servo or a late sensor frame. A spinning emulator (``spin=True``)
# stays under the default scheduler: at real time it would take its core from everything else.
EMULATOR_RT_PRIORITY = 60


def hardware_like_scheduling() -> Scheduling:
    """SCHED_FIFO at EMULATOR_RT_PRIORITY on the first core, where permitted."""
    return apply_scheduling(fifo_priority=EMULATOR_RT_PRIORITY, cpu=min(os.sched_getaffinity(0)))


def _servo_main(conn: Connection, ids: tuple[int, ...], model: int, wire_baud: float, spin: bool) -> None:
    if not spin:
        hardware_like_scheduling()
    master, slave, path = open_pty()
    conn.send(("ready", path))
    try:
        serve(master, ServoBusEmulator([EmulatedServo(i, model) for i in ids], wire_baud=wire_baud), conn, spin=spin)
    finally:
        os.close(slave)


def _board_main(conn: Connection, rate_hz: float) -> None:
    hardware_like_scheduling()
    master, slave, path = open_pty()
    conn.send(("ready", path))
    try:
        serve_board(master, control=conn, rate_hz=rate_hz)
    finally:
        os.close(slave)


@dataclass
class Emulator:
    path: str
    conn: Connection
    process: Any

    def fault(self, cmd: FaultCommand) -> None:
        """Inject a fault (waits for the emulator's acknowledgement, except for disconnect)."""
        self.conn.send(cmd)
        if cmd.kind != "disconnect":
            if not self.conn.poll(2.0):
                raise TimeoutError("emulator did not acknowledge the fault")
            self.conn.recv()


@contextmanager
def _run(target: Any, args: tuple[Any, ...]) -> Iterator[Emulator]:
    ctx = process_context("devices.emulate")
    parent, child = ctx.Pipe()
    p = ctx.Process(target=target, args=(child, *args), daemon=True)
    p.start()
    child.close()
    if not parent.poll(30.0):
        p.terminate()
        raise TimeoutError("emulator did not start")
    _, path = parent.recv()
    try:
        yield Emulator(path, parent, p)
    finally:
        try:
            parent.send("stop")
        except (BrokenPipeError, OSError):
            pass
        p.join(2.0)
        if p.is_alive():
            p.terminate()
            p.join(1.0)


def emulated_servos(ids: tuple[int, ...] = (1, 2), *, model: int = 1020, wire_baud: float = 1e6, spin: bool = False) -> Any:
    """Two XM430-W350 by default, 1 Mbps wire time; ``spin`` answers without sleeping (costs a core)."""
    return _run(_servo_main, (ids, model, wire_baud, spin))


def emulated_board(rate_hz: float = 250.0) -> Any:
    return _run(_board_main, (rate_hz,))
