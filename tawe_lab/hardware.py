"""Hardware mode: the engine on the real devices (devices.hardware) — or on the emulated rig
(tawe_lab.rig), which speaks the same bytes.

:func:`hardware_engine` is the picklable set-up for :class:`~tawe_engine.runtime.worker.EngineWorker`;
:func:`warm_up_engine` is its warm-up: the worker's warm-up arms and runs a throwaway engine to
compile every kernel, which must never be the real exoskeleton, so it is the same pipeline on
the simulated plant.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from devices.hardware import make_hardware
from tawe_engine.pipeline import Pipeline
from tawe_engine.runtime.engine import Engine
from tawe_engine.runtime.worker import EngineWorker, WorkerConfig
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import engine_for_scenario, pipeline_config, servo_current_limits, servo_mode

__all__ = ["hardware_engine", "hardware_worker_factory", "warm_up_engine"]


def hardware_engine(
    scenario: dict[str, Any], servo_port: str, board_port: str, latency_ms: float = 1.0, watchdog_s: float = 0.1
) -> Engine:
    """The scenario's pipeline (controller, estimation, safety) on the servo bus and sensor board."""
    sc = parse_scenario(scenario)
    sensors, servos = make_hardware(
        servo_port,
        board_port,
        servo_mode=servo_mode(sc),
        current_limit_a=servo_current_limits(sc),  # type: ignore[arg-type]
        latency_ms=latency_ms,
        watchdog_s=watchdog_s,
    )
    return Engine(Pipeline(pipeline_config(sc)), sensors, servos)


def warm_up_engine(scenario: dict[str, Any]) -> Engine:
    return engine_for_scenario(scenario)


def hardware_worker_factory(
    servo_port: str, board_port: str, *, config: WorkerConfig | None = None, watchdog_s: float = 0.1
) -> Callable[[dict[str, Any]], EngineWorker]:
    """The service's worker factory in hardware mode (``tawe serve --hardware SERVO,BOARD``):
    every run's engine on these two ports, warmed up on the simulated plant."""

    def make(scenario: dict[str, Any]) -> EngineWorker:
        return EngineWorker(
            functools.partial(hardware_engine, scenario, servo_port, board_port, watchdog_s=watchdog_s),
            config or WorkerConfig(),
            warm_up=functools.partial(warm_up_engine, scenario),
        )

    return make
