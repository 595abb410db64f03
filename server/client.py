"""A small Python client of the lab service for scripted protocols (REST, bearer token).

    lab = LabClient("http://127.0.0.1:8000", token)
    subj = lab.create_subject("P-007", consent={"form_version": "ICF-2.1", "consented_on": "2026-12-01"})
    ses = lab.create_session(subj["id"], medication_state="off")
    lab.run_selftest(ses["id"])                        # the device self-test (waits, ~20 s)
    for item in ("straps_fit", "skin", "estop_tested", "briefed"):
        lab.tick(ses["id"], item)                      # the pre-session checklist: arming needs it
    run = lab.create_run(ses["id"], scenario)          # the scenario TOML as a dict
    lab.arm(run["id"]); lab.start(run["id"])
    lab.wait_until_final(run["id"])
    data = lab.samples(run["id"], every=1)             # {"columns": [...], "rows": [[...], ...]}
    tok = lab.issue_token(lab.create_user("script.b", "operator")["id"], "block design")

Errors come back as :class:`LabError` with the HTTP status and the service's message (a 422
as ``field.path: message`` per problem).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import httpx

__all__ = ["LabClient", "LabError"]


class LabError(RuntimeError):
    def __init__(self, status: int, message: str) -> None:
        self.status = status
        super().__init__(f"HTTP {status}: {message}")


class LabClient:
    def __init__(self, base_url: str, token: str, *, timeout_s: float = 30.0, http: httpx.Client | None = None) -> None:
        """``http``: an httpx client to send through instead (tests pass FastAPI's TestClient)."""
        self._auth = {"Authorization": f"Bearer {token}"}
        self._own = http is None
        self._http = http or httpx.Client(base_url=base_url.rstrip("/"), timeout=timeout_s)

    def close(self) -> None:
        if self._own:
            self._http.close()

    def __enter__(self) -> LabClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call(self, method: str, path: str, **kw: Any) -> Any:
        r = self._http.request(method, path, headers=self._auth, **kw)
        if r.status_code >= 400:
            try:
                detail = r.json().get("detail", r.text)
            except ValueError:
                detail = r.text
            if isinstance(detail, list):  # a 422: one {"loc", "msg"} per problem
                detail = "; ".join(f"{'.'.join(str(p) for p in e.get('loc', []))}: {e.get('msg', '')}" for e in detail)
            raise LabError(r.status_code, str(detail))
        return r.json() if r.headers.get("content-type", "").startswith("application/json") else r.text

    # resources
    def health(self) -> dict[str, Any]:
        return dict(self._call("GET", "/health"))

    def create_subject(
        self, code: str, notes: str = "", *, kind: str = "person", consent: dict[str, str] | None = None, **profile: Any
    ) -> dict[str, Any]:
        """A subject: a person (their runs need a consent on file: ``consent`` {"form_version",
        "consented_on"} records it with them, :meth:`record_consent` later) or a ``kind="bench"``
        subject (not a person: a simulated subject or the device on a test stand; admins only).
        ``profile``: year_of_birth, sex, handedness, diagnosis, affected_side."""
        body = {"code": code, "notes": notes, "kind": kind, **profile} | ({"consent": consent} if consent else {})
        return dict(self._call("POST", "/subjects", json=body))

    def record_consent(self, subject_id: int, form_version: str, consented_on: str) -> dict[str, Any]:
        """A signed consent form on file for the subject (``consented_on``: YYYY-MM-DD)."""
        body = {"form_version": form_version, "consented_on": consented_on}
        return dict(self._call("POST", f"/subjects/{subject_id}/consent", json=body))

    def create_session(self, subject_id: int, notes: str = "", *, medication_state: str = "unknown") -> dict[str, Any]:
        body = {"subject_id": subject_id, "notes": notes, "medication_state": medication_state}
        return dict(self._call("POST", "/sessions", json=body))

    def checklist(self, session_id: int) -> dict[str, Any]:
        """The session's pre-session checklist: items, ``missing``, ``armable`` (server.checklist)."""
        return dict(self._call("GET", f"/sessions/{session_id}/checklist"))

    def tick(self, session_id: int, item: str, note: str = "", *, done: bool = True) -> dict[str, Any]:
        """Tick a checklist item (straps_fit, skin, estop_tested, briefed), or take it back."""
        return dict(self._call("PUT", f"/sessions/{session_id}/checklist/{item}", json={"done": done, "note": note}))

    def override_checklist(self, session_id: int, reason: str) -> dict[str, Any]:
        """An admin's override of an incomplete checklist (audited with the reason)."""
        return dict(self._call("POST", f"/sessions/{session_id}/checklist/override", json={"reason": reason}))

    def run_selftest(self, session_id: int, *, wait: bool = True, timeout_s: float = 180.0) -> dict[str, Any]:
        """The device self-test for the session; with ``wait``, polled until it has ended
        (``state`` passed, failed with its ``problems``, or error)."""
        t = dict(self._call("POST", f"/sessions/{session_id}/selftests"))
        end = time.monotonic() + timeout_s
        while wait and t["state"] == "running":
            if time.monotonic() > end:
                raise TimeoutError(f"self-test {t['id']} still running after {timeout_s} s")
            time.sleep(0.5)
            t = dict(self._call("GET", f"/sessions/{session_id}/selftests/{t['id']}"))
        return t

    def create_parameter_set(self, name: str, values: dict[str, Any]) -> dict[str, Any]:
        return dict(self._call("POST", "/parameter-sets", json={"name": name, "values": values}))

    def create_safety_limits(self, subject_id: int, limits: dict[str, Any]) -> dict[str, Any]:
        """A new version of the subject's limits (fields left out take the engine's defaults)."""
        return dict(self._call("POST", "/safety-limits", json={"subject_id": subject_id, "limits": limits}))

    def safety_limits(self, subject_id: int) -> list[dict[str, Any]]:
        """Every limits version of a subject, oldest first."""
        return list(self._call("GET", "/safety-limits", params={"subject_id": subject_id}))

    def create_run(
        self,
        session_id: int,
        scenario: dict[str, Any],
        *,
        parameter_set_id: int | None = None,
        safety_limits_id: int | None = None,
    ) -> dict[str, Any]:
        """A run in the session. Its limits are a version of the session's subject: the one named,
        else the subject's latest (the run's ``snapshot["safety_limits"]`` says which)."""
        body = {
            "session_id": session_id,
            "scenario": scenario,
            "parameter_set_id": parameter_set_id,
            "safety_limits_id": safety_limits_id,
        }
        return dict(self._call("POST", "/runs", json=body))

    def me(self) -> dict[str, Any]:
        return dict(self._call("GET", "/me"))

    def create_user(self, name: str, role: str = "viewer") -> dict[str, Any]:
        return dict(self._call("POST", "/users", json={"name": name, "role": role}))

    def issue_token(self, user_id: int, label: str = "") -> str:
        """A new bearer token for the user (yourself, or anyone if you are an admin)."""
        return str(self._call("POST", "/tokens", json={"user_id": user_id, "label": label})["token"])

    def revoke_token(self, token_id: int) -> dict[str, Any]:
        return dict(self._call("POST", f"/tokens/{token_id}/revoke"))

    def run(self, run_id: int) -> dict[str, Any]:
        return dict(self._call("GET", f"/runs/{run_id}"))

    def arm(self, run_id: int) -> dict[str, Any]:
        return dict(self._call("POST", f"/runs/{run_id}/arm"))

    def start(self, run_id: int) -> dict[str, Any]:
        return dict(self._call("POST", f"/runs/{run_id}/start"))

    def stop(self, run_id: int) -> dict[str, Any]:
        return dict(self._call("POST", f"/runs/{run_id}/stop"))

    def estop(self, run_id: int, reason: str = "") -> dict[str, Any]:
        return dict(self._call("POST", f"/runs/{run_id}/estop", json={"reason": reason}))

    def clear_estop(self, run_id: int) -> dict[str, Any]:
        """Release the E-STOP latch run ``run_id`` set (an admin's token)."""
        return dict(self._call("POST", f"/runs/{run_id}/clear-estop"))

    def marker(self, run_id: int, label: str) -> None:
        self._call("POST", f"/runs/{run_id}/markers", json={"label": label})

    def events(self, run_id: int) -> list[dict[str, Any]]:
        return list(self._call("GET", f"/runs/{run_id}/events"))

    def samples(self, run_id: int, *, start: int = 0, stop: int | None = None, every: int = 1) -> dict[str, Any]:
        params: dict[str, Any] = {"start": start, "every": every}
        if stop is not None:
            params["stop"] = stop
        return dict(self._call("GET", f"/runs/{run_id}/samples", params=params))

    def export_csv(self, run_id: int) -> str:
        return str(self._call("GET", f"/runs/{run_id}/export", params={"format": "csv"}))

    def wait_until_final(self, run_id: int, timeout_s: float = 600.0, poll_s: float = 0.2) -> dict[str, Any]:
        """The run once it has ended and everything it recorded is stored (``final``)."""
        return self._wait_run(run_id, lambda r: bool(r["final"]), timeout_s, poll_s)

    def wait_for_state(self, run_id: int, states: set[str], timeout_s: float = 600.0, poll_s: float = 0.2) -> dict[str, Any]:
        return self._wait_run(run_id, lambda r: r["state"] in states, timeout_s, poll_s)

    def _wait_run(self, run_id: int, done: Callable[[dict[str, Any]], bool], timeout_s: float, poll_s: float) -> dict[str, Any]:
        return self._wait(lambda: self.run(run_id), done, timeout_s, poll_s, f"run {run_id}")

    # protocols: the service runs them (server.protocols); a script creates, starts and watches
    def create_protocol(
        self,
        session_id: int,
        blocks: list[dict[str, Any]],
        *,
        rest_s: float = 10.0,
        seed: int | None = None,
        blind: bool = False,
        example: str = "active_fixed",
        safety_limits_id: int | None = None,
        start_prompt: str | None = None,
    ) -> dict[str, Any]:
        """``blocks``: [{"condition": off|passive|active|sham, "duration_s", "prompt"?, "parameter_set_id"?}]."""
        body = {
            "session_id": session_id,
            "blocks": blocks,
            "rest_s": rest_s,
            "randomize": None if seed is None else {"seed": seed},
            "blind": blind,
            "example": example,
            "safety_limits_id": safety_limits_id,
            "start_prompt": start_prompt,
        }
        return dict(self._call("POST", "/protocols", json=body))

    def protocol(self, protocol_id: int) -> dict[str, Any]:
        return dict(self._call("GET", f"/protocols/{protocol_id}"))

    def protocol_command(self, protocol_id: int, command: str) -> dict[str, Any]:
        """start | pause | resume | abort."""
        return dict(self._call("POST", f"/protocols/{protocol_id}/{command}"))

    def wait_protocol_ended(
        self,
        protocol_id: int,
        timeout_s: float = 3600.0,
        poll_s: float = 0.5,
        on_poll: Callable[[dict[str, Any]], None] | None = None,
    ) -> dict[str, Any]:
        """The protocol once it is complete or aborted (``on_poll`` sees every poll: progress)."""

        def done(p: dict[str, Any]) -> bool:
            if on_poll is not None:
                on_poll(p)
            return p["state"] in ("complete", "aborted")

        return self._wait(lambda: self.protocol(protocol_id), done, timeout_s, poll_s, f"protocol {protocol_id}")

    def _wait(
        self,
        get: Callable[[], dict[str, Any]],
        done: Callable[[dict[str, Any]], bool],
        timeout_s: float,
        poll_s: float,
        what: str,
    ) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            r = get()
            if done(r):
                return r
            if time.monotonic() > deadline:
                raise LabError(408, f"{what} still {r['state']} after {timeout_s} s")
            time.sleep(poll_s)
