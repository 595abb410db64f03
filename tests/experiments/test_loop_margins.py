"""`tawe experiment loop-margins` (experiments.loop_margins): the designs, the shaped loop's trade
and what the BMFLC adds on each loop, as docs/control.md quotes them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments.loop_margins import run


@pytest.mark.slow
def test_the_shaped_loop_is_quiet_with_margin_and_the_bmflc_adds_little_to_it(tmp_path: Path) -> None:
    out = run(tmp_path, quick=True)
    json.dumps(out)  # the CLI's JSON
    assert Path(out["plots"][0]).is_file()
    assert out["designs"]["shaped_20hz"]["shaping"]["fb_peak_hz"] == pytest.approx(4.79)
    text, shaped = out["margins"]["difference_20hz"], out["margins"]["shaped_20hz"]
    for d in ("wfe", "rud"):
        assert text[d]["stable"] and shaped[d]["stable"]
        assert shaped[d]["u_noise_rms_above_15hz_nm"] < 0.05 < text[d]["u_noise_rms_above_15hz_nm"]
        assert shaped[d]["gain_margin_db"] > text[d]["gain_margin_db"] + 2.0
        assert shaped[d]["abs_S"]["5.8"] < text[d]["abs_S"]["5.8"] and shaped[d]["abs_S"]["12"] > 2.0
    wb = out["with_bmflc"]
    for d in ("wfe", "rud"):
        # on the text's loop the BMFLC takes a third of the band power left; on the shaped one a few percent
        t = wb["difference_20hz_bmflc_1"][d]
        assert t["band_power_left"] < 0.7 * t["band_power_left_without"]
        s = wb["shaped_20hz_bmflc_0.1"][d]
        assert 0.9 * s["band_power_left_without"] < s["band_power_left"] < s["band_power_left_without"]
        # ... and at Γ⁻¹ = 1 it leaves the shaped loop a sensitivity peak above 20 (unstable in the full model)
        assert wb["shaped_20hz_bmflc_1"][d]["max_abs_S"] > 20.0
