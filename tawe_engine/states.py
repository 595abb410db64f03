"""Explicit state machines (house style: allowed transitions, not flags).

The engine's own state (what the safety supervisor acts on)::

    IDLE --arm--> ARMED --start--> RUNNING --stop--> IDLE
    ARMED --disarm--> IDLE
    IDLE | ARMED | RUNNING --estop / any safety trip--> ESTOP (latched)
    ESTOP --clear_estop--> IDLE

Torque is enabled only in ARMED (output held at zero) and RUNNING (controller output ramped
in over SafetyLimits.ramp_s). The run lifecycle of DESIGN.md §7 (created → armed → running →
stopped / completed / aborted / failed) is a second instance of :class:`StateMachine`, kept by
the service.
"""

from __future__ import annotations

from enum import Enum
from typing import Generic, TypeVar

from tawe_engine.errors import TaweError

__all__ = ["ENGINE_TRANSITIONS", "EngineState", "IllegalTransition", "StateMachine"]

S = TypeVar("S", bound=Enum)


class IllegalTransition(TaweError, ValueError):
    """A command is not allowed in the current state; the message says which are."""


class EngineState(Enum):
    IDLE = 0
    ARMED = 1
    RUNNING = 2
    ESTOP = 3

    @property
    def torque_enabled(self) -> bool:
        return self in (EngineState.ARMED, EngineState.RUNNING)


ENGINE_TRANSITIONS: dict[str, dict[EngineState, EngineState]] = {
    "arm": {EngineState.IDLE: EngineState.ARMED},
    "disarm": {EngineState.ARMED: EngineState.IDLE},
    "start": {EngineState.ARMED: EngineState.RUNNING},
    "stop": {EngineState.RUNNING: EngineState.IDLE, EngineState.ARMED: EngineState.IDLE},
    "estop": {s: EngineState.ESTOP for s in EngineState},
    "clear_estop": {EngineState.ESTOP: EngineState.IDLE},
}


class StateMachine(Generic[S]):
    """``fire(event)`` moves along the table or raises :class:`IllegalTransition`."""

    def __init__(self, initial: S, table: dict[str, dict[S, S]], name: str = "state") -> None:
        self.state = initial
        self.table = table
        self.name = name

    def allowed(self, event: str) -> bool:
        return self.state in self.table.get(event, {})

    def fire(self, event: str) -> S:
        moves = self.table.get(event)
        if moves is None:
            raise IllegalTransition(f"unknown {self.name} command {event!r}; known: {', '.join(self.table)}")
        if self.state not in moves:
            ok = [e for e, m in self.table.items() if self.state in m]
            raise IllegalTransition(f"cannot {event} while {self.state.name.lower()}; allowed now: {', '.join(ok) or 'nothing'}")
        self.state = moves[self.state]
        return self.state
