"""Study specifications (tawe_lab.study_spec): expansion, keys, identities, refusals."""

from __future__ import annotations

from pathlib import Path

import pytest

from tawe_engine.errors import ConfigError
from tawe_lab.study_spec import expand, set_key, spec_from_text

GRID = """
[study]
name = "grid-test"
base = "active_fixed"
duration_s = 6.0
[set]
"controller.exo_on_s" = 1.0
[axes]
"subject.hand_mass_kg" = [0.3, 0.45, 0.6]
"tremor.0.freq_hz" = [4.0, 9.0]
"""


def _cases(text: str, root: Path = Path(".")) -> list:
    spec, base = spec_from_text(text, "test", root)
    return expand(spec, base)


def test_a_grid_has_every_combination_in_order_with_the_fixed_keys() -> None:
    cases = _cases(GRID)
    assert [c.inputs for c in cases] == [
        {"subject.hand_mass_kg": m, "tremor.0.freq_hz": f} for m in (0.3, 0.45, 0.6) for f in (4.0, 9.0)
    ]
    for c in cases:
        sc = c.scenario
        assert sc["run"]["duration_s"] == 6.0 and sc["controller"]["exo_on_s"] == 1.0
        assert sc["subject"]["hand_mass_kg"] == c.inputs["subject.hand_mass_kg"]
        assert sc["tremor"][0]["freq_hz"] == c.inputs["tremor.0.freq_hz"] and sc["tremor"][1]["freq_hz"] == 4.7
        assert c.seed == 11  # the base's
    assert len({c.case_id for c in cases}) == 6


def test_case_ids_follow_the_scenario_not_the_order_of_the_axes() -> None:
    swapped = GRID.replace(
        '"subject.hand_mass_kg" = [0.3, 0.45, 0.6]\n"tremor.0.freq_hz" = [4.0, 9.0]',
        '"tremor.0.freq_hz" = [9.0, 4.0]\n"subject.hand_mass_kg" = [0.6, 0.3, 0.45]',
    )
    a, b = _cases(GRID), _cases(swapped)
    assert {c.case_id for c in a} == {c.case_id for c in b}
    changed = _cases(GRID.replace('"controller.exo_on_s" = 1.0', '"controller.exo_on_s" = 1.5'))
    assert not {c.case_id for c in a} & {c.case_id for c in changed}


def test_random_sampling_is_seeded_and_stays_in_its_ranges() -> None:
    text = """
[study]
name = "rnd"
base = "active_fixed"
sampling = "random"
n_cases = 40
seed = 5
[axes]
"subject.hand_mass_kg" = { low = 0.25, high = 0.6 }
"controller.gamma_inv_bmflc" = { low = 0.1, high = 10.0, log = true }
"subject.wrist_model" = ["frtw", "ellipsoidal"]
"""
    a, b = _cases(text), _cases(text)
    assert [c.inputs for c in a] == [c.inputs for c in b]
    assert [c.inputs for c in a] != [c.inputs for c in _cases(text.replace("seed = 5", "seed = 6"))]
    m = [c.inputs["subject.hand_mass_kg"] for c in a]
    g = [c.inputs["controller.gamma_inv_bmflc"] for c in a]
    assert 0.25 <= min(m) and max(m) <= 0.6 and 0.1 <= min(g) and max(g) <= 10.0
    assert min(g) < 1.0 < max(g)  # log-uniform: both decades drawn
    assert {c.inputs["subject.wrist_model"] for c in a} == {"frtw", "ellipsoidal"}


def test_a_base_file_relative_to_the_spec(tmp_path: Path) -> None:
    (tmp_path / "mine.toml").write_text('[run]\nduration_s = 5.0\n[controller]\nkind = "off"\nexo_on_s = 1.0\n')
    cases = _cases('[study]\nname = "f"\nbase = "mine.toml"\n[axes]\n"run.seed" = [1, 2]\n', tmp_path)
    assert [c.scenario["run"] for c in cases] == [{"duration_s": 5.0, "seed": 1}, {"duration_s": 5.0, "seed": 2}]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (GRID.replace('"tremor.0.freq_hz"', '"subject.hand_mas_kg"'), "subject.hand_mas_kg: unknown key"),
        (GRID.replace("[0.3, 0.45, 0.6]", "[0.3, -1.0]"), "case 2 (subject.hand_mass_kg=-1.0"),
        (GRID.replace('"tremor.0.freq_hz"', '"tremor.9.freq_hz"'), "has 6 items, no item 9"),
        (GRID.replace('base = "active_fixed"', 'base = "nope"'), "neither a shipped example"),
        (GRID.replace("[4.0, 9.0]", "{ low = 3.0, high = 9.0 }"), "a range needs sampling = 'random'"),
        (GRID.replace("[4.0, 9.0]", "[]"), "has no values"),
        (GRID.replace('name = "grid-test"', 'name = "Grid Test"'), "study.name"),
        (GRID.replace("[axes]", '[axes]\n"controller.exo_on_s" = [1.0]'), "both in [set] and [axes]"),
        (GRID + "\n[extra]\nx = 1\n", "extra: unknown key"),
        (GRID.replace('name = "grid-test"', 'name = "g"\nn_cases = 3'), "n_cases is for random sampling"),
    ],
)
def test_a_bad_spec_is_refused_with_the_key_named(text: str, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        _cases(text)
    assert message in str(err.value)


def test_set_key_creates_tables_and_refuses_to_index_a_value() -> None:
    d: dict = {"tremor": [{"freq_hz": 1.0}], "run": {"seed": 1}}
    set_key(d, "subject.hand_mass_kg", 0.5)
    set_key(d, "tremor.0.freq_hz", 2.0)
    assert d == {"tremor": [{"freq_hz": 2.0}], "run": {"seed": 1}, "subject": {"hand_mass_kg": 0.5}}
    with pytest.raises(ConfigError, match="is a value"):
        set_key(d, "run.seed.x", 3)
    with pytest.raises(ConfigError, match="not a dotted key"):
        set_key(d, "run..seed", 3)
