"""``tawe bench estop``: the dashboard's E-STOP, key press to the engine's safe state.

`tawe serve --sim` in its own process and Debian's Chromium (headless, through Playwright) on the
live run console of a simulated run; each trial arms and starts a run from the keyboard, lets the
live charts draw for ``settle_s``, presses Escape and reads what the console measured:

- ``key_to_engine_safe_ms``: the key event's timestamp to the end of the engine cycle that
  switched torque off (the worker's own wall-clock timestamp, ``X-TAWE-Safe-At-Epoch-Ms``; the
  browser and the service share this machine's clock);
- split into ``input_delay_ms`` (the key waiting for the page's thread), ``to_service_ms`` (key
  to the request arriving at the service, so including the input delay) and
  ``service_to_safe_ms`` (request arrival to the engine safe), itself split into
  ``service_to_sent_ms`` (arrival to the e-stop leaving for the engine: routing, auth) and
  ``sent_to_safe_ms`` (the engine: the pipe, the wait for its next cycle, that cycle);
- with the E-STOP relay (server.estop_relay, the default; ``relayed`` 1.0 per trial that went
  through it): ``to_relay_ms`` (key to the relay's receipt of the page's WebSocket frame) and
  ``relay_to_safe_ms`` (its receipt to the engine safe: the signal, the wait for the next cycle,
  that cycle); the REST request goes out right after it and finds the engine safe;
- ``request_total_ms``: the whole request as the page saw it (the run ended and stored too).

Then an admin clears the E-STOP over REST and the next trial starts. Two conditions: the run
console alone, and with the 3D view (viser, software WebGL here) open as well. Goal (issue #9):
key press to safe ≤ 100 ms on localhost.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.browser import chromium_path, launch, sign_in
from server.client import LabClient
from server.process import service_process
from tawe_lab.example_scenarios import load_example
from tawe_lab.machine import cpu_burners, machine_info
from tawe_lab.protocols import SHARED_HOST_SAFETY

__all__ = ["bench_estop"]

ROOT = Path(__file__).resolve().parents[1]
GOAL_MS = 100.0
KEYS: tuple[str, ...] = ("key_to_engine_safe_ms", "input_delay_ms", "to_service_ms", "service_to_safe_ms")
KEYS += ("service_to_sent_ms", "sent_to_safe_ms", "to_relay_ms", "relay_to_safe_ms", "request_total_ms")
ATTRS = {k: "data-" + k.replace("_", "-") for k in KEYS[1:]}  # the console's dataset names
ATTRS["request_total_ms"] = "data-total-ms"


def _summary(values: list[float | None]) -> dict[str, float | None]:
    a = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"p50": None, "p90": None, "max": None, "mean": None}
    return {"p50": float(np.median(a)), "p90": float(np.percentile(a, 90)), "max": float(a.max()), "mean": float(a.mean())}


def bench_estop(*, quick: bool = False, progress: Any = None, load: int = 0, relay: bool = True) -> dict[str, Any]:
    """12 trials per condition; 3 with ``quick``, and the console alone; with ``load``
    CPU-burning processes beside the service, the browser and the engine all along; with
    ``relay=False`` the service runs without its E-STOP relay (the REST request alone)."""
    from playwright.sync_api import expect, sync_playwright

    chromium_path()  # a clear error before the service starts when it is missing
    prog = progress or (lambda d, t: None)
    trials = 3 if quick else 12
    settle_s = 2.0
    conditions = ("console",) if quick else ("console", "console_and_3d_view")
    token = "bench-estop-admin"
    sc = load_example("active_fixed")
    sc["run"]["duration_s"] = 120.0
    sc["safety"] = {**sc.get("safety", {}), **SHARED_HOST_SAFETY}
    out: dict[str, Any] = {}
    done, total = 0, trials * len(conditions)
    with (
        cpu_burners(load),
        service_process(token, with_viewer=not quick, with_relay=relay) as url,
        LabClient(url, token) as lab,
        sync_playwright() as pw,
    ):
        subj = lab.create_subject("BENCH-ESTOP", notes="tawe bench estop", kind="bench")
        ses = lab.create_session(subj["id"])
        browser = launch(pw)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 1000})
            sign_in(page, url, token)
            for cond in conditions:
                rows: list[dict[str, float | None]] = []
                for _ in range(trials):
                    rid = lab.create_run(ses["id"], sc)["id"]
                    page.goto(f"{url}/ui/#/run/{rid}")
                    expect(page.get_by_test_id("run-state")).to_have_text("created", timeout=60_000)
                    if cond == "console_and_3d_view":
                        page.get_by_test_id("show-viewer").click()
                        frame = page.frame_locator('[data-testid="viewer"]')
                        expect(frame.locator("canvas").first).to_be_visible(timeout=30_000)
                    page.locator("h3").first.click()  # focus the page, not a field: the keys are shortcuts
                    for key, state in (("a", "armed"), ("s", "running")):
                        page.keyboard.press(key)
                        expect(page.get_by_test_id("run-state")).to_have_text(state, timeout=60_000)
                    n = int(settle_s * 30)
                    page.wait_for_function(
                        f"() => Number(document.querySelector('[data-testid=live-chart]').dataset.frames) > {n}",
                        timeout=60_000,
                    )
                    page.keyboard.press("Escape")
                    expect(page.get_by_test_id("run-state")).to_have_text("aborted", timeout=10_000)
                    el = page.get_by_test_id("estop-latency")
                    row: dict[str, float | None] = {
                        "key_to_engine_safe_ms": float(el.inner_text()),
                        "relayed": float(el.get_attribute("data-relay") == "1"),
                    }
                    for k, attr in ATTRS.items():
                        v = el.get_attribute(attr)
                        row[k] = float(v) if v is not None else None  # not on this trial's path
                    rows.append(row)
                    lab.clear_estop(rid)
                    done += 1
                    prog(done, total)
                safe = [r["key_to_engine_safe_ms"] for r in rows]
                out[cond] = {
                    "trials": rows,
                    **{k: _summary([r[k] for r in rows]) for k in KEYS},
                    "relayed_fraction": float(np.mean([r["relayed"] for r in rows])),
                    "within_goal_fraction": float(np.mean([v is not None and v <= GOAL_MS for v in safe])),
                }
        finally:
            browser.close()
    return {
        "benchmark": "estop",
        "load_processes": load,
        "estop_relay": relay,
        "goal_ms": GOAL_MS,
        "trials_per_condition": trials,
        "settle_s": settle_s,
        "conditions": out,
        "machine": machine_info(),
    }
