"""Re-check, against a real `tawe serve --sim` on 127.0.0.1 (and the engine itself), each way the
safety limits could once be made meaningless (issue 17); one PASS/FAIL line per check, exit 1 on
any FAIL. Bounded: a few dozen requests to a service it starts and stops itself.

    .venv/bin/python tools/probe_safety.py
"""

from __future__ import annotations

import json
import math
import sys
from typing import Any

import httpx
import numpy as np

from server.process import service_process
from tawe_engine.errors import ConfigError
from tawe_engine.pipeline import Pipeline, PipelineConfig
from tawe_engine.safety import TAWE_SERVO_TORQUE_CONSTANTS_NM_A, SafetyLimits, SafetySupervisor
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import servo_current_limits

TOKEN = "probe-safety-admin"
results: list[bool] = []


def check(name: str, ok: bool, detail: str = "") -> None:
    results.append(ok)
    print(f"{'PASS' if ok else 'FAIL'}  {name}{f'  ({detail})' if detail and not ok else ''}")


def post(c: httpx.Client, path: str, body: dict[str, Any]) -> httpx.Response:
    return c.post(path, content=json.dumps(body, allow_nan=True), headers={"Content-Type": "application/json"})


def refused(r: httpx.Response, *loc: str | int) -> bool:
    return r.status_code == 422 and any(e["loc"][: len(loc)] == list(loc) for e in r.json()["detail"])


def service_checks(url: str) -> None:
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30.0) as c:
        a = post(c, "/subjects", {"code": "PROBE-A", "kind": "bench"}).json()["id"]
        b = post(c, "/subjects", {"code": "PROBE-B", "kind": "bench"}).json()["id"]
        for name in ("stale_frame_cycles", "corrupt_frame_cycles", "overrun_limit"):
            r = post(c, "/safety-limits", {"subject_id": a, "limits": {name: math.nan}})
            check(f"/safety-limits refuses NaN {name}", refused(r, "body", "limits", name), r.text[:200])
        for name in ("heartbeat_timeout_s", "velocity_max_rad_s", "current_max_a", "overrun_limit", "corrupt_frame_cycles"):
            r = post(c, "/safety-limits", {"subject_id": a, "limits": {name: 1e9}})
            check(f"/safety-limits refuses 1e9 {name}", refused(r, "body", "limits", name), r.text[:200])
        r = post(c, "/safety-limits", {"subject_id": a, "limits": {"rom_hard_rad": [[-20, 20], [-20, 20]]}})
        check("/safety-limits refuses a hard ROM of ±20 rad", refused(r, "body", "limits", "rom_hard_rad"), r.text[:200])
        r = post(c, "/safety-limits", {"subject_id": a, "limits": {"rom_soft_rad": [[-1.0, 1.0]]}})
        check("/safety-limits refuses a ROM list for one DOF", refused(r, "body", "limits", "rom_soft_rad"), r.text[:200])
        check("... and stored none of it", c.get("/safety-limits", params={"subject_id": a}).json() == [])
        for key, v in (("safety.stale_frame_cycles", math.nan), ("safety.heartbeat_timeout_s", 1e9),
                       ("safety.overrun_limit", 1e9), ("pipeline.upstream_stale_cycles", math.nan)):  # fmt: skip
            r = post(c, "/parameter-sets", {"name": "probe", "values": {key: v}})
            check(f"/parameter-sets refuses {key} = {v}", refused(r, "body", "values", key), r.text[:200])
        check("... and stored none of it", c.get("/parameter-sets").json() == [])
        mine = post(c, "/safety-limits", {"subject_id": a, "limits": {"torque_max_nm": 0.7}}).json()
        other = post(c, "/safety-limits", {"subject_id": b, "limits": {"torque_max_nm": 2.0}}).json()
        ses = post(c, "/sessions", {"subject_id": a}).json()["id"]
        sc = {"run": {"duration_s": 10.0}, "controller": {"kind": "off"}, "safety": {"torque_max_nm": 2.0}}
        r = post(c, "/runs", {"session_id": ses, "scenario": sc, "safety_limits_id": other["id"]})
        check("a run refuses another subject's limits", refused(r, "body", "safety_limits_id"), r.text[:200])
        r = post(c, "/runs", {"session_id": ses, "scenario": sc})
        run = r.json()
        ok = r.status_code == 201 and run["safety_limits_id"] == mine["id"] and run["scenario"]["safety"]["torque_max_nm"] == 0.7
        check("a run without limits named uses its subject's latest version", ok, r.text[:300])
        check(
            "... and records which",
            run.get("snapshot", {}).get("safety_limits", {}).get("version") == 1,
            str(run.get("snapshot")),
        )
        post(c, f"/runs/{run['id']}/stop", {})


def engine_checks() -> None:
    sc = parse_scenario(
        {"controller": {"kind": "servo_position"}, "servos": {"current_limit_a": [3.2, 3.2]}, "safety": {"torque_max_nm": 0.5}}
    )
    eff = servo_current_limits(sc)
    kt = TAWE_SERVO_TORQUE_CONSTANTS_NM_A
    check(
        "servo-position mode: the servos' Current Limit holds torque_max_nm",
        all(i * k <= 0.5 + 1e-12 for i, k in zip(eff, kt)),
        f"{eff} A",
    )
    for bad in ({"current_limit_a": [3.3, 1.0]},):
        try:
            parse_scenario({"servos": bad})
            check("a servo Current Limit beyond the XM430's 3.21 A is refused", False)
        except ConfigError:
            check("a servo Current Limit beyond the XM430's 3.21 A is refused", True)
    p = Pipeline(PipelineConfig(controller_kind="pd", safety=SafetyLimits(ramp_s=1.0)))
    p.command("arm")
    for change, what in (({"safety.ramp_s": 0.1}, "a shorter ramp_s"), ({"safety.stale_frame_cycles": math.nan}, "NaN stale_frame_cycles"),
                         ({"safety.overrun_limit": math.nan}, "NaN overrun_limit")):  # fmt: skip
        try:
            p.update_parameters(change)
            check(f"a live change of {what} while armed is refused", False)
        except ConfigError:
            check(f"a live change of {what} while armed is refused", True)
    z = np.zeros(2)
    trip = SafetySupervisor(SafetyLimits()).check(z, z, z, 0, math.nan, 0)
    check("a NaN heartbeat age trips", trip is not None and trip[0] == "heartbeat", str(trip))


def main() -> int:
    engine_checks()
    with service_process(TOKEN) as url:
        service_checks(url)
    print(f"{sum(results)} passed, {len(results) - sum(results)} failed")
    return 0 if all(results) else 1


if __name__ == "__main__":
    sys.exit(main())
