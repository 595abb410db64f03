"""Protocols as data (tawe_lab.protocols): block scenarios per condition, balanced randomized
orders, the one block metric and the reduction per condition."""

from __future__ import annotations

import numpy as np
import pytest

from tawe_lab.protocols import (
    CONDITIONS,
    SETTLE_S,
    balanced_order,
    block_metrics,
    block_scenario,
    reduction_by_condition,
)
from tawe_lab.scenario import parse_scenario


@pytest.mark.parametrize("cond", CONDITIONS)
def test_each_condition_is_a_valid_scenario_with_its_controller(cond: str) -> None:
    sc = parse_scenario(block_scenario(cond, 20.0))
    want = {"off": ("off", False), "passive": ("iorac", False), "active": ("iorac", True), "sham": ("transparent", False)}
    assert (sc.controller.kind, sc.controller.active) == want[cond]
    assert sc.run.duration_s == 20.0
    short = parse_scenario(block_scenario(cond, 3.0))  # the shortest block lasts what it says, still valid
    assert short.run.duration_s == 3.0 and short.controller.exo_on_s <= 0.5
    with pytest.raises(ValueError, match="condition"):
        block_scenario("placebo", 20.0)


def test_a_base_scenario_is_copied_not_changed() -> None:
    base = {"run": {"duration_s": 99.0, "seed": 5}, "controller": {"kind": "pd", "exo_on_s": 1.0}}
    sc = block_scenario("sham", 10.0, base=base)
    assert sc["controller"]["kind"] == "transparent" and sc["run"] == {"duration_s": 10.0, "seed": 5}
    assert base["controller"]["kind"] == "pd" and base["run"]["duration_s"] == 99.0


def test_balanced_orders_are_permuted_blocks_from_the_seed() -> None:
    conds = ["off", "passive", "active", "sham"] * 3
    a = balanced_order(conds, 7)
    assert sorted(a) == list(range(12)) and a == balanced_order(conds, 7)
    assert a != balanced_order(conds, 8)  # another seed, another order (for this one, checked)
    for r in range(3):  # each round of four holds every condition once
        assert sorted(conds[i] for i in a[4 * r : 4 * r + 4]) == sorted(CONDITIONS)
    # unequal counts: off once, then passive and active twice: round 1 has all three, round 2 two
    b = balanced_order(["off", "passive", "active", "passive", "active"], 1)
    assert {0, 1, 2} == set(b[:3]) and {3, 4} == set(b[3:])
    assert balanced_order(["off"], 3) == [0]


def test_block_metrics_of_a_known_tremor() -> None:
    fs = 250.0
    t = np.arange(0, 8.0, 1 / fs)
    started = t >= 2.0  # the controller starts at 2 s; metrics from 2 + SETTLE_S
    amp = np.radians([2.0, 1.0])
    angle = np.stack([amp[0] * np.sin(2 * np.pi * 5.0 * t), amp[1] * np.sin(2 * np.pi * 6.0 * t)], axis=1)
    u = np.stack([0.3 * np.sin(t), -0.7 * np.ones_like(t)], axis=1)
    m = block_metrics(t, started, angle, u, fs, intended=np.zeros_like(angle))
    assert m["analysed_s"] == pytest.approx(8.0 - 2.0 - SETTLE_S, abs=0.01)
    np.testing.assert_allclose(m["tremor_band_power_rad2"], amp**2 / 2, rtol=0.05)
    np.testing.assert_allclose(m["tremor_rms_deg"], [2.0 / np.sqrt(2), 1.0 / np.sqrt(2)], rtol=0.03)
    assert m["peak_hz"] == pytest.approx([5.0, 6.0], abs=0.3)
    np.testing.assert_allclose(m["voluntary_tracking_rms_deg"], [2.0 / np.sqrt(2), 1.0 / np.sqrt(2)], rtol=0.03)
    assert m["max_abs_u_nm"] == pytest.approx(0.7)
    # an off block is never started: its whole recording (after the settling time) counts
    off = block_metrics(t, np.zeros_like(t, bool), angle, u, fs)
    assert off["analysed_s"] == pytest.approx(8.0 - SETTLE_S, abs=0.01) and off["voluntary_tracking_rms_deg"] is None
    # too short to judge: None, not a number
    short = block_metrics(t[:400], started[:400], angle[:400], u[:400], fs)
    assert short["tremor_band_power_rad2"] == [None, None] and short["peak_hz"] == [None, None]


def test_reduction_against_the_mean_of_the_off_blocks() -> None:
    def blk(cond: str, p: list[float | None]) -> dict[str, object]:
        return {"condition": cond, "metrics": {"tremor_band_power_rad2": p}}

    blocks = [
        blk("off", [4.0, 2.0]),
        blk("off", [2.0, 2.0]),
        blk("passive", [0.6, 0.4]),
        blk("active", [0.3, 0.2]),
        blk("active", [0.3, 0.2]),
        blk("sham", [None, None]),  # too short: not counted
        {"condition": "sham", "metrics": None},  # not recorded
    ]
    red = reduction_by_condition(blocks)
    assert red == {"passive": pytest.approx({"wfe": 0.8, "rud": 0.8}), "active": pytest.approx({"wfe": 0.9, "rud": 0.9})}
    assert reduction_by_condition([blk("passive", [1.0, 1.0])]) == {}  # no off block: nothing against
