"""``/studies``: batch studies on Dask run by the service (server.studies, docs/studies.md).
Operators and admins start, watch, cancel and resume them; the spec is the TOML of
``tawe study`` with a shipped example as its base."""

from __future__ import annotations

import tomllib
from typing import Any

from fastapi import APIRouter, HTTPException, Request
from sqlmodel import select

from db.models import Study, StudyCreate, StudyPublic, StudyState
from server.deps import DbSession, Operator, PathId
from server.errors import errors, invalid
from server.studies import StudyError, StudyRunner
from tawe_engine.errors import ConfigError
from tawe_lab.example_scenarios import example_names, load_example
from tawe_lab.study_spec import expand, parse_spec

router = APIRouter(prefix="/studies", tags=["studies"])


def _runner(request: Request) -> StudyRunner:
    runner: StudyRunner = request.app.state.studies
    return runner


def _public(st: Study, runner: StudyRunner) -> StudyPublic:
    return StudyPublic.model_validate(
        {
            **st.model_dump(exclude={"state"}),
            "state": StudyState(st.state),
            "n_recorded": runner.recorded(st),
            "summary": st.summary or None,
        }
    )


def _get(db: DbSession, study_id: int) -> Study:
    st = db.get(Study, study_id)
    if st is None:
        raise HTTPException(404, f"no study {study_id}")
    return st


@router.post("", status_code=201, responses=errors(409))
def start_study(body: StudyCreate, db: DbSession, who: Operator, request: Request) -> StudyPublic:
    """Validate the spec (every case as a scenario) and start it: 201 with the study, running."""
    try:
        spec = parse_spec(tomllib.loads(body.spec), "spec")
        if (spec.study.base.removesuffix(".toml") + ".toml") not in example_names():
            raise invalid("spec", f"study.base: the service runs studies on a shipped example ({', '.join(example_names())})")
        cases = expand(spec, load_example(spec.study.base))
    except tomllib.TOMLDecodeError as err:
        raise invalid("spec", f"not valid TOML: {err}") from None
    except ConfigError as err:
        raise invalid("spec", str(err)) from None
    runner = _runner(request)
    busy = runner.running()
    if busy is not None:
        raise HTTPException(409, f"study {busy} is running: one study at a time")
    st = Study(name=spec.study.name, spec=body.spec, workers=body.workers, n_cases=len(cases), created_by=who.name)
    db.add(st)
    db.commit()
    db.refresh(st)
    assert st.id is not None
    try:
        runner.start(st.id)
    except StudyError as err:
        raise HTTPException(409, str(err)) from None
    db.refresh(st)
    return _public(st, runner)


@router.get("")
def list_studies(db: DbSession, _: Operator, request: Request) -> list[StudyPublic]:
    runner = _runner(request)
    return [_public(st, runner) for st in db.exec(select(Study).order_by(Study.id)).all()]  # type: ignore[arg-type]


@router.get("/{study_id}", responses=errors(404))
def get_study(study_id: PathId, db: DbSession, _: Operator, request: Request) -> StudyPublic:
    return _public(_get(db, study_id), _runner(request))


@router.get("/{study_id}/results", responses=errors(404))
def study_results(study_id: PathId, db: DbSession, _: Operator, request: Request) -> list[dict[str, Any]]:
    """One row per case recorded so far (while it runs too): ``case_index``, ``case_id``,
    ``inputs``, ``error``, ``case_wall_time_s`` and the headline metrics of ``tawe sim --json``;
    the whole record of every case is the study's Parquet file."""
    return _runner(request).results(_get(db, study_id))


@router.post("/{study_id}/cancel", responses=errors(404, 409))
def cancel_study(study_id: PathId, db: DbSession, _: Operator, request: Request) -> StudyPublic:
    _get(db, study_id)
    try:
        _runner(request).cancel(study_id)
    except StudyError as err:
        raise HTTPException(409, str(err)) from None
    return get_study(study_id, db, _, request)


@router.post("/{study_id}/resume", responses=errors(404, 409))
def resume_study(study_id: PathId, db: DbSession, _: Operator, request: Request) -> StudyPublic:
    """Run the cases of a failed, cancelled or interrupted study not yet recorded without error."""
    _get(db, study_id)
    try:
        _runner(request).start(study_id)
    except StudyError as err:
        raise HTTPException(409, str(err)) from None
    db.expire_all()
    return get_study(study_id, db, _, request)
