"""The scripted block protocol against a fake service: its metrics, and that it stops at a trip."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from experiments.protocol_blocks import run_protocol

FS = 250.0
AMPLITUDE = {"off": 0.1, "passive": 0.01, "active": 0.005}  # rad of 6 Hz tremor per block kind


class FakeLab:
    """The part of `server.client.LabClient` the protocol uses; run ``abort_run`` ends aborted."""

    def __init__(self, abort_run: int | None = None) -> None:
        self.abort_run = abort_run
        self.runs: dict[int, str] = {}
        self.calls: list[tuple[str, int]] = []
        self.limits_ids: list[int | None] = []

    def create_subject(self, code: str, notes: str = "") -> dict[str, Any]:
        return {"id": 1, "code": code}

    def create_session(self, subject_id: int, notes: str = "") -> dict[str, Any]:
        return {"id": 1, "subject_id": subject_id}

    def create_safety_limits(self, subject_id: int, limits: dict[str, Any]) -> dict[str, Any]:
        return {"id": 7, "version": 1, "limits": limits}

    def create_run(self, session_id: int, scenario: dict[str, Any], safety_limits_id: int | None = None) -> dict[str, Any]:
        rid = len(self.runs) + 1
        self.limits_ids.append(safety_limits_id)
        kind = scenario["controller"]["kind"]
        self.runs[rid] = "off" if kind == "off" else ("active" if scenario["controller"]["active"] else "passive")
        self.calls.append(("create", rid))
        return {"id": rid, "state": "created"}

    def marker(self, run_id: int, label: str) -> None:
        self.calls.append(("marker", run_id))

    def arm(self, run_id: int) -> dict[str, Any]:
        self.calls.append(("arm", run_id))
        return {}

    def start(self, run_id: int) -> dict[str, Any]:
        self.calls.append(("start", run_id))
        return {}

    def stop(self, run_id: int) -> dict[str, Any]:
        self.calls.append(("stop", run_id))
        return {"state": "stopped", "sample_count": 2500}

    def wait_until_final(self, run_id: int, timeout_s: float = 600.0) -> dict[str, Any]:
        if run_id == self.abort_run:
            return {"state": "aborted", "final": True, "reason": "safety trip: deadline_overrun", "sample_count": 1200}
        return {"state": "completed", "final": True, "sample_count": 2500}

    def samples(self, run_id: int) -> dict[str, Any]:
        rng = np.random.default_rng(run_id)
        t = np.arange(2500) / FS
        amp = AMPLITUDE[self.runs[run_id]]
        intended = 0.3 * np.sin(2 * np.pi * 0.2 * t)
        rho = intended + amp * np.sin(2 * np.pi * 6.0 * t) + 1e-5 * rng.standard_normal(t.size)
        u = np.zeros_like(t) if self.runs[run_id] == "off" else 0.4 * np.sin(2 * np.pi * 6.0 * t)
        cols = ["t_s", "engine_state", "sim_rho_true_rad[0]", "sim_rho_true_rad[1]"]
        cols += ["sim_rho_intended_rad[0]", "sim_rho_intended_rad[1]", "u_out_nm[0]", "u_out_nm[1]"]
        rows = np.column_stack([t, np.full_like(t, 2.0), rho, rho, intended, intended, u, u])
        return {"columns": cols, "rows": rows.tolist()}


def test_a_whole_protocol_reports_each_block_against_the_off_block() -> None:
    lab = FakeLab()
    doc = run_protocol(lab, block_s=0.0)  # type: ignore[arg-type]
    assert doc["complete"] is True and doc["stopped_by"] is None
    assert [b["kind"] for b in doc["blocks"]] == ["off", "passive", "active", "passive", "active"]
    off, passive, active = doc["blocks"][0], doc["blocks"][1], doc["blocks"][2]
    assert off["reduction_vs_off"] == [0.0, 0.0] and off["max_abs_u_exo_nm"] == 0.0
    # band power scales with amplitude squared: (0.01 / 0.1)^2 = 1 %, (0.005 / 0.1)^2 = 0.25 %
    assert passive["reduction_vs_off"] == pytest.approx([0.99, 0.99], abs=2e-3)
    assert active["reduction_vs_off"] == pytest.approx([0.9975, 0.9975], abs=1e-3)
    assert passive["max_abs_u_exo_nm"] == pytest.approx(0.4, abs=1e-3)
    assert ("arm", 1) not in lab.calls and ("stop", 1) in lab.calls  # the off block is never armed
    assert "Protocol stopped" not in doc["table"]
    assert lab.limits_ids == [None] * 5 and doc["safety_limits"] is None  # no limits given: the service's choice


def test_given_limits_become_the_subjects_version_and_every_block_runs_with_it() -> None:
    lab = FakeLab()
    doc = run_protocol(lab, block_s=0.0, safety={"overrun_limit": 25})  # type: ignore[arg-type]
    assert lab.limits_ids == [7] * 5 and doc["safety_limits"] == {"id": 7, "version": 1, "limits": {"overrun_limit": 25}}


def test_a_block_that_trips_ends_the_protocol_and_never_starts_another_run() -> None:
    lab = FakeLab(abort_run=3)
    doc = run_protocol(lab, block_s=0.0)  # type: ignore[arg-type]
    assert doc["complete"] is False
    assert doc["stopped_by"] == {"block": 3, "run_id": 3, "state": "aborted", "reason": "safety trip: deadline_overrun"}
    assert [b["state"] for b in doc["blocks"]] == ["stopped", "completed", "aborted"]
    assert max(rid for op, rid in lab.calls if op == "create") == 3  # nothing after the trip
    assert "Protocol stopped after block 3 (run 3 aborted: safety trip: deadline_overrun)" in doc["table"]
