"""Hardware mode: the engine on the real devices (devices.hardware) — or on the emulated rig
(tawe_lab.rig), which speaks the same bytes.

:func:`hardware_engine` is the picklable set-up for :class:`~tawe_engine.runtime.worker.EngineWorker`;
:func:`warm_up_engine` is its warm-up: the worker's warm-up arms and runs a throwaway engine to
compile every kernel, which must never be the real exoskeleton, so it is the same pipeline on
the simulated plant.
"""

from __future__ import annotations

from typing import Any

from devices.hardware import make_hardware
from tawe_engine.pipeline import Pipeline
from tawe_engine.runtime.engine import Engine
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import engine_for_scenario, pipeline_config

__all__ = ["hardware_engine", "warm_up_engine"]


def hardware_engine(scenario: dict[str, Any], servo_port: str, board_port: str) -> Engine:
    """The scenario's pipeline (controller, estimation, safety) on the servo bus and sensor board."""
    sc = parse_scenario(scenario)
    sensors, servos = make_hardware(servo_port, board_port)
    return Engine(Pipeline(pipeline_config(sc)), sensors, servos)


def warm_up_engine(scenario: dict[str, Any]) -> Engine:
    return engine_for_scenario(scenario)
