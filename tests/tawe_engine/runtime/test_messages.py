"""The worker's messages (tawe_engine.runtime.messages): frozen, and through a pipe unchanged."""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import pickle

import pytest

from tawe_engine.runtime import messages as m

EXAMPLES: list[object] = [
    m.Command(3, "arm", "nurse"),
    m.Estop(4, "patient asked"),
    m.Parameters(5, {"controller.k_chi": [0.3, 0.3]}),
    m.Marker(6, "block 1"),
    m.StatsRequest(7),
    m.Shutdown(8),
    m.Heartbeat(),
    m.Ready("psm_tawe", "abc123", {"scheduler": "fifo", "priority": 80}),
    m.Reply(3, True, {"state": "armed", "cycle": 12}),
    m.Reply(5, False, error="unknown parameter controller.nope"),
    m.Stats(0, {"cycles": 100}),
    m.Events([{"t_s": 0.1, "kind": "trip", "cause": "estop", "values": {"reason": "x"}}]),
    m.Tripped(41, "heartbeat", "", 1.7e9),
    m.Stopped({"cycles": 100}),
    m.Fatal("Traceback ..."),
]


def test_every_message_type_is_covered_and_frozen() -> None:
    kinds = {type(x) for x in EXAMPLES}
    declared = {getattr(m, n) for n in m.__all__ if n not in ("ToWorker", "FromWorker", "Request")}
    assert kinds == declared
    for x in EXAMPLES:
        fields = dataclasses.fields(x)  # type: ignore[arg-type]
        if fields:
            with pytest.raises(dataclasses.FrozenInstanceError):
                setattr(x, fields[0].name, None)


def test_messages_cross_a_pipe_unchanged() -> None:
    a, b = mp.Pipe()
    for x in EXAMPLES:
        a.send(x)
        assert b.recv() == x
    assert pickle.loads(pickle.dumps(m.Heartbeat())) == m.Heartbeat()
