"""Scripted protocols as data: what each block of a protocol runs. The example protocol script
(experiments/protocol_blocks.py, over REST) and the dashboard's protocol runner
(``GET /scenarios/protocols``) both take their blocks from here.

The block design (sec. 6.3 in spirit): exoskeleton off, then passive and active suppression
alternating, each block one run of ``examples/active_fixed.toml`` with that block's controller."""

from __future__ import annotations

from typing import Any

from tawe_lab.example_scenarios import load_example

__all__ = ["BLOCKS", "SETTLE_S", "SHARED_HOST_SAFETY", "block_design", "block_kinds", "block_scenario"]

MAX_PAIRS = 5


def block_kinds(pairs: int = 2) -> tuple[str, ...]:
    """The blocks of the design: "off", then ``pairs`` (1..MAX_PAIRS) passive-active pairs."""
    if not 1 <= pairs <= MAX_PAIRS:
        raise ValueError(f"pairs must be 1..{MAX_PAIRS}, not {pairs}")
    return ("off",) + ("passive", "active") * pairs


BLOCKS = block_kinds()  # off, passive, active, passive, active
SETTLE_S = 2.0  # the first seconds after start (ramp-in, transients) are left out of a block's metrics
# Safety limits for runs on a shared or virtual host (CI, this 2-core VM), which stalls for
# 10-100 ms now and then (docs/hardware.md): the defaults (3 stale or corrupt frames, 5 missed
# deadlines in a row, a 100 ms heartbeat) trip a simulated run there that is doing nothing wrong.
# Self-contained demonstrations and tests use these; a lab machine keeps the defaults.
SHARED_HOST_SAFETY: dict[str, float | int] = {
    "stale_frame_cycles": 10,
    "corrupt_frame_cycles": 10,
    "overrun_limit": 25,
    "heartbeat_timeout_s": 0.5,
}


def block_scenario(kind: str, seconds: float, safety: dict[str, Any] | None = None) -> dict[str, Any]:
    """The scenario of one block: ``kind`` off | passive | active, ``seconds`` long."""
    if kind not in ("off", "passive", "active"):
        raise ValueError(f"block kind must be off, passive or active, not {kind!r}")
    sc = load_example("active_fixed")
    sc["run"]["duration_s"] = max(seconds, sc["controller"]["exo_on_s"] + 2.5)
    ctl = sc["controller"]
    ctl["kind"] = "off" if kind == "off" else "iorac"
    ctl["active"] = kind == "active"
    if kind != "active":
        for k in ("bmflc_band_hz", "bmflc_step_hz", "gamma_inv_bmflc"):
            ctl.pop(k, None)
    sc.setdefault("safety", {}).update(safety or {})
    return sc


def block_design(block_s: float = 20.0, safety: dict[str, Any] | None = None, pairs: int = 2) -> dict[str, Any]:
    """``{"name", "description", "block_s", "settle_s", "blocks": [{"block", "kind", "scenario"}]}``
    for :func:`block_kinds` (``pairs``); an "off" block is recorded without arming (stopped
    after ``block_s``), the others are armed, started and end by their duration."""
    return {
        "name": "passive-active-blocks",
        "description": "exoskeleton off, then passive and active suppression alternating (one run per block)",
        "block_s": block_s,
        "settle_s": SETTLE_S,
        "blocks": [
            {"block": i + 1, "kind": k, "scenario": block_scenario(k, block_s, safety)} for i, k in enumerate(block_kinds(pairs))
        ],
    }
