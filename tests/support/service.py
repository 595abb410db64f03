"""The service in-process for tests: a TestClient on a loopback host name (the service answers
only to allowed hosts, server.guard; TestClient's own "testserver" is not one), for its
WebSockets too."""

from __future__ import annotations

from typing import Any

from fastapi.testclient import TestClient

LOCAL = "http://127.0.0.1"


class LocalClient(TestClient):
    def websocket_connect(self, url: str, *args: Any, **kwargs: Any) -> Any:
        return super().websocket_connect(url if "://" in url else f"ws://127.0.0.1{url}", *args, **kwargs)


def local_client(app: Any, **kw: Any) -> TestClient:
    return LocalClient(app, base_url=LOCAL, **kw)


# a signed consent on file, for the subjects whose runs a test starts (no consent: a 409)
CONSENT = {"form_version": "ICF-TEST-1", "consented_on": "2026-12-01"}
