"""Bounded security probe of a running `tawe serve --sim` (issue #21): starts the service on a free
loopback port with a fresh database, tries what a careless or hostile client would, and prints
one ``PASS name`` / ``FAIL name: why`` line per check. Exit status 0 when every check passes.

    .venv/bin/python tools/probe_security.py

Only 127.0.0.1 is contacted; every loop is bounded (at most THROTTLE_FAILURES + 5 guesses).
"""

from __future__ import annotations

import json
import stat
import sys
import time
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import viser
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect
from websockets.typing import Subprotocol

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.client import LabClient
from server.guard import MAX_BODY_BYTES, THROTTLE_FAILURES
from server.process import started_service
from server.routers.auth import ACCOUNT_FAILURES
from server.routers.viewer import MAX_CLIENT_MESSAGE_BYTES
from tawe_lab.protocols import SHARED_HOST_SAFETY

TOKEN = "probe-security-admin"


def main() -> int:
    results: list[tuple[str, str | None]] = []

    def check(name: str, fn: Callable[[], str | None]) -> None:
        try:
            why = fn()
        except Exception as err:  # a probe that crashes is a failed check, with the reason
            why = f"{type(err).__name__}: {err}"
        results.append((name, why))
        print(f"PASS {name}" if why is None else f"FAIL {name}: {why}", flush=True)

    with started_service(TOKEN, with_viewer=True) as svc:
        url, port = svc.url, svc.url.rsplit(":", 1)[1]
        auth = {"Authorization": f"Bearer {TOKEN}"}
        http = httpx.Client(base_url=url, timeout=30.0)

        def host_allow_list() -> str | None:
            r = http.get("/health", headers={"Host": "rebind.example"})
            return None if r.status_code == 400 else f"a foreign Host got {r.status_code}"

        def websocket_origin() -> str | None:
            try:
                with connect(f"ws://127.0.0.1:{port}/ws/runs/1/telemetry", origin="http://evil.example", open_timeout=10) as ws:  # type: ignore[arg-type]
                    ws.recv(timeout=5)
            except (InvalidStatus, ConnectionClosed):
                return None
            return "a foreign Origin was served"

        def body_limit() -> str | None:
            r = http.post("/subjects", content=b"x" * (MAX_BODY_BYTES + 1), headers={**auth, "Content-Type": "application/json"})
            return None if r.status_code == 413 else f"an oversized body got {r.status_code}"

        def auth_before_body() -> str | None:
            r = http.post("/subjects", content=b"{not json", headers={"Content-Type": "application/json"})
            return None if r.status_code == 401 else f"broken JSON without a token got {r.status_code}"

        def security_headers() -> str | None:
            r = http.get("/ui/")
            csp = r.headers.get("content-security-policy", "")
            missing = [h for h in ("x-content-type-options", "x-frame-options", "referrer-policy") if h not in r.headers]
            if "script-src 'self'" not in csp or missing:
                return f"CSP {csp!r}, missing {missing}"
            return None

        def docs_without_cdn() -> str | None:
            r = http.get("/docs", follow_redirects=True)
            return (
                None
                if r.status_code == 200 and "https:" not in r.text and "<script>" not in r.text
                else "the docs load remote or inline script"
            )

        def database_private() -> str | None:
            path = Path(svc.db_url.removeprefix("sqlite:///"))
            mode = stat.S_IMODE(path.stat().st_mode)
            return None if mode == 0o600 else f"mode {oct(mode)}"

        def telemetry_rate_bounded() -> str | None:
            try:
                with connect(f"ws://127.0.0.1:{port}/ws/runs/1/telemetry?hz=nan", open_timeout=10) as ws:
                    ws.send(json.dumps({"token": TOKEN}))
                    ws.recv(timeout=5)
            except (InvalidStatus, ConnectionClosed):
                return None
            return "hz=nan was accepted"

        def relay_needs_a_ticket() -> str | None:
            info = http.get("/estop-relay", headers=auth).json()
            if not info["url"]:
                return "no E-STOP relay"
            relay_port = info["url"].rstrip("/").rsplit(":", 1)[1]
            try:
                with connect(f"ws://127.0.0.1:{relay_port}/?ticket=forged", open_timeout=10):
                    return "a forged ticket opened the relay"
            except InvalidStatus as err:
                return None if err.response.status_code == 401 else f"status {err.response.status_code}"

        def viewer_behind_the_service() -> str | None:
            if http.get("/viewer-ticket").status_code != 401:
                return "a 3D view ticket without a token"
            if http.get("/viewer/1.1.forged/").status_code != 401:
                return "a forged ticket opened the 3D view"
            path = http.get("/viewer-ticket", headers=auth).json()["url"]
            page = http.get(path)
            if page.status_code != 200 or "frame-ancestors 'self'" not in page.headers.get("content-security-policy", ""):
                return f"the 3D view's page: {page.status_code}, {page.headers.get('content-security-policy')!r}"
            ws_url = f"ws://127.0.0.1:{port}{path.rstrip('/')}"
            proto = [Subprotocol(f"viser-v{viser.__version__}")]
            try:
                with connect(ws_url, origin="http://evil.example", subprotocols=proto, open_timeout=10) as ws:  # type: ignore[arg-type]
                    ws.recv(timeout=5)
                return "a foreign Origin opened the 3D view's socket"
            except (InvalidStatus, ConnectionClosed):
                pass
            with connect(ws_url, subprotocols=proto, open_timeout=10, max_size=None) as ws:
                ws.recv(timeout=10)  # viser answers through the service
                ws.send(b"\0" * (MAX_CLIENT_MESSAGE_BYTES + 1))
                try:
                    while True:
                        ws.recv(timeout=5)
                except ConnectionClosed as closed:
                    code = closed.rcvd.code if closed.rcvd else None
                    return None if code == 1009 else f"an oversized message closed it with {code}"
            return "unreachable"

        def revoked_token_socket_closes() -> str | None:
            with LabClient(url, TOKEN) as lab:
                ses = lab.create_session(lab.create_subject("PROBE-1", kind="bench")["id"])
                rid = lab.create_run(ses["id"], {"run": {"duration_s": 60.0}, "safety": dict(SHARED_HOST_SAFETY)})["id"]
                user = http.post("/users", json={"name": "probe.viewer", "role": "viewer"}, headers=auth).json()
                tok = http.post("/tokens", json={"user_id": user["id"]}, headers=auth).json()
                try:
                    with connect(f"ws://127.0.0.1:{port}/ws/runs/{rid}/telemetry?hz=20", open_timeout=10) as ws:
                        ws.send(json.dumps({"token": tok["token"]}))
                        ws.recv(timeout=10)
                        http.post(f"/tokens/{tok['id']}/revoke", headers=auth)
                        t0 = time.monotonic()
                        try:
                            while time.monotonic() - t0 < 3.0:
                                ws.recv(timeout=3)
                        except ConnectionClosed as closed:
                            dt = time.monotonic() - t0
                            code = closed.rcvd.code if closed.rcvd else None
                            return None if code == 4401 and dt <= 1.0 else f"closed with {code} after {dt:.2f} s"
                        return "still open 3 s after the revoke"
                finally:
                    lab.stop(rid)

        def password_sign_in() -> str | None:
            weak = http.post("/auth/setup", json={"name": "probe.admin", "password": "Password2026!"}, headers=auth)
            if weak.status_code != 422:
                return f"a common password got {weak.status_code} at the set-up"
            ok = http.post("/auth/setup", json={"name": "probe.admin", "password": "probe orchard at dusk"}, headers=auth)
            if ok.status_code != 200:
                return f"the set-up got {ok.status_code}"
            hours = http.get("/auth/status").json()["session_hours"]
            left = datetime.fromisoformat(ok.json()["expires_at"]) - datetime.now(UTC)
            if not timedelta(0) < left <= timedelta(hours=hours):
                return f"a sign-in lasts {left}, not at most {hours} h"
            wrong = http.post("/auth/sign-in", json={"name": "probe.admin", "password": "probe orchard at dawn"})
            nobody = http.post("/auth/sign-in", json={"name": "probe.nobody", "password": "probe orchard at dusk"})
            if not (wrong.status_code == nobody.status_code == 401 and wrong.json() == nobody.json()):
                return "a wrong password and an unknown user are told apart"
            for i in range(ACCOUNT_FAILURES):
                http.post("/auth/sign-in", json={"name": "probe.admin", "password": f"guess {i}"})
            held = http.post("/auth/sign-in", json={"name": "probe.admin", "password": "probe orchard at dusk"})
            return None if held.status_code == 429 else f"the account was not held after guesses ({held.status_code})"

        def guessing_is_throttled() -> str | None:  # last: it blocks this address for a minute
            codes = [
                http.get("/subjects", headers={"Authorization": f"Bearer guess-{i}"}).status_code
                for i in range(THROTTLE_FAILURES + 5)
            ]
            if 429 not in codes:
                return f"{len(codes)} guesses, no 429"
            ok = http.get("/subjects", headers=auth).status_code
            return None if ok == 200 else f"a valid token got {ok} after the guesses"

        for fn in (
            host_allow_list,
            websocket_origin,
            body_limit,
            auth_before_body,
            security_headers,
            docs_without_cdn,
            database_private,
            telemetry_rate_bounded,
            relay_needs_a_ticket,
            viewer_behind_the_service,
            revoked_token_socket_closes,
            password_sign_in,
            guessing_is_throttled,
        ):
            check(fn.__name__, fn)
        http.close()
    failed = [n for n, why in results if why is not None]
    print(f"{len(results) - len(failed)} of {len(results)} checks passed", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
