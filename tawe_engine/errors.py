"""One error hierarchy for the whole project (DESIGN.md §4).

Every error subclasses a builtin so that callers who only know Python's own exceptions still
catch them. Inside the 250 Hz loop faults become status values; these exceptions are for
configuration time and for the edges (CLI, API).
"""

from __future__ import annotations

__all__ = [
    "ClosureError",
    "ConfigError",
    "DeviceFault",
    "GeometryError",
    "SimulationError",
    "TaweError",
]


class TaweError(Exception):
    """Base class of every error raised by TAWE Lab code."""


class ConfigError(TaweError, ValueError):
    """A parameter, scenario field or argument is invalid.

    ``field`` names the offending field (dotted path) so messages can point at it.
    """

    def __init__(self, message: str, *, field: str | None = None) -> None:
        self.field = field
        self.message = message  # without the field (an API names the field apart)
        super().__init__(f"{field}: {message}" if field else message)


class GeometryError(TaweError, ValueError):
    """A geometric quantity is degenerate (zero quaternion, non-orthogonal matrix, ...)."""


class ClosureError(TaweError, ValueError):
    """The closed kinematic chain cannot be closed at the requested wrist state."""

    def __init__(self, message: str, *, state: dict[str, float] | None = None) -> None:
        self.state = state or {}
        detail = ", ".join(f"{k}={v:.4g}" for k, v in self.state.items())
        super().__init__(f"{message} ({detail})" if detail else message)


class DeviceFault(TaweError, RuntimeError):
    """A device reported or caused a fault."""


class SimulationError(TaweError, RuntimeError):
    """The simulation left its valid domain (NaN, constraint blow-up, ...)."""
