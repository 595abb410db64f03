"""The run lifecycle's table (server.supervisor.RUN_TRANSITIONS, db.models.RunState): live states
end through an ending state, and only ``settle`` reaches a final one."""

from __future__ import annotations

from db.models import RunState
from server.supervisor import RUN_TRANSITIONS
from tawe_engine.states import IllegalTransition, StateMachine

LIVE = [s for s in RunState if s.live]
ENDING = [s for s in RunState if s.ended and not s.final]
FINAL = [s for s in RunState if s.final]


def test_the_states_split_into_live_ending_and_final() -> None:
    assert [s.value for s in LIVE] == ["created", "armed", "running"]
    assert [s.value for s in ENDING] == ["stopping", "completing", "aborting", "failing"]
    assert [s.value for s in FINAL] == ["stopped", "completed", "aborted", "failed"]


def test_only_settle_reaches_a_final_state_and_a_final_state_is_left_by_nothing() -> None:
    for event, moves in RUN_TRANSITIONS.items():
        for src, dst in moves.items():
            assert not src.final, (event, src)
            assert dst.final == (event == "settle"), (event, src, dst)
            if event == "settle":
                assert src in ENDING
    for state in FINAL:
        sm = StateMachine(state, RUN_TRANSITIONS, "run")
        assert not [e for e in RUN_TRANSITIONS if sm.allowed(e)]


def test_each_way_to_end_settles_where_it_says() -> None:
    paths = {
        ("arm", "start", "stop"): RunState.STOPPED,
        ("stop",): RunState.STOPPED,
        ("arm", "start", "complete"): RunState.COMPLETED,
        ("arm", "abort"): RunState.ABORTED,
        ("arm", "start", "fail"): RunState.FAILED,
        ("arm", "start", "stop", "fail"): RunState.FAILED,  # a writer error while ending
    }
    for path, final in paths.items():
        sm = StateMachine(RunState.CREATED, RUN_TRANSITIONS, "run")
        for e in path:
            sm.fire(e)
        assert sm.state.ended and not sm.state.final
        for e in ("arm", "start", "stop", "abort", "complete"):  # nothing re-enters while ending
            assert not sm.allowed(e), (path, e)
        assert sm.fire("settle") is final
    sm = StateMachine(RunState.RUNNING, RUN_TRANSITIONS, "run")
    try:
        sm.fire("settle")
    except IllegalTransition as err:
        assert "allowed now" in str(err)
    else:
        raise AssertionError("a live run cannot settle")
