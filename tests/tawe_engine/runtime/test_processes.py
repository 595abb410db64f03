"""The process server the engine's processes are forked from (tawe_engine.runtime.processes)."""

from __future__ import annotations

import os
import sys
from multiprocessing.connection import Connection

import pytest

from tawe_engine.runtime.processes import THREAD_ENV, one_thread_numerics, process_context


def _report(conn: Connection) -> None:
    preloaded = "tawe_engine.runtime.worker" in sys.modules
    conn.send(({k: os.environ.get(k) for k in THREAD_ENV}, "numpy" in sys.modules, preloaded))
    conn.close()


def test_children_run_one_thread_numerics_and_the_engine_is_preloaded(monkeypatch: pytest.MonkeyPatch) -> None:
    for k in THREAD_ENV:
        monkeypatch.setenv(k, "7")
    ctx = process_context()
    assert {k: os.environ[k] for k in THREAD_ENV} == dict.fromkeys(THREAD_ENV, "7")  # this process's environment is its own
    parent, child = ctx.Pipe()
    p = ctx.Process(target=_report, args=(child,), daemon=True)
    p.start()
    child.close()
    assert parent.poll(30.0), "the child did not report"
    env, has_numpy, has_worker = parent.recv()
    p.join(5.0)
    assert p.exitcode == 0
    assert env == dict.fromkeys(THREAD_ENV, "1")
    if ctx.get_start_method() == "forkserver":  # forked from a server that imported the engine and its filter design
        assert has_numpy and has_worker


def test_one_thread_numerics_restores_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(THREAD_ENV[0], "4")
    monkeypatch.delenv(THREAD_ENV[1], raising=False)
    with one_thread_numerics():
        assert all(os.environ[k] == "1" for k in THREAD_ENV)
    assert os.environ[THREAD_ENV[0]] == "4" and THREAD_ENV[1] not in os.environ
