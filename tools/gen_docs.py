"""Regenerate the documentation that is generated from code: docs/scenario.schema.json and the
limits table in docs/engine.md (tests/tawe_lab/test_scenario.py fails when either is stale).

    .venv/bin/python tools/gen_docs.py
"""

from __future__ import annotations

import json
from pathlib import Path

from tawe_engine.safety import SafetyLimits
from tawe_lab.config_schema import markdown_table
from tawe_lab.scenario import scenario_json_schema

ROOT = Path(__file__).resolve().parents[1]
START, END = "<!-- limits table", "<!-- end of generated table -->"


def main() -> None:
    schema = ROOT / "docs" / "scenario.schema.json"
    schema.write_text(json.dumps(scenario_json_schema(), indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    engine = ROOT / "docs" / "engine.md"
    text = engine.read_text(encoding="utf-8")
    head_end = text.index("-->", text.index(START)) + 4
    tail = text.index(END)
    engine.write_text(text[:head_end] + markdown_table(SafetyLimits, "safety") + "\n" + text[tail:], encoding="utf-8")
    print(f"wrote {schema.relative_to(ROOT)} and the limits table of {engine.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
