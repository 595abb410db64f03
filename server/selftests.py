"""Device self-tests run from a session's page (issue #24's pre-session checklist):
``POST /sessions/{id}/selftest``.

The self-test is tawe_lab.selftest's quick form, the one ``tawe devices selftest --quick`` runs:
in sim mode against the emulated servos and sensor board (the real drivers; every injected
fault must be detected), in hardware mode on the service's ports (timing and a clean stream; no
faults injected). It runs in a process of its own, as a replay does, so that the service's
interpreter keeps the E-STOP and the heartbeats; it holds the devices meanwhile
(RunSupervisor.claim_devices: no run is created until it ends, and it is refused while a run is
live). One at a time. The row (db.models.SelfTest) is ``running``, then ``passed``, ``failed``
(it ran and found problems: their list) or ``error`` (it could not run); a service that stops
meanwhile leaves it ``error`` at its next start.
"""

from __future__ import annotations

import logging
import signal
import threading
from typing import Any

from sqlalchemy.engine import Engine
from sqlmodel import Session, col, select

from db.engine import make_engine
from db.models import SelfTest, SelfTestState, json_safe, utcnow
from server.supervisor import RunSupervisor, SupervisorError
from tawe_engine.runtime.processes import process_context
from tawe_lab.selftest import selftest

__all__ = ["SELFTEST_TIMEOUT_S", "SelfTestBusy", "SelfTestRunner"]

log = logging.getLogger(__name__)
SELFTEST_TIMEOUT_S = 180.0  # the quick self-test takes 15-20 s here; a hung one is ended and failed


class SelfTestBusy(Exception):
    """A self-test cannot start now (a run is live, or another self-test runs): a 409."""


def _end(db: Engine, test_id: int, state: SelfTestState, *, doc: dict[str, Any] | None = None, error: str = "") -> None:
    with Session(db) as s:
        row = s.get(SelfTest, test_id)
        if row is None or row.state != SelfTestState.RUNNING.value:
            return
        row.state, row.error, row.ended_at = state.value, error, utcnow()
        if doc is not None:
            row.result = json_safe(doc)
            row.problems = list(doc.get("problems", []))
        s.add(row)
        s.commit()


def _exit_on_sigterm(signum: int, frame: Any) -> None:
    raise SystemExit(f"ended by signal {signum}")


def _selftest_main(db_url: str, test_id: int, ports: tuple[str, str] | None) -> None:
    # SIGTERM (the service stopping, a hung self-test) unwinds the self-test: torque off, the
    # ports closed and the emulators stopped by its own clean-up
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    db = make_engine(db_url)
    try:
        doc = selftest(
            emulate=ports is None, port=ports[0] if ports else None, board_port=ports[1] if ports else None, quick=True
        )
        _end(db, test_id, SelfTestState.PASSED if doc["passed"] else SelfTestState.FAILED, doc=doc)
    except (Exception, SystemExit) as err:  # a missing port, a device that does not answer, a SIGTERM: it did not run
        _end(db, test_id, SelfTestState.ERROR, error=f"{type(err).__name__}: {err}")
    finally:
        db.dispose()


def _stop(p: Any) -> None:
    """SIGTERM (the self-test cleans up), then SIGKILL if it has not ended in 5 s."""
    p.terminate()
    p.join(5.0)
    if p.is_alive():
        p.kill()
        p.join(5.0)


class SelfTestRunner:
    """At most one self-test at a time, each in its own process; the supervisor's devices are
    claimed while it runs."""

    def __init__(self, db: Engine, db_url: str, sup: RunSupervisor, ports: tuple[str, str] | None) -> None:
        self.db, self.db_url, self.sup, self.ports = db, db_url, sup, ports
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._process: Any = None
        with Session(db) as s:  # a self-test left running by a service that stopped did not finish
            for row in s.exec(select(SelfTest).where(col(SelfTest.state) == SelfTestState.RUNNING.value)).all():
                row.state, row.error, row.ended_at = (
                    SelfTestState.ERROR.value,
                    "the service stopped during the self-test",
                    utcnow(),
                )
                s.add(row)
            s.commit()

    def start(self, session_id: int, *, by: str) -> int:
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                raise SelfTestBusy("a device self-test is running: wait for it to end")
            try:
                self.sup.claim_devices("a device self-test")
            except SupervisorError as err:
                raise SelfTestBusy(str(err)) from None
            try:
                with Session(self.db) as s:
                    row = SelfTest(session_id=session_id, emulated=self.ports is None, started_by=by)
                    s.add(row)
                    s.commit()
                    assert row.id is not None
                    test_id = row.id
                ctx = process_context("server.selftests")
                # not a daemon: it starts the device emulators as its own children (the service's
                # shutdown ends it, and :meth:`_wait` a hung one)
                self._process = ctx.Process(
                    target=_selftest_main, args=(self.db_url, test_id, self.ports), name=f"tawe-selftest-{test_id}"
                )
                self._process.start()
            except BaseException:
                self.sup.release_devices()
                raise
            self._thread = threading.Thread(target=self._wait, args=(test_id,), name=f"tawe-selftest-{test_id}", daemon=True)
            self._thread.start()
            return test_id

    def _wait(self, test_id: int) -> None:
        p = self._process
        try:
            p.join(SELFTEST_TIMEOUT_S)
            if p.is_alive():
                _stop(p)
                _end(self.db, test_id, SelfTestState.ERROR, error=f"no result in {SELFTEST_TIMEOUT_S:.0f} s: ended")
            elif p.exitcode != 0:  # it died before it could say (the row says running still)
                _end(self.db, test_id, SelfTestState.ERROR, error=f"the self-test process ended with code {p.exitcode}")
        except Exception:
            log.exception("self-test %d: waiting for its process failed", test_id)
        finally:
            self.sup.release_devices()

    def shutdown(self) -> None:
        p = self._process
        if p is not None and p.is_alive():
            _stop(p)
        if self._thread is not None:
            self._thread.join(10.0)
