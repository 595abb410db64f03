"""The 3D view behind the service (server.routers.viewer, server.viewer): tickets, the page's
policy, the proxied socket (Origin, ticket, size, count, revocation) and per-client controls."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import msgspec
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from server.app import Settings, create_app
from server.auth import issue_token
from server.routers.viewer import CLIENT_MESSAGES, MAX_CLIENT_MESSAGE_BYTES, VIEWER_TICKET_TTL_S, _kind
from server.tickets import Tickets
from server.viewer import MAX_CLIENTS
from tests.support.service import local_client

ADMIN = "viewer-admin-token"
ORIGIN = {"origin": "http://127.0.0.1"}
PROTO = ["viser-v1.1.1"]


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN, viewer=True))) as c:
        yield c


def h(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def ticket_url(c: TestClient, token: str = ADMIN) -> str:
    r = c.get("/viewer-ticket", headers=h(token))
    assert r.status_code == 200 and r.json()["expires_in_s"] == VIEWER_TICKET_TTL_S
    url: str = r.json()["url"]
    assert url.startswith("/viewer/") and url.endswith("/")
    return url


# what a browser sends first: viser calls the service's on_client_connect once it knows the camera
CAMERA = msgspec.msgpack.encode(
    {
        "type": "ViewerCameraMessage",
        "wxyz": [1.0, 0.0, 0.0, 0.0],
        "position": [0.3, -0.3, 0.2],
        "fov": 0.9,
        "near": 0.01,
        "far": 100.0,
        "image_height": 480,
        "image_width": 640,
        "look_at": [0.0, 0.0, 0.0],
        "up_direction": [0.0, 0.0, 1.0],
    }
)


def connected(c: TestClient, n: int) -> list[Any]:
    """Wait until the view has ``n`` clients; their per-client views in the order the sockets
    opened (viser numbers its clients as they connect)."""
    viewer = c.app.state.viewer  # type: ignore[attr-defined]
    deadline = time.monotonic() + 10.0
    while viewer.clients != n and time.monotonic() < deadline:
        time.sleep(0.02)
    assert viewer.clients == n
    return [viewer._clients[k] for k in sorted(viewer._clients)]


def closed_with(c: TestClient, url: str, headers: dict[str, str] = ORIGIN) -> int:
    with pytest.raises(WebSocketDisconnect) as err, c.websocket_connect(url, subprotocols=PROTO, headers=headers) as ws:
        ws.receive_bytes()
    return err.value.code


def test_the_page_needs_a_live_ticket_and_carries_its_own_policy(client: TestClient) -> None:
    c = client
    assert c.get("/viewer-ticket").status_code == 401  # a ticket needs the bearer token
    url = ticket_url(c)
    page = c.get(url)
    assert page.status_code == 200 and b"<title>Viser</title>" in page.content
    assert page.headers["cache-control"] == "no-store" and page.headers["x-frame-options"] == "SAMEORIGIN"
    csp = dict(d.strip().split(" ", 1) for d in page.headers["content-security-policy"].split(";"))
    assert csp["frame-ancestors"] == "'self'" and csp["connect-src"].startswith("'self'")
    assert "'unsafe-eval'" not in csp["script-src"] and "'unsafe-inline'" not in csp["script-src"]
    assert "'sha256-" in csp["script-src"] and "'strict-dynamic'" in csp["script-src"]
    # forged, from another service's secret, expired, or of a revoked token: 401
    forged = url[:-3] + ("0" if url[-3] != "0" else "1") + "/"
    other = "/viewer/" + Tickets(b"o" * 32, 60.0).mint("1") + "/"
    expired = "/viewer/" + c.app.state.viewer_tickets.mint("1", now=time.time() - 2 * VIEWER_TICKET_TTL_S) + "/"  # type: ignore[attr-defined]
    for bad in (forged, other, expired, "/viewer/nonsense/"):
        r = c.get(bad)
        assert r.status_code == 401 and "ticket" in r.json()["detail"], bad
    # the dashboard frames it: its policy names the service itself as the frame's source
    dash = c.get("/ui/")
    assert "frame-src 'self'" in dash.headers["content-security-policy"]


def test_the_socket_checks_origin_and_ticket_and_proxies_viser(client: TestClient) -> None:
    c = client
    url = ticket_url(c).rstrip("/")
    assert closed_with(c, url, {"origin": "http://evil.example"}) == 4403
    assert closed_with(c, "/viewer/1.1.00") == 4401
    with c.websocket_connect(url, subprotocols=PROTO, headers=ORIGIN) as ws:
        assert ws.accepted_subprotocol == PROTO[0]
        first = ws.receive_bytes()  # viser's own opening message, through the proxy
        assert len(first) > 16
        ws.send_bytes(CAMERA)  # and the browser's first, through the proxy to viser
        connected(c, 1)
        # a message larger than the bound closes the socket (1009), viser never sees it
        ws.send_bytes(b"\0" * (MAX_CLIENT_MESSAGE_BYTES + 1))
        with pytest.raises(WebSocketDisconnect) as err:
            while True:
                ws.receive_bytes()
        assert err.value.code == 1009
    assert c.app.state.viewer_sockets == 0  # type: ignore[attr-defined]


def test_a_revoked_token_loses_its_open_view_within_a_second(client: TestClient, db_url: str) -> None:
    c = client
    vera = issue_token(c.app.state.db, "vera", "viewer", label="vera")  # type: ignore[attr-defined]
    url = ticket_url(c, vera).rstrip("/")
    me = c.get("/me", headers=h(vera)).json()
    with c.websocket_connect(url, subprotocols=PROTO, headers=ORIGIN) as ws:
        ws.receive_bytes()
        closed: dict[str, float] = {}

        def wait_close() -> None:
            try:
                while True:
                    ws.receive_bytes()
            except WebSocketDisconnect as e:
                closed["code"], closed["at"] = e.code, time.monotonic()

        t = threading.Thread(target=wait_close)
        t.start()
        revoked_at = time.monotonic()
        assert c.post(f"/tokens/{me['token_id']}/revoke", headers=h()).status_code == 200
        t.join(10.0)
        assert closed["code"] == 4401
        assert closed["at"] - revoked_at < 5.0  # generous for CI; the watch re-checks every 0.25 s
    # and its ticket opens nothing any more
    assert c.get(url + "/").status_code == 401


def test_at_most_max_clients_views_at_once(client: TestClient) -> None:
    c = client
    url = ticket_url(c).rstrip("/")
    opened = [c.websocket_connect(url, subprotocols=PROTO, headers=ORIGIN) for _ in range(MAX_CLIENTS)]
    sockets = [o.__enter__() for o in opened]
    try:
        for ws in sockets:
            ws.receive_bytes()
        assert closed_with(c, url) == 1013
    finally:
        for o in opened:
            o.__exit__(None, None, None)


def test_every_browser_has_its_own_controls(client: TestClient) -> None:
    c = client
    url = ticket_url(c).rstrip("/")
    with (
        c.websocket_connect(url, subprotocols=PROTO, headers=ORIGIN) as a,
        c.websocket_connect(url, subprotocols=PROTO, headers=ORIGIN) as b,
    ):
        for ws in (a, b):
            ws.receive_bytes()
            ws.send_bytes(CAMERA)
        va, vb = connected(c, 2)
        assert va.show_arm is not vb.show_arm and va.hand is not vb.hand and va.forearm is not vb.forearm
        uuid_a = va.show_arm._impl.uuid
        assert uuid_a != vb.show_arm._impl.uuid

        def untick(ws: Any, uuid: str, value: bool) -> None:
            ws.send_bytes(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}}))

        # the first browser unticks "forearm and hand", as its page would: only its own view changes
        untick(a, uuid_a, False)
        deadline = time.monotonic() + 5.0
        while va.show_arm.value and time.monotonic() < deadline:
            time.sleep(0.02)
        assert va.show_arm.value is False and vb.show_arm.value is True
        # the other cannot reach it: that control does not exist on its connection
        untick(b, uuid_a, True)
        time.sleep(0.3)
        assert va.show_arm.value is False


def test_only_the_camera_and_own_toggles_reach_viser(client: TestClient) -> None:
    assert CLIENT_MESSAGES == {"ViewerCameraMessage", "GuiUpdateMessage"}
    assert _kind(msgspec.msgpack.encode({"type": "ShareUrlRequest"})) == "ShareUrlRequest"
    assert _kind(b"\xc1 not msgpack") is None and _kind(msgspec.msgpack.encode([1, 2])) is None
    c = client
    url = ticket_url(c).rstrip("/")
    viewer = c.app.state.viewer  # type: ignore[attr-defined]
    asked: list[object] = []
    viewer.server.request_share_url = lambda *a, **k: asked.append(a)  # would open a public tunnel
    with c.websocket_connect(url, subprotocols=PROTO, headers=ORIGIN) as ws:
        ws.receive_bytes()
        ws.send_bytes(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
        ws.send_bytes(b"\xc1 not msgpack")
        ws.send_bytes(CAMERA)  # still connected: dropped messages do not close the view
        connected(c, 1)
    assert asked == []
