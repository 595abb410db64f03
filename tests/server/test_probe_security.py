"""tools/probe_security.py against a real `tawe serve` (issue #21): every check passes."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.realtime  # it starts the service and an engine worker

ROOT = Path(__file__).resolve().parents[2]
EXPECTED = {  # one per item of the issue that a client can try from outside
    "host_allow_list",
    "websocket_origin",
    "body_limit",
    "auth_before_body",
    "security_headers",
    "docs_without_cdn",
    "database_private",
    "telemetry_rate_bounded",
    "relay_needs_a_ticket",
    "viewer_behind_the_service",
    "revoked_token_socket_closes",
    "password_sign_in",
    "guessing_is_throttled",
}


def test_every_security_check_passes() -> None:
    r = subprocess.run([sys.executable, "tools/probe_security.py"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith(("PASS ", "FAIL "))]
    names = {ln.split()[1] for ln in lines}
    assert EXPECTED <= names and all(ln.startswith("PASS ") for ln in lines), r.stdout + r.stderr[-2000:]
    assert r.returncode == 0 and r.stdout.rstrip().endswith(f"{len(lines)} of {len(lines)} checks passed")
