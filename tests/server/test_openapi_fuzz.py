"""Schemathesis against the service's own OpenAPI: every operation, generated valid and invalid
requests, with an admin token, on one fresh database (SQLite, and PostgreSQL under
``make test-postgres``) and the real engine worker. The worker runs under the default scheduler
(``WorkerConfig(rt_priority=None)``): the fuzzer judges the answers, not the engine's deadlines,
so this module is not a wall-clock test and runs with the numerics, where a SCHED_FIFO worker
would take the core of the wall-clock tests' own.

Checks: no server error; responses (status codes, content types, headers, bodies) conform to the
schema; schema-invalid requests are rejected (4xx); a request without a token is refused (the
security scheme is honoured). Left out: ``positive_data_acceptance``, because a schema-valid body
may name a subject, session or parameter set that does not exist, which is a 422 naming the field
by design (docs/server.md)."""

from __future__ import annotations

import functools
from collections.abc import Iterator
from typing import Any

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from server.app import Settings, create_app
from tawe_engine.runtime.config import WorkerConfig
from tawe_engine.runtime.worker import EngineWorker
from tawe_lab.sim import engine_for_scenario
from tests.conftest import fresh_database
from tests.support.service import local_client

ADMIN = "admin-token-for-the-fuzzer"
AUTH = {"Authorization": f"Bearer {ADMIN}"}
CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
    negative_data_rejection,
]


def default_scheduler_worker(scenario: dict[str, Any]) -> EngineWorker:
    return EngineWorker(functools.partial(engine_for_scenario, scenario), WorkerConfig(rt_priority=None))


SENT = ("method", "url", "params", "headers", "cookies", "json", "content", "data", "files")


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    with (
        fresh_database(tmp_path_factory.mktemp("fuzz")) as db,
        # the fuzzer's forged tokens are not the guessing the throttle is for (tests/server/test_guard.py)
        local_client(
            create_app(
                Settings(db_url=db, admin_token=ADMIN, auth_failures_allowed=10**9, worker_factory=default_scheduler_worker)
            )
        ) as c,
    ):
        # some data to find: a subject, a session, a parameter set
        subj = c.post("/subjects", json={"code": "F-1", "kind": "bench"}, headers=AUTH).json()
        c.post("/sessions", json={"subject_id": subj["id"]}, headers=AUTH)
        c.post("/parameter-sets", json={"name": "p", "values": {"controller.exo_on_s": 1.0}}, headers=AUTH)
        yield c


def _operations() -> list[str]:
    """Every operation of the OpenAPI (the app factory does no I/O until its lifespan runs)."""
    doc = create_app(Settings(db_url="sqlite://")).openapi()
    return [f"{m.upper()} {path}" for path, ops in doc["paths"].items() for m in ops]


@pytest.fixture(scope="module")
def api_schema(service: TestClient) -> Any:
    return schemathesis.openapi.from_dict(service.app.openapi())  # type: ignore[attr-defined]


@pytest.mark.parametrize("operation", _operations())
def test_every_operation_conforms_to_its_schema(operation: str, api_schema: Any, service: TestClient) -> None:
    method, path = operation.split(" ", 1)
    op = api_schema[path][method]
    secured = bool(op.definition.raw.get("security"))
    seen: set[int] = set()

    @given(case=op.as_strategy())
    @settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    def check(case: Any) -> None:
        kw = {k: v for k, v in case.as_transport_kwargs(headers=AUTH).items() if k in SENT and v != {}}
        response = service.request(**kw)
        seen.add(response.status_code)
        case.validate_response(response, checks=CHECKS)
        if secured:  # the same request without the token is refused, whatever else is wrong with it
            anonymous = service.request(**{**kw, "headers": {k: v for k, v in kw["headers"].items() if k != "Authorization"}})
            assert anonymous.status_code == 401, (operation, anonymous.status_code, anonymous.text)

    check()
    assert seen, operation
