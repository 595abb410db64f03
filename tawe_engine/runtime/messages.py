"""The messages between the engine worker and its parent, one frozen dataclass each (on the
worker's duplex pipe; the heartbeat relay sends :class:`Heartbeat` on a pipe of its own).

Parent → worker (:data:`ToWorker`): :class:`Command`, :class:`Estop`, :class:`Parameters`,
:class:`Marker`, :class:`StatsRequest`, :class:`Shutdown` (each with the id its answer carries)
and :class:`Heartbeat`. Worker → parent (:data:`FromWorker`): :class:`Ready` once, then
:class:`Reply` (one per request but a stats request), :class:`Stats` (the answer to a
:class:`StatsRequest`, ``id`` 0 for the periodic report), :class:`Events`, :class:`Tripped`
(the cycle that switched torque off for a safety trip or an e-stop: its cause, with the
instant), :class:`Stopped` (the loop ended and the devices are shut down) or :class:`Fatal`.
Telemetry never goes through the pipe (tawe_engine.runtime.ring).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "Command",
    "Estop",
    "Events",
    "Fatal",
    "FromWorker",
    "Heartbeat",
    "Marker",
    "Parameters",
    "Ready",
    "Reply",
    "Request",
    "Shutdown",
    "Stats",
    "StatsRequest",
    "Stopped",
    "ToWorker",
    "Tripped",
]


# --------------------------------------------------------------------------- parent -> worker


@dataclass(frozen=True, slots=True)
class Command:
    """arm | disarm | start | stop | clear_estop, by whom."""

    id: int
    name: str
    by: str = "operator"


@dataclass(frozen=True, slots=True)
class Estop:
    """Trip at once (answered after the cycle that switched torque off)."""

    id: int
    reason: str = "operator"


@dataclass(frozen=True, slots=True)
class Parameters:
    """``{"controller.k_chi": [..], ...}``, applied atomically or refused whole."""

    id: int
    changes: dict[str, Any]


@dataclass(frozen=True, slots=True)
class Marker:
    id: int
    label: str


@dataclass(frozen=True, slots=True)
class StatsRequest:
    id: int


@dataclass(frozen=True, slots=True)
class Shutdown:
    """End the loop, torque off and devices shut down."""

    id: int


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """The parent (or its relay) is alive."""


Request = Command | Estop | Parameters | Marker | StatsRequest | Shutdown  # each answered (by a Reply or Stats)
ToWorker = Request | Heartbeat


# --------------------------------------------------------------------------- worker -> parent


@dataclass(frozen=True, slots=True)
class Ready:
    """The engine is built and the loop starts: the telemetry ring's name, the layout's
    signature and the scheduling in effect (tawe_engine.runtime.scheduling.Scheduling.as_dict)."""

    ring: str
    signature: str
    scheduling: dict[str, Any]


@dataclass(frozen=True, slots=True)
class Reply:
    """The answer to request ``id``: ``ok`` with ``value`` (``{"state", "cycle"}``, for an
    e-stop also ``"safe_epoch"``), or not ``ok`` with the engine's reason in ``error``."""

    id: int
    ok: bool
    value: dict[str, Any] = field(default_factory=dict)
    error: str = ""


@dataclass(frozen=True, slots=True)
class Stats:
    """Timing counters and the engine's state (``id`` 0: the periodic report)."""

    id: int
    stats: dict[str, Any]


@dataclass(frozen=True, slots=True)
class Events:
    """Engine events since the last report (``tawe_engine.pipeline.Event.as_dict``)."""

    events: list[dict[str, Any]]


@dataclass(frozen=True, slots=True)
class Tripped:
    """The pipeline tripped on cycle ``cycle``: ``cause`` (estop, heartbeat, overrun, a limit
    ...), ``reason`` (the trip's reason value, when it has one) and ``safe_epoch``, the end of
    that cycle on the wall clock (torque off)."""

    cycle: int
    cause: str
    reason: str
    safe_epoch: float


@dataclass(frozen=True, slots=True)
class Stopped:
    """The loop ended and the devices are shut down: the final timing counters."""

    stats: dict[str, Any]


@dataclass(frozen=True, slots=True)
class Fatal:
    """The worker failed: the traceback."""

    traceback: str


FromWorker = Ready | Reply | Stats | Events | Tripped | Stopped | Fatal
