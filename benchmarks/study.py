"""``tawe bench study``: 8 cases as a batch study on a LocalCluster of 2 workers against the same
8 cases run one after another in one process (the straightforward serial form), each a fresh
process timed from its start to its end (imports, numba's cached kernels and, for the study,
the cluster included), and every deterministic metric compared between the two
(docs/benchmarks.md, docs/studies.md)."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from tawe_lab.machine import machine_info
from tawe_lab.study import TIMING_KEYS, run_case, run_study
from tawe_lab.study_spec import expand, load_spec

__all__ = ["bench_study"]

SPEC = """
[study]
name = "bench"
base = "active_fixed"
{duration}[axes]
"subject.hand_mass_kg" = [0.3, 0.4, 0.5, 0.6]
"run.seed" = [1, 2]
"""


def _timed(argv: list[str]) -> tuple[float, dict[str, Any]]:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "benchmarks.study", *argv], capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"bench study {argv[0]} failed: {r.stderr[-2000:]}")
    return wall, json.loads(r.stdout)


def _deterministic(summary: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in summary.items() if k not in TIMING_KEYS}


def bench_study(*, quick: bool = False, progress: Any = None, workers: int = 2) -> dict[str, Any]:
    """8 cases of ``examples/active_fixed.toml`` (4 hand masses × 2 seeds) at its own 40 s (8 s
    with ``quick``), every case with its exo-off baseline."""
    duration = 8.0 if quick else 40.0
    prog = progress or (lambda d, t: None)
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "bench.toml"
        spec.write_text(SPEC.format(duration=f"duration_s = {duration}\n" if quick else ""), encoding="utf-8")
        prog(0.0, 2.0)
        serial_s, serial = _timed(["serial", str(spec)])
        prog(1.0, 2.0)
        study_s, study = _timed(["study", str(spec), str(Path(tmp) / "out"), str(workers)])
        prog(2.0, 2.0)
    mismatched = [
        k
        for k, (a, b) in enumerate(zip(serial["summaries"], study["summaries"], strict=True))
        if b is None or _deterministic(a) != _deterministic(b)
    ]
    ratio = study_s / serial_s
    return {
        "bench": "study",
        "what": f"8 cases of active_fixed ({duration:g} s each, with the exo-off baseline): tawe_lab.study on a "
        f"LocalCluster of {workers} process workers against a loop in one process; each a fresh process, timed whole",
        "n_cases": len(serial["summaries"]),
        "case_duration_s": duration,
        "workers": workers,
        "serial_wall_s": serial_s,
        "study_wall_s": study_s,
        "ratio": ratio,
        "goal_ratio_max": 0.6,
        "meets_goal": ratio <= 0.6,
        "serial_case_wall_s_mean": sum(serial["case_wall_s"]) / len(serial["case_wall_s"]),
        "study_case_wall_s_mean": sum(study["case_wall_s"]) / len(study["case_wall_s"]),
        "metrics_equal": not mismatched,
        "mismatched_cases": mismatched,
        "machine": machine_info(),
    }


def _main(argv: list[str]) -> None:
    spec, base = load_spec(argv[1])
    cases = expand(spec, base)
    if argv[0] == "serial":
        recs = [run_case(c.scenario) for c in cases]
        doc = {"summaries": [r["summary"] for r in recs], "case_wall_s": [r["wall_time_s"] for r in recs]}
    else:
        res = run_study(spec, cases, argv[2], workers=int(argv[3]))
        doc = {
            "summaries": [json.loads(r["summary_json"]) if r["summary_json"] else None for r in res.rows],
            "case_wall_s": [r["case_wall_time_s"] for r in res.rows],
        }
    sys.stdout.write(json.dumps(doc))


if __name__ == "__main__":
    _main(sys.argv[1:])
