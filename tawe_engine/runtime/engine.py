"""The engine: one pipeline wired to a sensor source, a servo sink and (in simulation) a plant.

:meth:`Engine.step` is the one cycle every mode runs — the wall-clock worker
(:mod:`tawe_engine.runtime.worker`), the lock-step headless loop (:func:`run_headless`) and
replay — so the modes cannot drift apart:

    read frame -> Pipeline.cycle -> servo lifecycle follows the engine state
    (torque enabled ⇔ ARMED/RUNNING) -> write -> [sim: truth channels, plant.advance()]

Device faults raised by a driver become a ``device`` trip (torque off), never an exception out
of the loop (DESIGN.md §4).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import TaweError
from tawe_engine.io import ActuatorSink, DeviceState, SensorFrame, SensorSource, TelemetrySink
from tawe_engine.pipeline import Pipeline
from tawe_engine.safety import Event
from tawe_engine.telemetry import TELEMETRY

__all__ = ["Engine", "HeadlessResult", "SimulatedPlant", "run_headless"]

Array = NDArray[np.float64]


class SimulatedPlant(Protocol):
    """What a simulated device adds: time advances only when asked, and the truth is known."""

    def advance(self) -> None: ...
    def truth(self, out: dict[str, Array]) -> None: ...


class Engine:
    def __init__(
        self,
        pipeline: Pipeline,
        sensors: SensorSource,
        servos: ActuatorSink,
        *,
        plant: SimulatedPlant | None = None,
        telemetry: TelemetrySink | None = None,
    ) -> None:
        self.pipeline = pipeline
        self.sensors = sensors
        self.servos = servos
        self.plant = plant
        self.telemetry = telemetry
        self.frame = SensorFrame()
        self.row = pipeline.row
        sl = TELEMETRY.slices
        self._truth = {k: self.row[sl[k]] for k in sl if k.startswith("sim_")}
        self._sl = sl
        self.started = False
        self._last_read_error = ""

    def start(self) -> None:
        """Configure the devices: sensors readable, servos inactive (torque off)."""
        self.sensors.configure()
        self.servos.configure()
        self.started = True

    def shutdown(self) -> None:
        """Torque off and close — safe to call from any state, more than once."""
        for dev in (self.servos, self.sensors):
            try:
                if dev.state is DeviceState.ACTIVE:
                    dev.deactivate()
                if dev.state is not DeviceState.UNCONFIGURED:
                    dev.close()
            except TaweError:
                pass

    def step(self, period_s: float, heartbeat_age_s: float = 0.0, overrun_streak: int = 0, jitter_s: float = 0.0) -> Array:
        """One cycle; returns the telemetry row (a view, valid until the next step)."""
        t0 = time.perf_counter()
        pl = self.pipeline
        fr = self.frame
        try:
            new = self.sensors.read(fr)
            self._last_read_error = ""
        except TaweError as err:
            new, fr.valid = True, False
            if str(err) != self._last_read_error:  # one event per new error, not one per cycle
                pl.events.append(_device_event(pl.t, "sensors", err))
                self._last_read_error = str(err)
        u = pl.cycle(fr, new, period_s, heartbeat_age_s, overrun_streak)
        try:
            want = pl.torque_enabled
            st = self.servos.state
            if want and st is DeviceState.INACTIVE:
                self.servos.activate()
            elif not want and st is DeviceState.ACTIVE:
                self.servos.deactivate()
            if self.servos.state is DeviceState.ACTIVE:
                if pl.position_mode:
                    self.servos.write_position(pl.goal)
                else:
                    self.servos.write(u)
        except TaweError as err:
            pl.trip("device", {"device": "servos", "error": str(err)})
            try:
                if self.servos.state is DeviceState.ACTIVE:
                    self.servos.deactivate()
            except TaweError:
                pass
        row, sl = self.row, self._sl
        row[sl["compute_s"]] = time.perf_counter() - t0
        row[sl["period_s"]] = period_s
        row[sl["jitter_s"]] = jitter_s
        if self.plant is not None:
            self.plant.truth(self._truth)
            self.plant.advance()
        if self.telemetry is not None:
            self.telemetry.publish(row)
        return row


def _device_event(t: float, device: str, err: Exception) -> Event:
    return Event(t, "device", "read_error", {"device": device, "error": str(err)})


@dataclass
class HeadlessResult:
    rows: Array  # (n, TELEMETRY.width)
    events: list[dict[str, object]]
    wall_s: float

    def channels(self) -> dict[str, Array]:
        return TELEMETRY.unpack(self.rows)


def run_headless(
    engine: Engine,
    n_cycles: int,
    *,
    schedule: Mapping[int, Iterable[tuple[str, object]]] | None = None,
    progress: Callable[[float, float], None] | None = None,
) -> HeadlessResult:
    """Lock-step, no sleeping: every cycle sees exactly the nominal period. ``schedule`` maps a
    cycle index to actions applied before that cycle: ("command", name) | ("parameters", dict) |
    ("marker", label)."""
    pl = engine.pipeline
    rows = np.empty((n_cycles, TELEMETRY.width))
    sched = schedule or {}
    every = max(1, n_cycles // 200)
    if not engine.started:
        engine.start()
    t0 = time.perf_counter()
    try:
        for k in range(n_cycles):
            for kind, arg in sched.get(k, ()):
                if kind == "command":
                    pl.command(str(arg), cause="schedule")
                elif kind == "parameters":
                    pl.update_parameters(arg)  # type: ignore[arg-type]
                else:
                    pl.marker(str(arg))
            rows[k] = engine.step(pl.dt)
            if progress is not None and (k + 1) % every == 0:
                progress((k + 1) * pl.dt, n_cycles * pl.dt)
    finally:
        engine.shutdown()
    wall = time.perf_counter() - t0
    return HeadlessResult(rows=rows, events=[e.as_dict() for e in pl.events], wall_s=wall)
