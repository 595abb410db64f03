"""``tawe serve --sim`` in a process of its own, on a free port with a temporary database, for
commands that drive the service over REST as a lab script would (`tawe experiment
protocol-blocks`, `tawe bench service`)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx

__all__ = ["ServiceProcess", "service_process", "started_service"]

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class ServiceProcess:
    url: str
    process: subprocess.Popen[bytes]
    db_url: str


@contextmanager
def started_service(
    token: str,
    *,
    start_timeout_s: float = 60.0,
    db_url: str | None = None,
    with_viewer: bool = False,
    with_relay: bool = True,
) -> Iterator[ServiceProcess]:
    """The service's process, its base URL (once /health answers) and its database: ``token``
    is its admin token; the database is ``db_url`` or a fresh SQLite file in a temporary
    directory; ``with_viewer`` starts the viser 3D view (behind the service at /viewer/);
    ``with_relay=False`` runs it without the E-STOP relay (server.estop_relay).
    It is terminated (SIGTERM, then SIGKILL after 20 s) when the block ends, if still running."""
    with tempfile.TemporaryDirectory() as tmp:
        port = _free_port()
        env = dict(os.environ, TAWE_ADMIN_TOKEN=token)
        db = db_url or f"sqlite:///{tmp}/service.db"
        cmd = [sys.executable, "-m", "tawe_cli", "serve", "--sim", "--port", str(port), "--db", db]
        if not with_viewer:
            cmd.append("--no-viewer")
        cmd += [] if with_relay else ["--no-estop-relay"]
        # its own process group: a Ctrl-C meant for the caller does not reach it (the block's end
        # stops it with SIGTERM), and a signal can be sent to the service with its workers
        proc = subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
        try:
            url = f"http://127.0.0.1:{port}"
            deadline = time.monotonic() + start_timeout_s
            while True:
                try:
                    if httpx.get(f"{url}/health", timeout=1.0).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if proc.poll() is not None or time.monotonic() > deadline:
                    err = proc.stderr.read().decode() if proc.stderr and proc.poll() is not None else ""
                    raise RuntimeError(f"the service did not start: {err[-2000:]}")
                time.sleep(0.2)
            yield ServiceProcess(url, proc, db)
        finally:
            if proc.poll() is None:
                proc.terminate()
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()


@contextmanager
def service_process(
    token: str,
    *,
    start_timeout_s: float = 60.0,
    db_url: str | None = None,
    with_viewer: bool = False,
    with_relay: bool = True,
) -> Iterator[str]:
    """:func:`started_service`'s base URL."""
    with started_service(
        token, start_timeout_s=start_timeout_s, db_url=db_url, with_viewer=with_viewer, with_relay=with_relay
    ) as svc:
        yield svc.url
