"""Protocols as data: what each block of a protocol runs, in which order, and the one metric
every summary of a block comes from. The service's protocol executor (server.protocols) runs
them; the example protocol (experiments/protocol_blocks.py), the dashboard and LabClient only
start, watch and command it.

The block design (sec. 6.3 in spirit): exoskeleton off, then passive and active suppression
alternating, each block one run of ``examples/active_fixed.toml`` with that block's controller.
Conditions: ``off`` (worn, unpowered), ``passive`` (IO-RAC), ``active`` (IO-RAC + the BMFLC
tremor term), ``sham`` (powered, armed and ramped in like the others, the servos enabled, but
the controller transparent: only the device's own gravity and friction compensated)."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tawe_engine.signals import band_power, peak_frequency
from tawe_lab.example_scenarios import load_example

__all__ = [
    "BLOCKS",
    "CONDITIONS",
    "SETTLE_S",
    "SHARED_HOST_SAFETY",
    "analysed_rows",
    "balanced_order",
    "block_kinds",
    "block_metrics",
    "block_scenario",
    "mean_power",
    "reduction",
    "reduction_by_condition",
]

CONDITIONS = ("off", "passive", "active", "sham")
_CONTROLLER = {"off": "off", "passive": "iorac", "active": "iorac", "sham": "transparent"}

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


def block_scenario(
    kind: str, seconds: float, safety: dict[str, Any] | None = None, base: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The scenario of one block: ``kind`` one of :data:`CONDITIONS`, ``seconds`` long, from
    ``base`` (default ``examples/active_fixed.toml``) with that condition's controller."""
    if kind not in CONDITIONS:
        raise ValueError(f"block condition must be one of {', '.join(CONDITIONS)}, not {kind!r}")
    sc = load_example("active_fixed") if base is None else copy.deepcopy(base)
    sc.setdefault("run", {})
    ctl = sc.setdefault("controller", {})
    # a block lasts what it says: the service starts the controller by command (exo_on_s only
    # schedules `tawe sim`'s start), so exo_on_s only has to leave the scenario valid
    sc["run"]["duration_s"] = seconds
    ctl["exo_on_s"] = min(float(ctl.get("exo_on_s", 2.0)), max(0.0, seconds - 2.5))
    ctl["kind"] = _CONTROLLER[kind]
    ctl["active"] = kind == "active"
    if kind != "active":
        for k in ("bmflc_band_hz", "bmflc_step_hz", "gamma_inv_bmflc"):
            ctl.pop(k, None)
    sc.setdefault("safety", {}).update(safety or {})
    return sc


def balanced_order(conditions: list[str], seed: int) -> list[int]:
    """A randomized order of the blocks (indices into ``conditions``), balanced over time by
    permuted-block randomization: the blocks are dealt into rounds, each round holding every
    condition at most once (its k-th block of each condition in round k), and each round is
    shuffled with ``numpy.random.default_rng(seed)``. So no condition gathers at the end (fatigue,
    learning), and the same seed gives the same order on any machine."""
    rng = np.random.default_rng(seed)
    seen: dict[str, int] = {}
    rounds: dict[int, list[int]] = {}
    for i, c in enumerate(conditions):
        k = seen.get(c, 0)
        seen[c] = k + 1
        rounds.setdefault(k, []).append(i)
    order: list[int] = []
    for k in sorted(rounds):
        r = rounds[k]
        order += [r[j] for j in rng.permutation(len(r))]
    return order


Array = NDArray[np.float64]


def analysed_rows(t_s: Array, started: Array) -> Array:
    """(n,) bool: the rows a block's metrics are computed over, from :data:`SETTLE_S` after the
    controller starts (an off block, never started: after its first :data:`SETTLE_S`)."""
    t_s = np.asarray(t_s, dtype=float)
    if not t_s.size:
        return np.zeros(0, bool)
    t0 = (t_s[started][0] if np.any(started) else t_s[0]) + SETTLE_S
    return np.asarray(t_s >= t0, dtype=bool)


def block_metrics(
    t_s: Array, started: Array, angle: Array, u_nm: Array, rate_hz: float, intended: Array | None = None
) -> dict[str, Any]:
    """The one metric of a protocol's block (every summary comes from here).

    ``t_s`` (n,) engine time; ``started`` (n,) bool, the controller running (an off block: never,
    then its whole recording counts); ``angle`` (n, 2) the wrist angles [wfe, rud] to judge (the
    true angle in simulation, the measured y on the device), rad; ``u_nm`` (n, 2) the servo
    torques; ``intended`` (n, 2) the voluntary movement (simulation) or None. The first
    :data:`SETTLE_S` after the start (ramp-in, transients) are left out.

    Returns ``{"analysed_s", "tremor_band_power_rad2": [wfe, rud], "tremor_rms_deg": [..],
    "peak_hz": [..], "voluntary_tracking_rms_deg": [..] or None, "max_abs_u_nm"}`` (None where
    fewer than 64 samples are left)."""
    t_s = np.asarray(t_s, dtype=float)
    seg = analysed_rows(t_s, started)
    a = np.asarray(angle, dtype=float)[seg]
    ok = a.shape[0] >= 64 and bool(np.all(np.isfinite(a)))
    powers = [band_power(a[:, j], rate_hz) for j in range(2)] if ok else [None, None]
    peaks: list[float | None] = [peak_frequency(a[:, j], rate_hz) for j in range(2)] if ok else [None, None]
    tracking = None
    if intended is not None and ok:
        d = a - np.asarray(intended, dtype=float)[seg]
        tracking = [float(np.degrees(np.sqrt(np.mean(d[:, j] ** 2)))) for j in range(2)]
    u = np.asarray(u_nm, dtype=float)
    return {
        "analysed_s": float(seg.sum() / rate_hz),
        "tremor_band_power_rad2": powers,
        "tremor_rms_deg": [None if p is None else float(np.degrees(math.sqrt(p))) for p in powers],
        "peak_hz": peaks,
        "voluntary_tracking_rms_deg": tracking,
        "max_abs_u_nm": float(np.nanmax(np.abs(u))) if u.size and np.any(np.isfinite(u)) else 0.0,
    }


def mean_power(blocks: list[dict[str, Any]], condition: str) -> list[float] | None:
    """The mean tremor-band power [wfe, rud] of ``condition``'s blocks that have metrics, or None."""
    ps = [b["metrics"]["tremor_band_power_rad2"] for b in blocks if b["condition"] == condition and b.get("metrics")]
    ps = [p for p in ps if None not in p]
    return [float(np.mean([p[j] for p in ps])) for j in range(2)] if ps else None


def reduction(power: list[float | None], off: list[float] | None) -> list[float | None]:
    """1 − power / off, per DOF (None where either is missing or off is not positive)."""
    if off is None:
        return [None, None]
    return [None if p is None or not o > 0.0 else 1.0 - p / o for p, o in zip(power, off, strict=True)]


def reduction_by_condition(blocks: list[dict[str, Any]]) -> dict[str, Any]:
    """``{condition: {"wfe", "rud"}}``: 1 − (the condition's mean tremor-band power) / (the off
    blocks' mean), per DOF, over the blocks that have metrics; every condition but off. Empty
    without an off block with metrics. ``blocks``: [{"condition", "metrics"}]."""
    off = mean_power(blocks, "off")
    if off is None or min(off) <= 0.0:
        return {}
    out: dict[str, Any] = {}
    for cond in CONDITIONS[1:]:
        m = mean_power(blocks, cond)
        if m is not None:
            wfe, rud = reduction(list(m), off)
            out[cond] = {"wfe": wfe, "rud": rud}
    return out
