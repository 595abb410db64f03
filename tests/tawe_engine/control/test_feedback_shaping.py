"""The feedback's tremor-band shaping (tawe_engine/control/feedback_shaping.py)."""

from __future__ import annotations

import numpy as np
import pytest

from tawe_engine.control.controllers import ControllerConfig, TrackingController
from tawe_engine.control.feedback_shaping import FeedbackShaping, FeedbackShapingConfig, shaping_response
from tawe_engine.errors import ConfigError

SHAPED = FeedbackShapingConfig(250.0, gain=0.421, peak_hz=4.79, peak_q=1.36, peak_gain_db=17.28)


def test_response_is_the_gain_away_from_the_peak_and_the_boost_at_it() -> None:
    f = np.array([1e-4, 4.79, 124.99])
    h = shaping_response(SHAPED, f)
    assert abs(h[0]) == pytest.approx(0.421, rel=1e-6)  # DC: g
    assert abs(h[1]) == pytest.approx(0.421 * 10 ** (17.28 / 20), rel=1e-9)  # f₀: g·10^(G/20)
    assert abs(h[2]) == pytest.approx(0.421, rel=1e-3)  # Nyquist: g again
    assert abs(np.angle(h[1])) < 1e-9  # the peak is where the phase turns from lead to lag
    below, above = shaping_response(SHAPED, np.array([3.0, 7.0]))
    assert np.angle(below) > 0.1 and np.angle(above) < -0.1


def test_the_filter_passes_a_sinusoid_with_its_response() -> None:
    sh = FeedbackShaping(SHAPED, 1)
    t = np.arange(5000) / 250.0
    x = np.sin(2 * np.pi * 4.0 * t)
    y = np.array([sh.step(np.array([v]))[0] for v in x])
    h = shaping_response(SHAPED, np.array([4.0]))[0]
    expected = abs(h) * np.sin(2 * np.pi * 4.0 * t + np.angle(h))
    np.testing.assert_allclose(y[-1000:], expected[-1000:], atol=1e-6)


def test_fast_form_equals_direct_form_i_step_by_step_and_starts_at_rest() -> None:
    fast, ref = FeedbackShaping(SHAPED, 2), FeedbackShaping(SHAPED, 2)
    rng = np.random.default_rng(7)
    x0 = np.array([0.3, -0.2])
    np.testing.assert_allclose(fast.step(x0), 0.421 * x0, rtol=1e-12)  # the first output: g·x, no kick
    np.testing.assert_allclose(ref.step_reference(x0), 0.421 * x0, rtol=1e-12)
    for k in range(2000):
        x = rng.normal(0.0, 1.0, 2)
        np.testing.assert_allclose(fast.step(x), ref.step_reference(x), rtol=1e-10, atol=1e-12, err_msg=f"step {k}")
    fast.reset()
    np.testing.assert_allclose(fast.step(x0), 0.421 * x0, rtol=1e-12)


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"gain": 0.0}, "fb_gain"),
        ({"peak_hz": 130.0}, "fb_peak_hz"),
        ({"peak_q": 0.0}, "fb_peak_q"),
        ({"peak_gain_db": 60.0}, "fb_peak_gain_db"),
    ],
)
def test_validation(kw: dict[str, float], field: str) -> None:
    with pytest.raises(ConfigError) as err:
        FeedbackShapingConfig(**kw)  # type: ignore[arg-type]
    assert err.value.field == f"controller.{field}"


def test_unshaped_by_default_and_the_controller_feeds_back_the_shaped_chi_only() -> None:
    from tawe_engine.control.tawe_model import TaweControlModel

    assert TrackingController(ControllerConfig(), 10).shaping is None
    plain = ControllerConfig(adapt=False)
    shaped = ControllerConfig(adapt=False, fb_gain=0.421, fb_peak_hz=4.79, fb_peak_q=1.36, fb_peak_gain_db=17.28)
    a, b = TrackingController(plain, 10), TrackingController(shaped, 10)
    model = TaweControlModel()
    y, yd, z = np.array([0.05, -0.02]), np.array([0.3, 0.1]), np.zeros(2)
    model.update(y, yd)
    a.step(0.0, y, yd, z, z, z, model)
    b.step(0.0, y, yd, z, z, z, model)
    np.testing.assert_allclose(b.last["chi"], a.last["chi"])  # χ itself (the update's) is not shaped
    np.testing.assert_allclose(b.last["u_fb"], 0.421 * a.last["u_fb"], rtol=1e-12)  # at rest: g × the feedback
    np.testing.assert_allclose(b.last["u_ff"], a.last["u_ff"])
    # a live change of the shaping builds a new filter (it starts at rest on the next χ)
    old = b.shaping
    b.set_config(ControllerConfig(adapt=False, fb_gain=0.5, fb_peak_hz=4.79, fb_peak_q=1.36, fb_peak_gain_db=17.28))
    assert b.shaping is not old and b.shaping is not None and b.shaping.dc_gain == pytest.approx(0.5)
