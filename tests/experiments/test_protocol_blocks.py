"""The example block protocol against a fake service: it creates, starts and watches the service's
protocol (never runs blocks itself), maps the blocks' metrics into its table, and reports a
protocol that ended aborted."""

from __future__ import annotations

from typing import Any

import pytest

from experiments.protocol_blocks import run_protocol

POWER = {"off": 0.005, "passive": 5e-5, "active": 1.25e-5}  # rad² of tremor per block kind


class FakeLab:
    """The part of `server.client.LabClient` the script uses; block ``abort_at`` ends aborted."""

    def __init__(self, abort_at: int | None = None) -> None:
        self.abort_at = abort_at
        self.calls: list[tuple[str, Any]] = []
        self.plan: list[dict[str, Any]] = []
        self.limits_id: int | None = None

    def create_subject(self, code: str, notes: str = "", *, kind: str = "person") -> dict[str, Any]:
        assert kind == "bench"  # a simulated subject: no consent to record
        return {"id": 1, "code": code, "kind": kind}

    def create_session(self, subject_id: int, notes: str = "") -> dict[str, Any]:
        return {"id": 1, "subject_id": subject_id}

    def create_safety_limits(self, subject_id: int, limits: dict[str, Any]) -> dict[str, Any]:
        return {"id": 7, "version": 1, "limits": limits}

    def create_protocol(self, session_id: int, blocks: list[dict[str, Any]], **kw: Any) -> dict[str, Any]:
        self.plan, self.limits_id = blocks, kw.get("safety_limits_id")
        self.calls.append(("create", len(blocks)))
        return {"id": 4, "state": "created"}

    def protocol_command(self, protocol_id: int, command: str) -> dict[str, Any]:
        self.calls.append((command, protocol_id))
        return {}

    def wait_protocol_ended(self, protocol_id: int, timeout_s: float = 0.0, on_poll: Any = None) -> dict[str, Any]:
        blocks = []
        for i, b in enumerate(self.plan):
            ran = self.abort_at is None or i <= self.abort_at
            p = POWER[b["condition"]]
            blocks.append(
                {
                    "index": i,
                    "condition": b["condition"],
                    "run_id": i + 1 if ran else None,
                    "state": "aborted" if i == self.abort_at else ("pending" if not ran else "completed"),
                    "metrics": None
                    if not ran or i == self.abort_at
                    else {
                        "analysed_s": 16.0,
                        "tremor_band_power_rad2": [p, p],
                        "voluntary_tracking_rms_deg": [0.5, 0.6],
                        "max_abs_u_nm": 0.0 if b["condition"] == "off" else 0.4,
                    },
                }
            )
        state = "complete" if self.abort_at is None else "aborted"
        return {
            "state": state,
            "reason": "" if state == "complete" else "block 3: run 3 aborted",
            "blocks": blocks,
            "summary": {},
        }

    def run(self, run_id: int) -> dict[str, Any]:
        aborted = self.abort_at is not None and run_id == self.abort_at + 1
        state = "aborted" if aborted else ("stopped" if self.plan[run_id - 1]["condition"] == "off" else "completed")
        return {"state": state, "reason": "safety trip: deadline_overrun" if aborted else "", "sample_count": 2500}


def test_the_service_runs_it_and_each_block_is_reported_against_the_off_block() -> None:
    lab = FakeLab()
    doc = run_protocol(lab, block_s=20.0)  # type: ignore[arg-type]
    assert lab.calls == [("create", 5), ("start", 4)]  # the script only creates and starts
    assert [b["condition"] for b in lab.plan] == ["off", "passive", "active", "passive", "active"]
    assert doc["complete"] is True and doc["stopped_by"] is None and doc["protocol_id"] == 4
    off, passive, active = doc["blocks"][0], doc["blocks"][1], doc["blocks"][2]
    assert off["reduction_vs_off"] == [0.0, 0.0] and off["max_abs_u_exo_nm"] == 0.0
    assert passive["reduction_vs_off"] == pytest.approx([0.99, 0.99])
    assert active["reduction_vs_off"] == pytest.approx([0.9975, 0.9975])
    assert passive["state"] == "completed" and off["state"] == "stopped"
    assert "Protocol stopped" not in doc["table"] and lab.limits_id is None and doc["safety_limits"] is None


def test_given_limits_become_the_subjects_version_the_protocol_runs_with() -> None:
    lab = FakeLab()
    doc = run_protocol(lab, block_s=20.0, safety={"overrun_limit": 25})  # type: ignore[arg-type]
    assert lab.limits_id == 7 and doc["safety_limits"] == {"id": 7, "version": 1, "limits": {"overrun_limit": 25}}


def test_an_aborted_protocol_says_where_and_why() -> None:
    lab = FakeLab(abort_at=2)
    doc = run_protocol(lab, block_s=20.0)  # type: ignore[arg-type]
    assert doc["complete"] is False
    assert doc["stopped_by"] == {"block": 3, "run_id": 3, "state": "aborted", "reason": "safety trip: deadline_overrun"}
    assert [b["state"] for b in doc["blocks"]] == ["stopped", "completed", "aborted"]
    assert doc["blocks"][2]["reduction_vs_off"] == [None, None]
    assert "Protocol stopped after block 3 (run 3 aborted: safety trip: deadline_overrun)" in doc["table"]
