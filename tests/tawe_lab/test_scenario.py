"""Scenario validation: clear, field-named errors; shipped examples valid; schema current."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tawe_engine.errors import ConfigError
from tawe_lab.scenario import ScenarioError, load_scenario, parse_scenario, scenario_json_schema

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("path", sorted((ROOT / "examples").glob("*.toml")), ids=lambda p: p.name)
def test_examples_are_valid(path: Path) -> None:
    sc = load_scenario(path)
    assert sc.run.duration_s > sc.controller.exo_on_s


def test_schema_in_docs_is_current() -> None:
    on_disk = json.loads((ROOT / "docs" / "scenario.schema.json").read_text(encoding="utf-8"))
    assert on_disk == json.loads(json.dumps(scenario_json_schema()))


@pytest.mark.parametrize(
    "data,needle",
    [
        ({"run": {"duraton_s": 5}}, "run.duraton_s: unknown key"),
        ({"subjct": {}}, "subjct: unknown key"),
        ({"subject": {"wrist_model": "ball"}}, "subject.wrist_model"),
        ({"run": {"duration_s": -1}}, "run.duration_s"),
        ({"run": {"plant_rate_hz": 1000, "control_rate_hz": 300}}, "integer multiple"),
        ({"tremor": [{"dof": "wfe", "freq_hz": 5, "amplitude_nm": 9}]}, "tremor.0.amplitude_nm"),
        ({"tremor": [{"dof": "pronation", "freq_hz": 5, "amplitude_nm": 0.1}]}, "tremor.0.dof"),
        ({"voluntary": {"amplitude_rad": [1.6, 0.2]}}, "range of motion"),
        ({"controller": {"exo_on_s": 30}, "run": {"duration_s": 10}}, "exo_on_s"),
        ({"subject": {"hand_mass_kg": "heavy"}}, "subject.hand_mass_kg"),
    ],
)
def test_bad_input_names_the_field(data: dict, needle: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ConfigError) as err:
        parse_scenario(data)
    assert needle in str(err.value)


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[run\nduration_s = 1", encoding="utf-8")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scenario(bad)


def test_the_limits_table_in_docs_is_current() -> None:
    """docs/engine.md carries the table generated from SafetyLimits' declarations."""
    from tawe_engine.safety import SafetyLimits
    from tawe_lab.config_schema import markdown_table

    text = (ROOT / "docs" / "engine.md").read_text(encoding="utf-8")
    start = text.index("-->", text.index("<!-- limits table")) + 4
    end = text.index("<!-- end of generated table -->")
    assert text[start:end].strip() == markdown_table(SafetyLimits, "safety"), "regenerate the table in docs/engine.md"


def test_every_safety_limit_is_a_scenario_key_with_its_bounds() -> None:
    """The scenario's [safety] is generated from the declarations: same keys, same bounds."""
    from tawe_engine.safety import SafetyLimits
    from tawe_engine.schema import specs

    schema = scenario_json_schema()
    props = schema["$defs"]["SafetySection"]["properties"]  # type: ignore[index]
    assert set(props) == set(specs(SafetyLimits))
    t = props["torque_max_nm"]
    assert (t["exclusiveMinimum"], t["maximum"]) == (0.0, 2.0)
    assert props["overrun_limit"]["type"] == "integer" and props["overrun_limit"]["maximum"] == 50
    with pytest.raises(ScenarioError) as err:
        parse_scenario({"safety": {"heartbeat_timeout_s": 5.0, "rom_hard_rad": [[-0.5, 0.5]]}})
    locs = [loc for loc, _ in err.value.problems]
    assert ("safety", "heartbeat_timeout_s") in locs and ("safety", "rom_hard_rad", 1) in locs  # the RUD pair is missing


def test_every_bad_engine_value_in_a_scenario_is_refused_by_name() -> None:
    """The scenario's generated engine sections refuse what the declarations refuse (the same
    cases as the API's and the engine's tests), each problem located at its key."""
    from tawe_engine.control.controllers import ControllerConfig
    from tawe_engine.pipeline import PipelineConfig
    from tawe_engine.safety import SafetyLimits
    from tests.support.bad_values import field_cases

    sections = [
        ("safety", SafetyLimits, None),
        ("controller", ControllerConfig, ("k_eps", "k_chi", "k_smc", "c_r1", "gamma_inv_bmflc")),
        ("controller", PipelineConfig, ("model_divisor",)),
        ("estimation", PipelineConfig, ("wki_divisor",)),
    ]
    n = 0
    for sec, cls, only in sections:
        for name, bad in field_cases(cls, only=only):
            if bad is None:
                continue  # a TOML key cannot be null; a missing key takes the default
            with pytest.raises(ScenarioError) as err:
                parse_scenario({sec: {name: bad}})
            locs = [loc for loc, _ in err.value.problems]
            assert any(loc[:2] == (sec, name) for loc in locs), (sec, name, bad, locs)
            n += 1
    assert n > 120
