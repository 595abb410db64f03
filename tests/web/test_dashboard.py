"""The dashboard in Debian's headless Chromium driven by Playwright, against ``tawe serve`` in
its own process (sim mode, a fresh SQLite file): sign in, create a subject, start a 10 s
simulated run (40 s, e-stopped long before), watch the live chart change, press E-STOP, see the 3D view render, press E-STOP on the keyboard, see the run aborted;
a viewer token sees the console with every control disabled, and its 3D view's toggles are its own. Screenshots are kept in
results/screenshots/ (and the live console one in docs/img/ when TAWE_DOCS_SCREENSHOT=1)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import time
import urllib.error
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from playwright.sync_api import Page, expect, sync_playwright

from benchmarks.browser import launch, sign_in
from benchmarks.estop import ATTRS as ESTOP_ATTRS
from server.process import service_process
from server.session_report import fmt
from tawe_lab.protocols import SHARED_HOST_SAFETY

pytestmark = [pytest.mark.browser, pytest.mark.realtime]  # Chromium against the service and its workers

ROOT = Path(__file__).resolve().parents[2]
SHOTS = ROOT / "results" / "screenshots"
TOKEN = "dashboard-test-admin-token"
CSP_VIOLATIONS: list[str] = []


@pytest.fixture(scope="module")
def db_url(tmp_path_factory: pytest.TempPathFactory) -> str:
    return f"sqlite:///{tmp_path_factory.mktemp('db') / 'tawe.db'}"


@pytest.fixture(scope="module")
def base_url(db_url: str) -> Iterator[str]:
    with service_process(TOKEN, db_url=db_url, with_viewer=True) as url:
        yield url


@pytest.fixture(autouse=True)
def no_csp_violations() -> Iterator[None]:
    """Every page of every test: the service's Content-Security-Policy blocked nothing."""
    CSP_VIOLATIONS.clear()
    yield
    assert CSP_VIOLATIONS == []


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    with sync_playwright() as p:
        b = launch(p)  # Debian's chromium, software WebGL for the 3D view
        yield b
        b.close()


def api(base_url: str, path: str, body: dict[str, object] | None = None) -> object:
    import urllib.request

    req = urllib.request.Request(
        f"{base_url}{path}",
        data=None if body is None else json.dumps(body).encode(),
        headers={"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"},
    )
    return json.loads(urllib.request.urlopen(req).read())


def refusal(base_url: str, path: str, body: dict[str, object]) -> tuple[int, str]:
    """POST ``body`` to ``path`` expecting a refusal: (status, the service's detail)."""
    try:
        api(base_url, path, body)
    except urllib.error.HTTPError as err:
        return err.code, str(json.loads(err.read()).get("detail", ""))
    raise AssertionError(f"POST {path} was not refused")


def signed_in_page(browser: object, base_url: str, token: str) -> Page:
    """A new page signed in with ``token``, its console watched for CSP violations."""
    page: Page = browser.new_page(viewport={"width": 1280, "height": 1000})  # type: ignore[attr-defined]
    # the service's Content-Security-Policy (server.guard) must not block anything the page uses
    page.on("console", lambda m: CSP_VIOLATIONS.append(m.text) if "Content Security Policy" in m.text else None)
    sign_in(page, base_url, token)
    return page


def signed_in_with_subject(browser: object, base_url: str, code: str) -> Page:
    """A new page, signed in as the admin, on the subjects page with bench subject ``code`` added
    through the form: a simulated subject, whose runs need neither consent nor a pre-session
    checklist (the clinical session's test walks those). An E-STOP latched by an earlier test is
    cleared first: no run could be created otherwise."""
    health = api(base_url, "/health")
    if isinstance(health, dict) and health.get("estop_latched"):
        api(base_url, f"/runs/{health['estop_latched']['run_id']}/clear-estop", {})
    page = signed_in_page(browser, base_url, TOKEN)
    page.get_by_test_id("subject-code").fill(code)
    page.get_by_test_id("subject-diagnosis").select_option("essential_tremor")
    page.get_by_test_id("subject-kind").select_option("bench")
    page.get_by_test_id("add-subject").click()
    expect(page.get_by_test_id(f"consent-{code}")).to_have_text("bench: not needed")
    return page


def test_a_run_from_the_browser_with_a_keyboard_estop(base_url: str, browser: object) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    page = signed_in_with_subject(browser, base_url, "P-WEB-1")
    assert TOKEN not in page.url  # the token stays out of URLs
    page.goto(f"{base_url}/ui/#/new")
    page.get_by_test_id("run-example").select_option("active_fixed")
    page.get_by_test_id("field-run-duration_s").fill("40")
    page.get_by_test_id("field-run-duration_s").dispatch_event("change")
    sc = json.loads(page.get_by_test_id("scenario-json").input_value())
    assert sc["run"]["duration_s"] == 40 and sc["controller"]["kind"] == "iorac"
    # the UI is under test here, not the engine's timing: in CI the browser's software WebGL,
    # the service and the engine share two cores, and the default 100 ms heartbeat and 5-miss
    # overrun limit can trip the run before the test presses E-STOP
    sc["safety"] = {**sc.get("safety", {}), **SHARED_HOST_SAFETY}
    page.get_by_test_id("scenario-json").fill(json.dumps(sc, indent=2))
    page.get_by_test_id("create-run").click()
    expect(page.get_by_test_id("run-state")).to_have_text("created", timeout=30_000)
    # keyboard only from here: a = arm, s = start, Escape = E-STOP
    page.locator("body").click()
    for key, state in (("a", "armed"), ("s", "running")):
        deadline_ms = 60_000 if key == "a" else 10_000  # the first arm waits for the worker's warm-up
        for _ in range(deadline_ms // 500):
            page.keyboard.press(key)
            try:
                expect(page.get_by_test_id("run-state")).to_have_text(state, timeout=500)
                break
            except AssertionError:
                continue
        expect(page.get_by_test_id("run-state")).to_have_text(state)
    chart = page.get_by_test_id("live-chart")
    page.wait_for_function("() => Number(document.querySelector('[data-testid=live-chart]').dataset.frames) > 30", timeout=10_000)
    n1 = int(chart.get_attribute("data-frames") or 0)
    # frames keep arriving (≈ 30 a second; waited for, not timed: this VM stalls)
    page.wait_for_function(
        f"() => Number(document.querySelector('[data-testid=live-chart]').dataset.frames) > {n1 + 10}", timeout=10_000
    )
    # the tremor as numbers, live (the last 2 s of the true angle: this is a simulation)
    now = page.get_by_test_id("tremor-now")
    expect(now).to_have_text(
        re.compile(
            r"^Tremor now \(3-12 Hz, the last 2 s, true angle\): WFE \d+\.\d\d° RMS, peak \d+\.\d Hz · RUD \d+\.\d\d° RMS,"
        )
    )
    peak = float(re.findall(r"peak (\d+\.\d) Hz", now.inner_text())[0])
    assert 3.0 <= peak <= 12.0
    page.screenshot(path=str(SHOTS / "live_console.png"))
    if os.environ.get("TAWE_DOCS_SCREENSHOT") == "1":
        page.screenshot(path=str(ROOT / "docs" / "img" / "live_console.png"))
    expect(page.get_by_test_id("estop")).to_be_enabled()
    page.keyboard.press("Escape")
    expect(page.get_by_test_id("run-state")).to_have_text("aborted", timeout=5_000)
    el = page.get_by_test_id("estop-latency")
    safe_ms, total_ms = float(el.inner_text()), float(el.get_attribute("data-total-ms") or "nan")
    assert 0 < safe_ms <= total_ms  # reported, not judged here (no wall-clock asserts in tests)
    split = {k: float(el.get_attribute(attr) or "nan") for k, attr in ESTOP_ATTRS.items()}  # as tawe bench estop
    # it went through the E-STOP relay first (server.estop_relay): key -> relay -> engine safe;
    # the REST request follows it (the split of its own path is for a service without a relay)
    assert el.get_attribute("data-relay") == "1" and split["input_delay_ms"] <= split["to_service_ms"]
    assert split["to_relay_ms"] + split["relay_to_safe_ms"] == pytest.approx(safe_ms, abs=0.15)
    assert all(np.isnan(split[k]) for k in ("service_to_safe_ms", "service_to_sent_ms", "sent_to_safe_ms"))
    (SHOTS / "estop_latency.json").write_text(
        json.dumps({"key_to_engine_safe_ms": safe_ms, **{k: v if np.isfinite(v) else None for k, v in split.items()}}) + "\n"
    )
    page.get_by_test_id("events").wait_for()
    expect(page.get_by_test_id("events")).to_contain_text("trip", timeout=5_000)
    # the E-STOP is latched (DESIGN.md §6): shown in the header, an admin may clear it here
    expect(page.get_by_test_id("estop-latched")).to_be_visible(timeout=5_000)
    expect(page.get_by_test_id("clear-estop")).to_be_enabled()
    page.screenshot(path=str(SHOTS / "after_estop.png"))
    # the 3D view renders in its frame (viser's own client, served by the service's viser server)
    page.get_by_test_id("show-viewer").click()
    page.get_by_test_id("viewer").scroll_into_view_if_needed()
    viewer = page.frame_locator('[data-testid="viewer"]')
    expect(viewer.locator("canvas").first).to_be_visible(timeout=20_000)
    expect(viewer.get_by_text("exoskeleton", exact=True)).to_be_attached(timeout=20_000)  # its GUI: connected
    expect(viewer.get_by_text("no active run: the device at rest")).to_be_attached(timeout=10_000)  # drawn at once
    page.wait_for_timeout(1500)
    page.screenshot(path=str(SHOTS / "viewer_3d.png"))
    if os.environ.get("TAWE_DOCS_SCREENSHOT") == "1":  # the forearm, hand and exoskeleton meshes
        page.get_by_test_id("viewer").screenshot(path=str(ROOT / "docs" / "img" / "viewer_3d.png"))
    page.close()
    assert CSP_VIOLATIONS == []  # the charts, the relay's socket, the 3D view's frame: all allowed


def test_a_viewer_sees_everything_but_cannot_change_state(base_url: str, browser: object, db_url: str) -> None:
    # a viewer token, issued over the database of the running service
    from sqlmodel import create_engine

    from server.auth import issue_token

    viewer = issue_token(create_engine(db_url), "watcher", "viewer")
    page = browser.new_page()  # type: ignore[attr-defined]
    sign_in(page, base_url, viewer)
    expect(page.locator("#who")).to_contain_text("read only")
    expect(page.get_by_test_id("add-subject")).to_be_disabled()
    runs = api(base_url, "/runs")
    assert isinstance(runs, list)
    page.goto(f"{base_url}/ui/#/run/{runs[-1]['id']}")
    for tid in ("arm", "start", "stop", "estop"):
        expect(page.get_by_test_id(tid)).to_be_disabled()
    expect(page.get_by_test_id("live-chart")).to_be_visible()
    # the first test's E-STOP is latched: the viewer sees it, and cannot clear it
    expect(page.get_by_test_id("estop-latched")).to_be_visible()
    expect(page.get_by_test_id("clear-estop")).to_be_disabled()
    page.screenshot(path=str(SHOTS / "viewer_console.png"))
    # the 3D view opens for a viewer too (through the service, with a ticket of its sign-in);
    # its toggles are its own: the same view in an admin's browser keeps its own state
    other = browser.new_page()  # type: ignore[attr-defined]
    sign_in(other, base_url, TOKEN)
    other.goto(f"{base_url}/ui/#/run/{runs[-1]['id']}")
    boxes = []
    for p in (page, other):
        p.get_by_test_id("show-viewer").click()
        box = p.frame_locator('[data-testid="viewer"]').get_by_label("forearm and hand")
        expect(box).to_be_checked(timeout=20_000)
        boxes.append(box)
    boxes[0].uncheck(force=True)
    expect(boxes[0]).not_to_be_checked()
    other.wait_for_timeout(1000)
    expect(boxes[1]).to_be_checked()
    other.close()
    page.close()
    # an admin clears it from the console; the header badge goes
    admin = browser.new_page()  # type: ignore[attr-defined]
    sign_in(admin, base_url, TOKEN)
    admin.goto(f"{base_url}/ui/#/run/{runs[-1]['id']}")
    admin.get_by_test_id("clear-estop").click()
    expect(admin.get_by_test_id("estop-latched")).to_be_hidden(timeout=5_000)
    health = api(base_url, "/health")
    assert isinstance(health, dict) and health["estop_latched"] is None
    admin.close()


def test_parameter_sets_and_limits_forms_then_a_run_with_them_and_its_history(base_url: str, browser: object) -> None:
    def get(path: str) -> object:
        return api(base_url, path)

    page = signed_in_with_subject(browser, base_url, "P-WEB-2")
    page.goto(f"{base_url}/ui/#/sets")
    # a parameter set: a value the engine refuses is shown next to its row, then corrected
    page.get_by_test_id("ps-name").fill("soft-gains")
    row = page.locator(".ps-row").first
    row.locator(".ps-key").fill("controller.k_chi")
    expect(row.locator(".ps-value")).to_have_attribute("placeholder", "default [0.25,0.25]")  # from the engine's catalogue
    expect(row.locator(".ps-hint")).to_have_text(" may change while running")
    page.get_by_test_id("ps-add-row").click()
    bad = page.locator(".ps-row").nth(1)
    bad.locator(".ps-key").fill("wki.model")
    bad.locator(".ps-value").fill('"huge"')
    row.locator(".ps-value").fill("[0.2, 0.2]")
    page.get_by_test_id("ps-save").click()
    expect(bad.locator(".field-error")).to_contain_text("must be one of full, simplified")
    expect(row.locator(".field-error")).to_have_text("")
    bad.locator(".ps-value").fill('"simplified"')
    page.get_by_test_id("ps-save").click()
    expect(page.locator("table").first).to_contain_text("soft-gains v1")
    # safety limits of the subject: out of range is shown at the field, then saved
    page.get_by_test_id("limits-subject").select_option(label="P-WEB-2")
    page.get_by_test_id("limit-torque_max_nm").fill("3")
    page.get_by_test_id("limits-save").click()
    expect(page.get_by_test_id("limit-error-torque_max_nm")).to_contain_text("less than or equal to 2")
    page.get_by_test_id("limit-torque_max_nm").fill("1.5")
    page.get_by_test_id("limit-overrun_limit").fill("25")  # this VM's stalls (see the first test)
    page.get_by_test_id("limit-heartbeat_timeout_s").fill("0.5")
    page.get_by_test_id("limits-save").click()
    expect(page.get_by_test_id("limit-error-torque_max_nm")).to_have_text("")
    page.screenshot(path=str(SHOTS / "parameters_and_limits.png"))
    # a run with both, chosen on the new-run page
    page.goto(f"{base_url}/ui/#/new")
    page.get_by_test_id("run-subject").select_option(label="P-WEB-2")
    page.get_by_test_id("run-example").select_option("active_fixed")
    page.get_by_test_id("run-parameter-set").select_option(index=1)
    expect(page.get_by_test_id("run-safety-limits")).to_contain_text("torque ≤ 1.5 N·m")
    page.get_by_test_id("run-safety-limits").select_option(index=1)
    page.get_by_test_id("field-run-duration_s").fill("8")
    page.get_by_test_id("field-run-duration_s").dispatch_event("change")
    page.get_by_test_id("create-run").click()
    expect(page.get_by_test_id("run-state")).to_have_text("created", timeout=30_000)
    rid = int(page.url.rsplit("/", 1)[1])
    run = get(f"/runs/{rid}")
    assert isinstance(run, dict) and run["parameter_set_id"] and run["safety_limits_id"]
    page.get_by_test_id("arm").click()
    expect(page.get_by_test_id("run-state")).to_have_text("armed", timeout=60_000)
    page.get_by_test_id("start").click()
    expect(page.get_by_test_id("run-state")).to_have_text("running", timeout=10_000)
    # the live console's charts: angles, tremor power, torques, WKI, timing
    for cid in ("angles", "tremor", "torque", "wki", "timing"):
        expect(page.get_by_test_id(f"chart-{cid}").locator("canvas")).to_be_visible()
    page.get_by_test_id("marker-label").fill("block 1")
    page.get_by_test_id("marker-label").press("Enter")
    expect(page.get_by_test_id("events")).to_contain_text("block 1", timeout=5_000)
    page.wait_for_timeout(2500)  # a few seconds of suppression for the history's tremor windows
    page.locator("h2").first.click()  # focus off the marker field: keys are commands again
    page.keyboard.press("x")  # keyboard stop
    expect(page.get_by_test_id("run-state")).to_have_text("stopped", timeout=10_000)
    # its history: the whole run, the tremor power of every 2 s window, the events
    page.goto(f"{base_url}/ui/#/history")
    page.locator(f'a[href="#/run/{rid}"]').click()
    charts = page.get_by_test_id("live-chart")
    expect(charts).to_have_attribute("data-mode", "history")
    page.wait_for_function(
        "() => Number(document.querySelector('[data-testid=live-chart]').dataset.frames) > 100", timeout=10_000
    )
    expect(page.get_by_test_id("events")).to_contain_text("block 1")
    tremor, done = get(f"/runs/{rid}/tremor?window_s=2"), get(f"/runs/{rid}")
    assert isinstance(tremor, dict) and isinstance(done, dict)
    assert len(tremor["t_s"]) == done["sample_count"] // 500 > 0  # one per 2 s window
    page.screenshot(path=str(SHOTS / "run_history.png"), full_page=True)
    if os.environ.get("TAWE_DOCS_SCREENSHOT") == "1":
        page.screenshot(path=str(ROOT / "docs" / "img" / "run_history.png"), full_page=True)
    # replay it with its own parameters: a new run, shown with the original overlaid, no difference
    page.get_by_test_id("replay").click()
    expect(page.get_by_test_id("replay-of")).to_contain_text(f"Replay of run {rid}", timeout=10_000)
    expect(page.get_by_test_id("live-chart")).to_have_attribute("data-mode", "history", timeout=60_000)
    expect(page.get_by_test_id("replay-of")).to_contain_text("largest difference from it: 0.00e+0")
    expect(page.get_by_test_id("chart-angles")).to_contain_text("WFE original")
    page.screenshot(path=str(SHOTS / "replay_overlay.png"), full_page=True)
    page.close()


def test_a_blinded_randomized_protocol_outlives_its_page(base_url: str, browser: object, db_url: str) -> None:
    """Issue #22's acceptance: an operator starts a blinded, randomized five-block protocol from
    the dashboard, answers its prompt, closes the page during block 2 and opens it again: the
    protocol is still running, its conditions hidden; after it ends the summary shows the
    unblinded reduction per condition."""
    from sqlmodel import create_engine

    from server.auth import issue_token

    admin = signed_in_with_subject(browser, base_url, "P-WEB-3")
    admin.close()
    subjects = api(base_url, "/subjects")
    assert isinstance(subjects, list)
    sid = next(x["id"] for x in subjects if x["code"] == "P-WEB-3")
    # limits for this VM's stalls (the forms are tested above): five runs back to back on two
    # cores trip the 5-miss overrun limit now and then, which ends a protocol by design
    api(base_url, "/safety-limits", {"subject_id": sid, "limits": dict(SHARED_HOST_SAFETY)})
    operator = issue_token(create_engine(db_url), "olivia", "operator")

    page = signed_in_page(browser, base_url, operator)
    page.goto(f"{base_url}/ui/#/new")
    page.get_by_test_id("run-subject").select_option(label="P-WEB-3")
    page.get_by_test_id("run-safety-limits").select_option(index=1)
    page.get_by_test_id("protocol-block-s").fill("5")  # the form's least
    page.get_by_test_id("protocol-pairs").fill("2")  # off, then passive and active twice: five blocks
    page.get_by_test_id("protocol-rest-s").fill("0")
    page.get_by_test_id("protocol-seed").fill("3")
    page.get_by_test_id("protocol-blind").check()
    page.get_by_test_id("start-protocol").click()
    # the prompt before the first block: the operator answers it
    expect(page.get_by_test_id("protocol-prompt-box")).to_contain_text("rest the arm", timeout=30_000)
    page.get_by_test_id("protocol-continue").click()
    expect(page.get_by_test_id("protocol-state")).to_contain_text("block 2 of 5", timeout=60_000)
    pid = int(page.url.rsplit("/", 1)[1])
    page.close()  # the browser goes; the protocol does not
    page = signed_in_page(browser, base_url, operator)
    page.goto(f"{base_url}/ui/#/protocol/{pid}")
    expect(page.get_by_test_id("protocol-state")).to_contain_text("running — conditions blinded")
    for b in range(1, 6):
        expect(page.get_by_test_id(f"protocol-condition-{b}")).to_have_text("blinded")
    expect(page.get_by_test_id("protocol-reduction")).to_contain_text("shown when the protocol ends")
    page.screenshot(path=str(SHOTS / "protocol_blinded.png"))
    expect(page.get_by_test_id("protocol-state")).to_contain_text("complete", timeout=240_000)
    # unblinded at the end: the order drawn from the seed, each block's state, the summary
    order = [page.get_by_test_id(f"protocol-condition-{b}").inner_text() for b in range(1, 6)]
    assert sorted(order) == ["active", "active", "off", "passive", "passive"]
    assert order[:3] != ["off", "passive", "active"] or order[3:] != ["passive", "active"]  # seed 3 reorders
    for b in range(1, 6):
        expect(page.get_by_test_id(f"protocol-block-{b}")).to_have_text("stopped" if order[b - 1] == "off" else "completed")
    for cond in ("passive", "active"):
        red = page.get_by_test_id(f"reduction-{cond}").inner_text()
        wfe = float(red.split("%")[0])
        assert 50.0 < wfe < 100.0, (cond, red)
    page.screenshot(path=str(SHOTS / "protocol.png"))
    # the subject's page: one session holding the five runs
    page.goto(f"{base_url}/ui/#/subjects")
    page.get_by_test_id("subject-P-WEB-3").click()
    expect(page.locator(".session")).to_have_count(1)
    expect(page.locator(".session tbody tr")).to_have_count(5)
    page.close()


def sign_in_with_password(page: Page, name: str, password: str) -> None:
    page.get_by_test_id("user-name").fill(name)
    page.get_by_test_id("password").fill(password)
    page.get_by_test_id("sign-in").click()


def test_a_clinician_signs_in_with_a_password(base_url: str, browser: object) -> None:
    """First start: the set-up link names the first admin; they add a clinician with a password;
    the clinician signs in with it (no token anywhere), changes it, signs out; a wrong password
    is refused with a message."""
    page = browser.new_page()  # type: ignore[attr-defined]
    page.goto(f"{base_url}/ui/")
    expect(page.get_by_test_id("setup-note")).to_be_visible()
    page.goto(f"{base_url}/ui/#/setup?code={TOKEN}")  # what `tawe serve` prints at the first start
    expect(page.get_by_test_id("setup-code")).to_have_value(TOKEN)
    assert "code=" not in page.url  # it leaves the address bar at once
    page.get_by_test_id("setup-name").fill("a.clinician")
    page.get_by_test_id("setup-password").fill("plum orchard at dusk")
    page.get_by_test_id("setup-password2").fill("plum orchard at dusk")
    page.get_by_test_id("setup-submit").click()
    expect(page.locator("#who")).to_contain_text("a.clinician (admin)")
    page.get_by_test_id("account").click()
    page.get_by_test_id("new-user-name").fill("nurse.c")
    page.get_by_test_id("new-user-role").select_option("operator")
    page.get_by_test_id("new-user-password").fill("seven quiet lanterns")
    page.get_by_test_id("add-user").click()
    expect(page.get_by_test_id("users")).to_contain_text("nurse.c")
    page.screenshot(path=str(SHOTS / "account_admin.png"))
    page.get_by_test_id("sign-out").click()
    expect(page.get_by_test_id("sign-in")).to_be_visible()
    # the clinician: a wrong password first
    sign_in_with_password(page, "nurse.c", "seven loud lanterns")
    expect(page.get_by_test_id("sign-in-error")).to_contain_text("wrong user name or password")
    sign_in_with_password(page, "nurse.c", "seven quiet lanterns")
    expect(page.locator("#who")).to_contain_text("nurse.c (operator)")
    page.get_by_test_id("account").click()

    def change_password(new: str) -> None:
        page.get_by_test_id("new-password").fill(new)
        page.get_by_test_id("new-password2").fill(new)
        page.get_by_test_id("change-password").click()

    page.get_by_test_id("current-password").fill("seven quiet lanterns")
    change_password("Password2026!")
    expect(page.get_by_test_id("password-result")).to_contain_text("common")  # the policy, in words
    change_password("amber tide pools")
    expect(page.get_by_test_id("password-result")).to_contain_text("Password changed")
    page.get_by_test_id("sign-out").click()
    sign_in_with_password(page, "nurse.c", "amber tide pools")
    expect(page.locator("#who")).to_contain_text("nurse.c (operator)")
    page.close()


def test_bench_estop_measures_each_trial_consistently() -> None:
    """`tawe bench estop --quick --no-relay` (its own process: this module's browser holds
    Playwright's loop in this one), three trials through the REST request alone (the relay's
    path is the dashboard test's): every part of the split is there and they add up (the values
    themselves are this machine's, reported, not judged here)."""
    import subprocess
    import sys

    from benchmarks.estop import KEYS

    cmd = [sys.executable, "-m", "tawe_cli", "bench", "estop", "--quick", "--no-relay"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads(r.stdout)
    assert doc["benchmark"] == "estop" and doc["goal_ms"] == 100.0 and set(doc["conditions"]) == {"console"}
    assert doc["estop_relay"] is False
    cond = doc["conditions"]["console"]
    assert len(cond["trials"]) == 3 and 0.0 <= cond["within_goal_fraction"] <= 1.0 and cond["relayed_fraction"] == 0.0
    relay_keys = {"to_relay_ms", "relay_to_safe_ms"}
    for t in cond["trials"]:
        assert set(t) == {*KEYS, "relayed"} and t["relayed"] == 0.0 and all(t[k] is None for k in relay_keys)
        assert all(v >= 0.0 for k, v in t.items() if k not in relay_keys)
        assert t["input_delay_ms"] <= t["to_service_ms"]
        assert t["service_to_sent_ms"] + t["sent_to_safe_ms"] == pytest.approx(t["service_to_safe_ms"], abs=0.2)
        assert t["to_service_ms"] + t["service_to_safe_ms"] == pytest.approx(t["key_to_engine_safe_ms"], abs=0.2)
    for k in KEYS:
        s = cond[k]
        if k in relay_keys:
            assert s == {"p50": None, "p90": None, "max": None, "mean": None}
            continue
        assert s["p50"] <= s["p90"] <= s["max"]


def test_a_clinician_adds_a_subject_with_consent_exports_and_withdraws_them(base_url: str, browser: object) -> None:
    """Issue #24's subjects: a person added from the form without consent shows none on file and
    cannot run (409, said on the form); consent recorded on their page; the ZIP downloaded; the
    withdrawal confirmed by typing the code leaves them gone from the list."""
    import io
    import zipfile

    page = signed_in_page(browser, base_url, TOKEN)
    page.get_by_test_id("subject-code").fill("ET-WEB-9")
    page.get_by_test_id("subject-yob").fill("1948")
    page.get_by_test_id("subject-diagnosis").select_option("essential_tremor")
    page.get_by_test_id("subject-side").select_option("left")
    page.get_by_test_id("add-subject").click()
    expect(page.get_by_test_id("consent-ET-WEB-9")).to_have_text("none on file")
    sid = next(x["id"] for x in api(base_url, "/subjects") if x["code"] == "ET-WEB-9")  # type: ignore[attr-defined, index]
    ses = api(base_url, "/sessions", {"subject_id": sid, "medication_state": "off"})
    try:
        api(base_url, "/runs", {"session_id": ses["id"], "scenario": {}})  # type: ignore[index]
        raise AssertionError("a run without consent was created")
    except urllib.error.HTTPError as err:
        assert err.code == 409 and "no consent on file" in json.loads(err.read())["detail"]
    page.get_by_test_id("subject-ET-WEB-9").click()
    expect(page.get_by_test_id("subject-profile")).to_contain_text(
        "born 1948 · undisclosed · handedness unknown · essential tremor"
    )
    expect(page.get_by_test_id("consent-list")).to_have_text("No consent on file: no run can start.")
    page.get_by_test_id("consent-version").fill("ICF-2.1")
    page.get_by_test_id("consent-date").fill("2026-12-02")
    page.get_by_test_id("record-consent").click()
    expect(page.get_by_test_id("consent-list")).to_contain_text("ICF-2.1, signed 2026-12-02, recorded by admin")
    expect(page.get_by_test_id(f"session-{ses['id']}")).to_contain_text("medication off")  # type: ignore[index]
    page.screenshot(path=str(SHOTS / "subject_page.png"), full_page=True)
    if os.environ.get("TAWE_DOCS_SCREENSHOT") == "1":
        page.screenshot(path=str(ROOT / "docs" / "img" / "subject_page.png"), full_page=True)
    with page.expect_download() as dl:
        page.get_by_test_id("export-subject").click()
    zf = zipfile.ZipFile(io.BytesIO(Path(dl.value.path()).read_bytes()))
    doc = json.loads(zf.read("subject.json"))
    assert doc["subject"]["code"] == "ET-WEB-9" and [c["form_version"] for c in doc["consents"]] == ["ICF-2.1"]
    page.once("dialog", lambda d: d.accept("ET-WEB-9"))
    page.get_by_test_id("withdraw-subject").click()
    expect(page).to_have_url(f"{base_url}/ui/#/subjects")
    expect(page.locator("tbody")).not_to_contain_text("ET-WEB-9")
    page.screenshot(path=str(SHOTS / "subjects.png"), full_page=True)
    if os.environ.get("TAWE_DOCS_SCREENSHOT") == "1":
        page.screenshot(path=str(ROOT / "docs" / "img" / "subjects.png"), full_page=True)
    assert all(x["code"] != "ET-WEB-9" for x in api(base_url, "/subjects"))  # type: ignore[attr-defined]
    page.close()


def _run_from_the_page(
    page: Page, base_url: str, sid: int, example: str, seconds: float, edit: dict[str, object] | None = None
) -> int:
    """A run of session ``sid`` made on the new-run page (``example``, ``seconds`` long, with the
    scenario's keys in ``edit`` replaced), armed and started from its console; returns its id
    once it has completed (a run with the controller off: stopped after ``seconds``)."""
    page.goto(f"{base_url}/ui/#/session/{sid}")
    page.get_by_test_id("session-new-run").click()
    expect(page.get_by_test_id("run-session")).to_have_value(str(sid))
    page.get_by_test_id("run-example").select_option(example)
    sc = json.loads(page.get_by_test_id("scenario-json").input_value())
    sc["run"]["duration_s"] = seconds
    for key, value in (edit or {}).items():
        sec, name = key.split(".")
        sc.setdefault(sec, {})[name] = value
    page.get_by_test_id("scenario-json").fill(json.dumps(sc, indent=2))
    page.get_by_test_id("create-run").click()
    expect(page.get_by_test_id("run-state")).to_have_text("created", timeout=30_000)
    rid = int(page.url.rsplit("/", 1)[1])
    if sc["controller"]["kind"] == "off":  # nothing to arm: it records from its creation, as a protocol's off block
        page.wait_for_timeout(seconds * 1000)
        page.get_by_test_id("stop").click()
        expect(page.get_by_test_id("run-state")).to_have_text("stopped", timeout=15_000)
        return rid
    page.get_by_test_id("arm").click()
    try:
        expect(page.get_by_test_id("run-state")).to_have_text("armed", timeout=30_000)
    except AssertionError:
        raise AssertionError(f"run {rid} ({example}) not armed: {page.locator('#status').inner_text()}") from None
    page.get_by_test_id("start").click()
    expect(page.get_by_test_id("run-state")).to_have_text("completed", timeout=(seconds + 30) * 1000)
    return rid


def test_a_clinician_walks_a_whole_session(base_url: str, browser: object, tmp_path: Path) -> None:
    """Issue #24's acceptance, as a clinician goes through a visit on the dashboard: the subject
    (pseudonymous) with a signed consent; a session (medication off) whose runs refuse to arm until
    its checklist is complete, the device self-test run from the page (refused while a run holds
    the devices); the range-of-motion test, its proposal adjusted and accepted as the subject's
    next limits version; rest recordings off and on and the actuator check; a protocol (off,
    passive, active); the scales before and after; the report downloaded as a PDF, its pages
    rendered to PNG and its text read back: the metrics table against ``GET /runs/{id}/metrics``,
    the per-run numbers (``/tremor`` is the run history's 2 s windows, not a table's figures)."""
    health = api(base_url, "/health")  # an E-STOP latched by an earlier test: no run could be created
    if isinstance(health, dict) and health.get("estop_latched"):
        api(base_url, f"/runs/{health['estop_latched']['run_id']}/clear-estop", {})
    page = signed_in_page(browser, base_url, TOKEN)
    page.goto(f"{base_url}/ui/#/subjects")
    page.get_by_test_id("subject-code").fill("ET-WALK-1")
    page.get_by_test_id("subject-diagnosis").select_option("essential_tremor")
    page.get_by_test_id("consent-version").fill("ICF-3.0")
    page.get_by_test_id("consent-date").fill("2026-12-20")
    page.get_by_test_id("add-subject").click()
    expect(page.get_by_test_id("consent-ET-WALK-1")).to_contain_text("ICF-3.0, signed 2026-12-20")
    subj = next(x for x in api(base_url, "/subjects") if x["code"] == "ET-WALK-1")  # type: ignore[attr-defined]
    # the lab's limits for this VM's stalls (the heartbeat and overrun relaxations only; the forms
    # are tested above): the ROM test's limits are accepted on top of them
    api(base_url, "/safety-limits", {"subject_id": subj["id"], "limits": dict(SHARED_HOST_SAFETY)})
    page.goto(f"{base_url}/ui/#/subject/{subj['id']}")
    page.get_by_test_id("session-medication").select_option("off")
    page.get_by_test_id("new-session").click()
    expect(page.get_by_test_id("session-head")).to_contain_text("medication off")
    sid = int(page.url.rsplit("/", 1)[1])
    expect(page.get_by_test_id("checklist-verdict")).to_have_text(
        "Incomplete: arming is refused until device self-test passed, straps and fit checked, skin checked, E-STOP tested,"
        " subject briefed."
    )

    # -- the exo-off rest recording first (no torque: it needs no checklist); while it holds the
    # devices its arm is refused for the checklist and the self-test cannot start
    page.get_by_test_id("session-new-run").click()
    page.get_by_test_id("run-example").select_option("default")
    sc = json.loads(page.get_by_test_id("scenario-json").input_value())
    sc["run"]["duration_s"], sc["voluntary"]["amplitude_rad"] = 60.0, [0.0, 0.0]
    page.get_by_test_id("scenario-json").fill(json.dumps(sc, indent=2))
    page.get_by_test_id("create-run").click()
    expect(page.get_by_test_id("run-state")).to_have_text("created", timeout=30_000)
    recording_since = time.monotonic()
    off_rest = int(page.url.rsplit("/", 1)[1])
    page.get_by_test_id("arm").click()
    expect(page.locator("#status")).to_contain_text(f"the pre-session checklist of session {sid} is incomplete")
    page.goto(f"{base_url}/ui/#/session/{sid}")
    page.get_by_test_id("run-selftest").click()
    expect(page.get_by_test_id("checklist-error")).to_contain_text(f"run {off_rest} is created: the devices are its own")
    page.goto(f"{base_url}/ui/#/run/{off_rest}")
    page.wait_for_timeout(max(0.0, 7.0 - (time.monotonic() - recording_since)) * 1000)  # 7 s of rest recorded
    page.get_by_test_id("stop").click()
    expect(page.get_by_test_id("run-state")).to_have_text("stopped", timeout=15_000)
    page.goto(f"{base_url}/ui/#/session/{sid}")
    page.get_by_test_id("note-skin").fill("intact, no redness")
    for item in ("straps_fit", "skin", "estop_tested", "briefed"):
        page.get_by_test_id(f"tick-{item}").click()
        expect(page.get_by_test_id(f"item-{item}")).to_contain_text("✓")
    expect(page.get_by_test_id("note-skin")).to_have_value("intact, no redness")  # typed first, kept, saved
    skin = next(i for i in api(base_url, f"/sessions/{sid}/checklist")["items"] if i["item"] == "skin")  # type: ignore[index]
    assert skin["note"] == "intact, no redness" and skin["by"] == "admin"
    expect(page.locator("#status")).to_have_text("")  # the arm refusal stayed on its own page
    # the real self-test against the emulated devices. On this VM, beside the suite's background
    # passes, the emulated bus can stall for tens of ms (a few cycles time out, or a status read
    # fails all its retries: seen once in the full suite); then it failed for that alone and is
    # run again, up to three times. Anything else (a fault undetected, a wrong model) fails at once.
    transient = ("servo bus cycles failed", "There is no status packet!")
    for attempt in range(3):
        page.get_by_test_id("run-selftest").click()
        expect(page.get_by_test_id("run-selftest")).to_have_text("Self-test running…")
        if attempt == 0:  # while it runs it holds the devices: no second self-test, no run
            assert refusal(base_url, f"/sessions/{sid}/selftests", {}) == (
                409,
                "a device self-test is running: wait for it to end",
            )
            code, why = refusal(base_url, "/runs", {"session_id": sid, "scenario": {}})
            assert code == 409 and "the devices are in use by a device self-test" in why, why
        expect(page.get_by_test_id("run-selftest")).to_have_text("Run the self-test", timeout=150_000)
        summary = page.get_by_test_id("selftest-result").locator("summary").inner_text()
        if ": passed" in summary:
            break
        assert attempt < 2 and summary.endswith(transient), summary
    tests = api(base_url, f"/sessions/{sid}/selftests")
    assert isinstance(tests, list) and tests[-1]["state"] == "passed" and tests[-1]["emulated"] is True
    assert tests[-1]["result"]["faults_all_detected"] is True and tests[-1]["problems"] == []
    assert tests[-1]["result"]["servos"] == {"1": "XM430-W350", "2": "XM430-W350"}
    expect(page.get_by_test_id("checklist-verdict")).to_have_text("Complete: runs of this session can be armed.")
    page.get_by_test_id("selftest-result").locator("summary").click()
    expect(page.get_by_test_id("selftest-result")).to_contain_text("faults detected 10 of 10")
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(SHOTS / "session_checklist.png"), full_page=True)
    if os.environ.get("TAWE_DOCS_SCREENSHOT") == "1":
        page.screenshot(path=str(ROOT / "docs" / "img" / "session_checklist.png"), full_page=True)

    # -- the range-of-motion test: transparent, slow sweeps; the proposal adjusted and accepted
    rom = _run_from_the_page(page, base_url, sid, "rom_test", 10.0, {"voluntary.freq_hz": [[0.25], [0.3]]})
    page.goto(f"{base_url}/ui/#/session/{sid}")
    page.get_by_test_id("rom-run").select_option(str(rom))
    page.get_by_test_id("rom-propose").click()
    expect(page.get_by_test_id("rom-plot").locator("canvas")).to_have_count(1)
    proposal = api(base_url, f"/runs/{rom}/rom?margin_deg=5")
    assert isinstance(proposal, dict)
    wfe_lo, wfe_hi = proposal["observed_deg"][0]
    assert -50 < wfe_lo < -38 and 38 < wfe_hi < 50, proposal["observed_deg"]  # ±0.8 rad (46°) of voluntary sweep
    expect(page.get_by_test_id("rom-soft-wfe-lo")).to_have_value(str(proposal["soft_deg"][0][0]))
    page.get_by_test_id("rom-soft-wfe-hi").fill(str(round(wfe_hi - 3.0, 1)))  # the clinician keeps 3° more flexion back
    page.get_by_test_id("rom-soft-wfe-hi").dispatch_event("change")  # the plot redrawn with it
    page.get_by_test_id("rom").scroll_into_view_if_needed()
    page.screenshot(path=str(SHOTS / "session_rom.png"))
    if os.environ.get("TAWE_DOCS_SCREENSHOT") == "1":
        page.screenshot(path=str(ROOT / "docs" / "img" / "session_rom.png"))
    page.get_by_test_id("rom-accept").click()
    expect(page.get_by_test_id("rom-accepted")).to_contain_text("Accepted as ET-WALK-1's safety limits v2")
    v2 = api(base_url, f"/safety-limits?subject_id={subj['id']}")[-1]  # type: ignore[index]
    assert v2["version"] == 2 and v2["limits"]["overrun_limit"] == SHARED_HOST_SAFETY["overrun_limit"]
    assert np.degrees(v2["limits"]["rom_soft_rad"][0][1]) == pytest.approx(round(wfe_hi - 3.0, 1), abs=1e-6)
    assert np.degrees(v2["limits"]["rom_hard_rad"][1]).tolist() == pytest.approx(proposal["hard_deg"][1], abs=1e-6)

    # -- the actuator check: at rest with the exoskeleton on (passive) against the off recording
    on = _run_from_the_page(
        page, base_url, sid, "passive", 7.0, {"voluntary.amplitude_rad": [0.0, 0.0], "controller.exo_on_s": 1.0}
    )
    page.reload()  # its console as a finished run: the whole run's numbers, against the off recording
    expect(page.get_by_test_id("tremor-now")).to_contain_text("The whole run (3-12 Hz over ")
    expect(page.get_by_test_id("tremor-now")).to_contain_text("power against the exo-off recording (run ")
    expect(page.get_by_test_id("spectrum-chart")).to_contain_text(f"dashed: the exo-off recording (run {off_rest})")
    expect(page.get_by_test_id("spectrum-chart").locator("canvas")).to_have_count(1)
    expect(page.get_by_test_id("feedback-advice")).to_contain_text(f"Exo-off recording (run {off_rest}): ")  # docs/control.md
    advice = page.get_by_test_id("feedback-advice").inner_text()
    chosen = "shaped" if "the quiet tremor-band-shaped feedback suits" in advice else "wide_band"
    page.get_by_test_id("advice-save").click()  # its keys as a parameter set
    expect(page.get_by_test_id("advice-saved")).to_contain_text(f"saved as parameter set feedback-{chosen} v1")
    page.goto(f"{base_url}/ui/#/session/{sid}")
    page.get_by_test_id("ac-run").select_option(str(on))
    page.get_by_test_id("ac-check").click()
    expect(page.get_by_test_id("ac-list")).to_contain_text(f"(run {on} against off run {off_rest},")
    expect(page.get_by_test_id("ac-list")).to_contain_text("passed — no oscillation added")

    # -- the protocol: off, passive, active (its active block needs the check that passed)
    page.get_by_test_id("session-new-run").click()
    page.get_by_test_id("protocol-block-s").fill("5")
    page.get_by_test_id("protocol-pairs").fill("1")
    page.get_by_test_id("protocol-rest-s").fill("0")
    page.get_by_test_id("protocol-prompt").fill("")
    page.get_by_test_id("start-protocol").click()
    expect(page.get_by_test_id("protocol-state")).to_contain_text("complete", timeout=120_000)
    pid = int(page.url.rsplit("/", 1)[1])
    proto = api(base_url, f"/protocols/{pid}")
    assert isinstance(proto, dict) and [b["state"] for b in proto["blocks"]] == ["stopped", "completed", "completed"]

    # -- the scales: TETRAS before and after (handwriting not done after); an empty form refused
    page.goto(f"{base_url}/ui/#/session/{sid}")
    keys = [i["key"] for i in next(d for d in api(base_url, "/scales") if d["scale"] == "tetras_ul")["items"]]  # type: ignore[attr-defined]
    before = {k: "3" for k in keys} | {"postural_forward_right": "3.5"}
    after = {k: "2" for k in keys if k != "handwriting"} | {"spiral_left": "1.5"}
    for tp, scores in (("before", before), ("after", after)):
        for k, v in scores.items():
            page.get_by_test_id(f"score-tetras_ul-{tp}-{k}").select_option(v)
        page.get_by_test_id(f"save-tetras_ul-{tp}").click()
        expect(page.get_by_test_id(f"scale-total-tetras_ul-{tp}")).to_contain_text(" · admin ")
    expect(page.get_by_test_id("scale-total-tetras_ul-before")).to_contain_text("33.5 / 44")
    expect(page.get_by_test_id("scale-total-tetras_ul-after")).to_contain_text("19.5 / 44 (10 of 11 items)")
    change = "Change after − before: -11 (30.5 → 19.5, over the 10 items rated at both)"
    expect(page.get_by_test_id("scale-change-tetras_ul")).to_have_text(change)
    page.get_by_test_id("save-ftm_ul-before").click()
    expect(page.get_by_test_id("scale-error-ftm_ul")).to_have_text(
        "the form: no item rated: rate at least one (leave out only those the subject could not do)"
    )
    page.reload()
    expect(page.get_by_test_id("score-tetras_ul-before-postural_forward_right")).to_have_value("3.5")
    expect(page.get_by_test_id("score-tetras_ul-after-handwriting")).to_have_value("")
    page.evaluate("window.scrollTo(0, 0)")  # the sticky header at the top of a full-page shot
    page.screenshot(path=str(SHOTS / "session_page.png"), full_page=True)
    if os.environ.get("TAWE_DOCS_SCREENSHOT") == "1":
        page.screenshot(path=str(ROOT / "docs" / "img" / "session_page.png"), full_page=True)

    # -- the report: downloaded from the page; every page to PNG; its metrics table read back
    with page.expect_download() as dl:
        page.get_by_test_id("report-pdf").click()
    assert dl.value.suggested_filename == f"session-{sid}-ET-WALK-1.pdf"
    pdf = tmp_path / "report.pdf"
    dl.value.save_as(pdf)
    assert pdf.read_bytes().startswith(b"%PDF-")
    subprocess.run(["pdftoppm", "-png", "-r", "50", str(pdf), str(tmp_path / "page")], check=True)
    pages = sorted(tmp_path.glob("page-*.png"))
    assert len(pages) >= 10
    text = subprocess.run(["pdftotext", "-layout", str(pdf), "-"], capture_output=True, text=True, check=True).stdout
    assert "ET-WALK-1" in text and "ICF-3.0, signed 2026-12-20" in text and change in text
    assert "subject's v2" in text  # the limits the protocol ran with: the ROM test's version
    runs = [b["run_id"] for b in proto["blocks"]] + [on]
    for rid in runs:
        m = api(base_url, f"/runs/{rid}/metrics")
        assert isinstance(m, dict)
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(f"run {rid} "))
        peak = [fmt(v, ".2f") for v in m["metrics"]["peak_hz"]]
        rms = [fmt(v, ".3f") for v in m["metrics"]["tremor_rms_deg"]]
        power = [fmt(v, ".3e") for v in m["metrics"]["tremor_band_power_rad2"]]
        red = m["reduction_vs_off"]
        reduction = ["—", "—"] if red is None else [fmt(100 * red[k], ".1f") for k in ("wfe", "rud")]
        assert line.split()[3:] == [*peak, *rms, *power, *reduction, fmt(m["metrics"]["max_abs_u_nm"], ".3f")], line
    page.close()
