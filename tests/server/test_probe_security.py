"""tools/probe_security.py against a real `tawe serve` (issue #21): every check passes."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.realtime  # it starts the service and an engine worker

ROOT = Path(__file__).resolve().parents[2]


def test_every_security_check_passes() -> None:
    r = subprocess.run([sys.executable, "tools/probe_security.py"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith(("PASS ", "FAIL "))]
    assert len(lines) == 11 and all(ln.startswith("PASS ") for ln in lines), r.stdout + r.stderr[-2000:]
    assert r.returncode == 0 and r.stdout.rstrip().endswith("11 of 11 checks passed")
