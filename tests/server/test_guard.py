"""The service's front door (server.guard) and the rest of issue #21 that needs no engine: hosts,
body size, authentication before the body, failed-auth throttling, security headers, the API
docs without a CDN, the database file's mode, bounded query parameters."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from server.app import Settings, create_app
from server.guard import MAX_BODY_BYTES, THROTTLE_FAILURES, FailedAuth, default_allowed_hosts
from tests.support.service import local_client

ADMIN = "guard-admin-token"


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN, viewer=True))) as c:
        yield c


def h(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_only_allowed_hosts_are_served(client: TestClient) -> None:
    c = client
    assert c.get("/health").status_code == 200
    for host in ("localhost", "localhost:8000", "[::1]:8000", "127.0.0.1:9"):
        assert c.get("/health", headers={"Host": host}).status_code == 200, host
    for host in ("evil.example", "127.0.0.1.evil.example:8000", "10.0.0.5", ""):
        r = c.get("/health", headers={"Host": host})
        assert r.status_code == 400 and "not served here" in r.json()["detail"], host
    assert default_allowed_hosts("0.0.0.0") == ("127.0.0.1", "localhost", "::1")
    assert default_allowed_hosts("lab-pc.local")[-1] == "lab-pc.local"


def test_a_websocket_from_a_foreign_origin_or_host_is_refused(client: TestClient) -> None:
    for headers in ({"Origin": "http://evil.example"}, {"Host": "evil.example"}):
        with pytest.raises(WebSocketDisconnect) as err:
            with client.websocket_connect("/ws/runs/1/telemetry", headers=headers) as ws:
                ws.receive_json()
        assert err.value.code == 4403


def test_a_large_body_is_refused_before_it_is_read(client: TestClient) -> None:
    c = client
    big = b"x" * (MAX_BODY_BYTES + 1)
    r = c.post("/subjects", content=big, headers={**h(), "Content-Type": "application/json"})
    assert r.status_code == 413
    chunked = c.post(
        "/subjects", content=iter([big[: 1 << 19], big[1 << 19 :]]), headers={**h(), "Content-Type": "application/json"}
    )
    assert chunked.status_code == 413  # no Content-Length: read up to the bound only
    assert c.post("/subjects", json={"code": "G-1"}, headers=h()).status_code == 201


def test_authentication_comes_before_the_body(client: TestClient) -> None:
    c = client
    for headers in ({}, h("not-a-token")):
        r = c.post("/subjects", content=b"{not json", headers={**headers, "Content-Type": "application/json"})
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer", headers
    r = c.post("/subjects", content=b"{not json", headers={**h(), "Content-Type": "application/json"})
    assert r.status_code == 422  # a valid caller hears about the body


def test_guessing_tokens_is_throttled_but_a_valid_token_never_is(client: TestClient) -> None:
    c = client
    codes = [c.get("/subjects", headers=h(f"guess-{i}")).status_code for i in range(THROTTLE_FAILURES)]
    assert codes == [401] * THROTTLE_FAILURES
    r = c.get("/subjects", headers=h("guess-next"))
    assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1
    assert c.post("/subjects", json={"code": "G-2"}, headers=h("guess-write")).status_code == 429
    assert c.get("/subjects", headers=h()).status_code == 200  # the operator at the same address
    assert c.post("/runs/1/estop", headers=h()).status_code == 404  # reaches the route: never 429
    fa = FailedAuth(limit=2, window_s=60.0)
    fa.add("a")
    assert fa.blocked("a") is None
    fa.add("a")
    assert fa.blocked("a") is not None and fa.blocked("b") is None


def test_pages_have_security_headers_and_a_strict_csp(client: TestClient) -> None:
    c = client
    page = c.get("/ui/")
    assert page.status_code == 200
    csp = page.headers["content-security-policy"]
    directives = dict(d.strip().split(" ", 1) for d in csp.split(";"))
    assert directives["script-src"] == "'self'" and directives["style-src"] == "'self'"
    assert directives["object-src"] == "'none'" and directives["frame-ancestors"] == "'none'"
    assert directives["frame-src"] == "'self'"  # the 3D view, at /viewer/
    assert "http" not in directives["script-src"] + directives["connect-src"]  # no CDN
    for name, value in (("x-content-type-options", "nosniff"), ("x-frame-options", "DENY"), ("referrer-policy", "no-referrer")):
        assert page.headers[name] == value
        assert c.get("/health").headers[name] == value  # on every response
    docs = c.get("/docs")  # the vendored Swagger UI, no CDN, no inline script
    assert docs.status_code == 200 and "content-security-policy" in docs.headers
    assert "https:" not in docs.text and "<script>" not in docs.text
    assert 'src="vendor/swagger-ui-5.36.0/swagger-ui-bundle.js"' in docs.text
    assert c.get("/ui/vendor/swagger-ui-5.36.0/swagger-ui-bundle.js").status_code == 200


def test_the_database_file_is_the_owners_only(tmp_path: Path) -> None:
    db = tmp_path / "new" / "tawe.db"
    with local_client(create_app(Settings(db_url=f"sqlite:///{db}", admin_token=ADMIN))) as c:
        assert c.get("/health").status_code == 200
    assert stat.S_IMODE(db.stat().st_mode) == 0o600
    assert stat.S_IMODE(db.parent.stat().st_mode) == 0o700  # the folder we created
    old = tmp_path / "old.db"
    old.touch(mode=0o644)
    os.chmod(old, 0o644)
    with local_client(create_app(Settings(db_url=f"sqlite:///{old}", admin_token=ADMIN))):
        pass
    assert stat.S_IMODE(old.stat().st_mode) == 0o600  # an existing file is narrowed


@pytest.mark.parametrize("hz", ["nan", "inf", "0", "-1", "251"])
def test_the_telemetry_rate_is_bounded(client: TestClient, hz: str) -> None:
    with pytest.raises(WebSocketDisconnect) as err:
        with client.websocket_connect(f"/ws/runs/1/telemetry?hz={hz}") as ws:
            ws.send_json({"token": ADMIN})
            ws.receive_json()
    assert err.value.code == 1008  # policy violation: the query was refused
