"""Replay of a recorded run (issue #22): the inputs the pipeline saw, fed through a new pipeline,
open loop — no plant, no devices — with the run's parameters or others.

What a run records is enough to replay it: every telemetry row holds the sensor frame of its
cycle (``frame_seq``, ``encoders_rad``, ``gyro_rad_s``, ``accel_m_s2``, ``servo_current_a``),
the measured period the cycle used for ẏ (``period_s``), and the engine state after the cycle.
Before cycle k the replay brings its pipeline to the state the recording shows at k (arm, start,
an e-stop), so commands land on the cycle they landed on. A frame counts as new when its
sequence number moved. What is not in a row and so not replayed: an invalid frame's flag (every
recorded frame is taken as valid), the heartbeat's age and the overrun streak (0: timing trips
cannot happen open loop), and parameter changes made while the run was live (their values are
recorded as text only; :func:`replay` counts them in ``live_parameter_changes``).

The simulation's truth channels (``sim_*``) are copied from the recording (there is no plant),
so a replay can be overlaid on its original. ``max_abs_diff`` compares every computed channel
with the recording (NaN = NaN); with the run's own parameters it is 0 up to floating point.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tawe_engine.io import SensorFrame
from tawe_engine.pipeline import Pipeline
from tawe_engine.states import EngineState
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import build_simulation, pipeline_config

__all__ = ["COMPARED", "ReplayResult", "replay"]

Array = NDArray[np.float64]
SL = TELEMETRY.slices
# what the pipeline computes from its inputs (compared with the recording)
_INPUTS = ("t_s", "cycle", "frame_seq", "encoders_rad", "gyro_rad_s", "accel_m_s2", "servo_current_a")
_COPIED = ("period_s", "compute_s", "jitter_s", *(c.name for c in TELEMETRY.channels if c.name.startswith("sim_")))
COMPARED = tuple(c.name for c in TELEMETRY.channels if c.name not in _INPUTS and c.name not in _COPIED)


@dataclass
class ReplayResult:
    cycles: int = 0
    max_abs_diff: dict[str, float] = field(default_factory=lambda: dict.fromkeys(COMPARED, 0.0))
    events: list[dict[str, Any]] = field(default_factory=list)
    live_parameter_changes: int = 0

    def within(self, tol: float) -> bool:
        return all(v <= tol for v in self.max_abs_diff.values())


def replay(
    scenario: dict[str, Any],
    parameters: dict[str, Any],
    recorded: Iterable[Array],
    *,
    on_rows: Callable[[Array], None] | None = None,
    recorded_events: Iterable[dict[str, Any]] = (),
) -> ReplayResult:
    """Replay ``recorded`` (chunks of telemetry rows (n, width), in order) through a pipeline
    built from ``scenario`` with ``parameters`` applied before its first cycle (as the service
    applies a run's parameter set). ``on_rows(rows)`` receives the replayed rows chunk by chunk
    (the same shapes); memory holds one chunk."""
    sc = parse_scenario(scenario)
    pipe = Pipeline(pipeline_config(build_simulation(sc)))
    if parameters:
        pipe.update_parameters(dict(parameters))
    out = ReplayResult(live_parameter_changes=sum(1 for e in recorded_events if e.get("kind") == "parameters"))
    frame = SensorFrame()
    frame.valid = True
    last_seq: float | None = None
    for chunk in recorded:
        rows = np.empty_like(chunk)
        for k in range(chunk.shape[0]):
            rec = chunk[k]
            _follow(pipe, EngineState(int(rec[SL["engine_state"]][0])))
            seq = float(rec[SL["frame_seq"]][0])
            new = last_seq is None or seq != last_seq
            last_seq = seq
            frame.seq = int(seq)
            frame.encoders_rad[:] = rec[SL["encoders_rad"]]
            frame.gyro_rad_s[:] = rec[SL["gyro_rad_s"]]
            frame.accel_m_s2[:] = rec[SL["accel_m_s2"]]
            frame.servo_current_a[:] = rec[SL["servo_current_a"]]
            pipe.cycle(frame, new, float(rec[SL["period_s"]][0]))
            row = rows[k]
            row[:] = pipe.row
            for name in _COPIED:
                row[SL[name]] = rec[SL[name]]
        for name in COMPARED:
            a, b = rows[:, SL[name]], chunk[:, SL[name]]
            d = np.abs(a - b)
            same_nan = np.isnan(a) & np.isnan(b)
            d = np.where(same_nan, 0.0, d)
            d = np.where(np.isnan(d), np.inf, d)  # NaN on one side only
            if d.size:
                out.max_abs_diff[name] = max(out.max_abs_diff[name], float(d.max()))
        out.cycles += chunk.shape[0]
        if on_rows is not None:
            on_rows(rows)
    out.events = [e.as_dict() for e in pipe.events]
    return out


def _follow(pipe: Pipeline, want: EngineState) -> None:
    """Bring the pipeline to the recorded state before the cycle (the commands between cycles)."""
    have = pipe.state
    if want is have:
        return
    if want is EngineState.ESTOP:
        pipe.trip("estop", {"by": "replay of the recorded e-stop"})
        return
    steps = {
        (EngineState.IDLE, EngineState.ARMED): ("arm",),
        (EngineState.IDLE, EngineState.RUNNING): ("arm", "start"),
        (EngineState.ARMED, EngineState.RUNNING): ("start",),
        (EngineState.ARMED, EngineState.IDLE): ("disarm",),
        (EngineState.RUNNING, EngineState.IDLE): ("stop",),
        (EngineState.ESTOP, EngineState.IDLE): ("clear_estop",),
    }.get((have, want), ())
    for name in steps:
        pipe.command(name, cause="replay")


def chunked(rows: Array, n: int = 250) -> Iterator[Array]:
    """``rows`` in chunks of ``n`` (for replaying an in-memory recording)."""
    for k in range(0, rows.shape[0], n):
        yield rows[k : k + n]
