"""tawe_lab.feedback_choice: the shaped loop only for tremor below 6.5 Hz (docs/control.md)."""

from __future__ import annotations

import numpy as np
import pytest

from tawe_lab.feedback_choice import advise, controller_keys

FS = 250.0


def _rec(components: list[tuple[float, float]], seed: int = 0) -> np.ndarray:
    t = np.arange(int(20 * FS)) / FS
    rng = np.random.default_rng(seed)
    one = sum(a * np.sin(2 * np.pi * f * t + rng.uniform(0, 6.28)) for f, a in components)
    return np.column_stack([one, 0.5 * one]) + rng.normal(0.0, 1e-5, (t.size, 2))


@pytest.mark.parametrize(
    ("components", "expected", "fraction"),
    [
        ([(4.5, 0.02)], "shaped", 0.0),
        ([(4.5, 0.02), (9.0, 0.002)], "shaped", 0.01),  # a tenth of the amplitude: 1 % of the power above 6.5 Hz
        ([(4.5, 0.02), (9.0, 0.01)], "wide_band", 0.2),  # half: 20 %
        ([(9.5, 0.02)], "wide_band", 1.0),
    ],
)
def test_the_rule_reads_the_share_of_tremor_power_above_6_5_hz(
    components: list[tuple[float, float]], expected: str, fraction: float
) -> None:
    a = advise(_rec(components), FS)
    assert a["recommended"] == expected
    for d in ("wfe", "rud"):
        assert a["high_fraction"][d] == pytest.approx(fraction, abs=0.01)
    assert a["peak_hz"]["wfe"] == pytest.approx(max(components, key=lambda c: c[1])[0], abs=0.06)
    assert a["controller"] == controller_keys(expected)


def test_the_choices_are_the_examples_keys() -> None:
    import tomllib
    from pathlib import Path

    shaped = controller_keys("shaped")
    toml = tomllib.loads((Path(__file__).resolve().parents[2] / "examples" / "shaped_fixed.toml").read_text(encoding="utf-8"))
    assert shaped == {
        k: toml["controller"][k] for k in ("gamma_inv_bmflc", "fb_gain", "fb_peak_hz", "fb_peak_q", "fb_peak_gain_db")
    }
    assert controller_keys("wide_band")["bmflc_band_hz"] == [3.0, 12.0]
    with pytest.raises(ValueError, match="shaped or wide_band"):
        controller_keys("loud")
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        advise(np.zeros(100), FS)
