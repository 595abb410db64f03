"""SQLModel tables of the lab service, and the API models kept apart from them (house style:
Create / Update / Public models separate from the table models).

Tables: Subject (pseudonymous code and a clinical profile without names), Consent (on file, per
subject), Session, ChecklistEntry and SelfTest (a session's pre-session checklist), ParameterSet (versioned, immutable once a run used
it), SafetyLimitsSet (per subject, versioned), Run, Event, SampleChunk (columnar telemetry, one
row per chunk of cycles), User, ApiToken, AuditLog. Times are UTC; JSON columns hold documents
(scenarios, parameter values, limits, event values).
"""

from __future__ import annotations

import math
import re
from datetime import UTC, date, datetime
from enum import StrEnum
from typing import Annotated, Any, Literal

from pydantic import Field as PydanticField
from pydantic import computed_field, field_validator
from sqlalchemy import JSON, Column, LargeBinary, UniqueConstraint
from sqlalchemy.engine import Dialect
from sqlalchemy.types import TypeDecorator
from sqlmodel import AutoString, Field, SQLModel

__all__ = [
    "CHECK_ITEMS",
    "MAX_ID",
    "OVERRIDE_ITEM",
    "PARAMETER_KEY",
    "PARAMETER_SECTIONS",
    "ROLES",
    "SCALE_TIMEPOINTS",
    "SELFTEST_ITEM",
    "ActuatorCheck",
    "ActuatorCheckCreate",
    "ActuatorCheckPublic",
    "ApiToken",
    "AuditLog",
    "ChecklistEntry",
    "ChecklistItemPublic",
    "ChecklistOverride",
    "ChecklistPublic",
    "ChecklistTick",
    "Consent",
    "ConsentCreate",
    "ConsentPublic",
    "Event",
    "ParameterSet",
    "ParameterSetCreate",
    "ParameterSetPublic",
    "Run",
    "RunCreate",
    "RunPublic",
    "RunState",
    "SafetyLimitsPublic",
    "SafetyLimitsSet",
    "SampleChunk",
    "ScaleChange",
    "ScaleDefinitionPublic",
    "ScaleItemPublic",
    "ScaleRating",
    "ScaleRatingCreate",
    "ScaleRatingPublic",
    "SelfTest",
    "SelfTestPublic",
    "SelfTestState",
    "Session",
    "SessionCreate",
    "SessionPublic",
    "SessionScales",
    "SessionUpdate",
    "Study",
    "StudyCreate",
    "StudyPublic",
    "StudyState",
    "Subject",
    "SubjectCreate",
    "SubjectPublic",
    "SubjectUpdate",
    "TokenCreate",
    "TokenIssued",
    "TokenPublic",
    "User",
    "UserCreate",
    "UserPublic",
    "UserUpdate",
    "json_safe",
    "utcnow",
]

# ids are INTEGER columns: 32-bit on PostgreSQL, so the API accepts ids in [1, 2**31 - 1] only
# (a larger one is a 422, not a database overflow)
MAX_ID = 2**31 - 1
ROLES = ("viewer", "operator", "admin")
Role = Literal["viewer", "operator", "admin"]
_CODE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def utcnow() -> datetime:
    return datetime.now(UTC)


def json_safe(v: Any) -> Any:
    """A value for a JSON column: tuples to lists, numpy scalars to Python, NaN/Inf to null,
    keys to strings (recursively)."""
    if isinstance(v, dict):
        return {str(k): json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if hasattr(v, "item") and callable(v.item):  # numpy scalar
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


# ----------------------------------------------------------------------------- subjects, sessions


def _code_field(description: str) -> Any:
    """A 1-64 character identifier of letters, digits, '_', '.' and '-': the pattern is in the
    schema, the check (:func:`_check_code`) gives the readable message."""
    return Field(
        min_length=1, max_length=64, description=description, schema_extra={"json_schema_extra": {"pattern": _CODE.pattern}}
    )


def _check_code(v: str, why: str = "") -> str:
    if not _CODE.fullmatch(v):
        raise ValueError("use letters, digits, '_', '.' or '-' only" + why)
    return v


Sex = Literal["female", "male", "other", "undisclosed"]
Handedness = Literal["right", "left", "ambidextrous", "unknown"]
Diagnosis = Literal["essential_tremor", "parkinsons", "other", "unknown"]
Side = Literal["left", "right", "both", "unknown"]
SubjectKind = Literal["person", "bench"]
Medication = Literal["on", "off", "none", "unknown"]  # at the session: on or off tremor medication, or none taken


def _year_of_birth(v: int | None) -> int | None:
    if v is not None and not 1900 <= v <= utcnow().year:
        raise ValueError(f"a year from 1900 to {utcnow().year}")
    return v


class SubjectProfile(SQLModel):
    """What a clinical report needs of a subject, and nothing that names them."""

    year_of_birth: int | None = Field(default=None, ge=1900, le=2100, description="the year only (no date of birth)")
    sex: Sex = Field(default="undisclosed", sa_type=AutoString)
    handedness: Handedness = Field(default="unknown", sa_type=AutoString)
    diagnosis: Diagnosis = Field(
        default="unknown", sa_type=AutoString, description="essential tremor, Parkinson's disease, other"
    )
    affected_side: Side = Field(default="unknown", sa_type=AutoString, description="the side with the tremor studied")


class SubjectBase(SubjectProfile):
    code: str = _code_field("pseudonymous code, no names")
    kind: SubjectKind = Field(
        default="person",
        sa_type=AutoString,
        description='"person" (consent required before any run) or "bench": not a person — a simulated subject, or the'
        " device on a test stand (admins only; no consent)",
    )
    notes: str = Field(default="", max_length=2000)


class Subject(SubjectBase, table=True):
    id: int | None = Field(default=None, primary_key=True)
    code: str = Field(index=True, unique=True, max_length=64)
    created_at: datetime = Field(default_factory=utcnow)


class ConsentCreate(SQLModel):
    """A signed consent form, recorded: which form (its version) and the day it was signed."""

    form_version: str = Field(min_length=1, max_length=64, description="the consent form's version, e.g. ICF-2.1")
    consented_on: date = Field(description="the day the subject signed (not in the future)")

    @field_validator("consented_on")
    @classmethod
    def _not_ahead(cls, v: date) -> date:
        if v > utcnow().date():
            raise ValueError("a consent cannot be signed in the future")
        if v.year < 1990:
            raise ValueError("a day from 1990 on")
        return v


class Consent(SQLModel, table=True):
    id: int | None = Field(default=None, primary_key=True)
    subject_id: int = Field(foreign_key="subject.id", index=True)
    form_version: str = Field(max_length=64)
    consented_on: date
    recorded_by: str = ""
    recorded_at: datetime = Field(default_factory=utcnow)


class ConsentPublic(SQLModel):
    id: int
    subject_id: int
    form_version: str
    consented_on: date
    recorded_by: str
    recorded_at: datetime


class SubjectCreate(SubjectBase):
    consent: ConsentCreate | None = Field(default=None, description="record a signed consent with the subject")

    @field_validator("code")
    @classmethod
    def _pseudonymous(cls, v: str) -> str:
        return _check_code(v, " (a pseudonymous code, not a name)")

    @field_validator("year_of_birth")
    @classmethod
    def _yob(cls, v: int | None) -> int | None:
        return _year_of_birth(v)


class SubjectUpdate(SQLModel):
    """Fields left out are kept (null is not a value: 422, but for year_of_birth)."""

    notes: str = Field(default="", max_length=2000)
    year_of_birth: int | None = Field(default=None, ge=1900, le=2100)
    sex: Sex = "undisclosed"
    handedness: Handedness = "unknown"
    diagnosis: Diagnosis = "unknown"
    affected_side: Side = "unknown"

    @field_validator("year_of_birth")
    @classmethod
    def _yob(cls, v: int | None) -> int | None:
        return _year_of_birth(v)


class SubjectPublic(SubjectBase):
    id: int
    created_at: datetime
    consent: ConsentPublic | None = Field(default=None, description="the latest consent on file (none: no run may start)")


class SessionBase(SQLModel):
    subject_id: int
    notes: str = Field(default="", max_length=2000)
    medication_state: Medication = Field(
        default="unknown", sa_type=AutoString, description="tremor medication at the session: on, off, none"
    )


class Session(SessionBase, table=True):
    id: int | None = Field(default=None, primary_key=True)
    subject_id: int = Field(foreign_key="subject.id", index=True)
    created_at: datetime = Field(default_factory=utcnow)


class SessionCreate(SessionBase):
    subject_id: int = Field(ge=1, le=MAX_ID)


class SessionUpdate(SQLModel):
    """Fields left out are kept (null is not a value: 422)."""

    notes: str = Field(default="", max_length=2000)
    medication_state: Medication = "unknown"


class SessionPublic(SessionBase):
    id: int
    created_at: datetime


# ----------------------------------------------------------------------------- pre-session checklist

# the items ticked by hand, in the order a clinician goes through them; "selftest" (the device
# self-test passed, run from the session's page) is not ticked: a passed SelfTest row is it
CHECK_ITEMS: dict[str, str] = {
    "straps_fit": "straps and fit checked",
    "skin": "skin checked",
    "estop_tested": "E-STOP tested",
    "briefed": "subject briefed",
}
SELFTEST_ITEM = "selftest"
OVERRIDE_ITEM = "override"  # an admin's override of an incomplete checklist (audited)


class ChecklistEntry(SQLModel, table=True):
    """One tick or untick of a checklist item, or an admin's override (item "override", its reason
    in ``note``). Append-only: the newest entry of an item is its state, and the rows are the
    session's record of who checked what when."""

    id: int | None = Field(default=None, primary_key=True)
    session_id: int = Field(foreign_key="session.id", index=True)
    item: str = Field(max_length=32)
    done: bool = True
    note: str = Field(default="", max_length=500)
    by: str = ""
    at: datetime = Field(default_factory=utcnow)


class ChecklistTick(SQLModel):
    done: bool = Field(default=True, description="false takes the tick back")
    note: str = Field(default="", max_length=500, description="what was found (e.g. a red mark under the distal strap)")


class ChecklistOverride(SQLModel):
    reason: str = Field(min_length=10, max_length=500, description="why the session may go on with the checklist incomplete")


class ChecklistItemPublic(SQLModel):
    item: str
    label: str
    done: bool
    by: str = ""
    at: datetime | None = None
    note: str = ""


class ChecklistPublic(SQLModel):
    session_id: int
    required: bool = Field(description="false for a bench subject: arming needs no checklist")
    items: list[ChecklistItemPublic]
    complete: bool
    missing: list[str] = Field(description="the labels of the items not done")
    override: ChecklistItemPublic | None = Field(default=None, description="an admin's override in force (its reason in note)")
    armable: bool = Field(description="arming is allowed: not required, complete, or overridden")


class SelfTestState(StrEnum):
    RUNNING = "running"
    PASSED = "passed"
    FAILED = "failed"  # it ran and found problems
    ERROR = "error"  # it could not run (a port missing, the service restarted)


class SelfTest(SQLModel, table=True):
    """A device self-test run from a session's page (tawe_lab.selftest, quick): against the
    emulated devices in sim mode, the service's ports in hardware mode."""

    id: int | None = Field(default=None, primary_key=True)
    session_id: int = Field(foreign_key="session.id", index=True)
    state: str = Field(default=SelfTestState.RUNNING.value, max_length=16)
    emulated: bool = True
    started_by: str = ""
    started_at: datetime = Field(default_factory=utcnow)
    ended_at: datetime | None = None
    problems: list[str] = Field(default_factory=list, sa_column=Column(JSON, nullable=False))
    result: dict[str, Any] = Field(default_factory=dict, sa_column=Column(JSON, nullable=False))
    error: str = ""


class SelfTestPublic(SQLModel):
    id: int
    session_id: int
    state: SelfTestState
    emulated: bool
    started_by: str
    started_at: datetime
    ended_at: datetime | None
    problems: list[str]
    result: dict[str, Any]
    error: str


class ActuatorCheck(SQLModel, table=True):
    """The actuator check of a session (server.actuator_check): the 3-12 Hz power of the wrist
    at rest with the exoskeleton on (``run_id``: a passive or transparent run) over that of the
    subject's exo-off rest recording (``off_run_id``), per DOF, against ``max_ratio``."""

    id: int | None = Field(default=None, primary_key=True)
    session_id: int = Field(foreign_key="session.id", index=True)
    run_id: int = Field(foreign_key="run.id")
    off_run_id: int = Field(foreign_key="run.id")
    ratio: list[float] = Field(sa_column=Column(JSON, nullable=False))  # [wfe, rud]
    max_ratio: float
    passed: bool
    message: str = ""
    by: str = ""
    at: datetime = Field(default_factory=utcnow)


class ActuatorCheckCreate(SQLModel):
    run_id: int = Field(ge=1, le=MAX_ID, description="the run at rest with the exoskeleton on (passive or transparent)")
    off_run_id: int | None = Field(
        default=None, ge=1, le=MAX_ID, description="the exo-off rest recording (default: the subject's newest before it)"
    )
    max_ratio: float = Field(
        default=1.0,
        gt=0.0,
        le=10.0,
        description="the largest 3-12 Hz power ratio, exo on / exo off, that passes (1: the device adds none)",
    )


class ActuatorCheckPublic(SQLModel):
    id: int
    session_id: int
    run_id: int
    off_run_id: int
    ratio: list[float] = Field(description="[wfe, rud]: 3-12 Hz power with the exoskeleton on / off, at rest")
    max_ratio: float
    passed: bool
    message: str
    by: str
    at: datetime


# the time points of a session a clinical scale is entered at (server.scales)
SCALE_TIMEPOINTS: tuple[str, ...] = ("before", "after")
ScaleKey = Literal["tetras_ul", "ftm_ul"]
ScaleTimepoint = Literal["before", "after"]
Score = Annotated[float, PydanticField(ge=0, le=4, allow_inf_nan=False)]


class ScaleRating(SQLModel, table=True):
    """One clinical scale's form filled for a session at one time point (server.scales): the
    scores of the items rated. Append-only: a form entered again supersedes this one (the newest
    of a scale and time point is in force), and both are kept."""

    id: int | None = Field(default=None, primary_key=True)
    session_id: int = Field(foreign_key="session.id", index=True)
    scale: str = Field(max_length=16)
    timepoint: str = Field(max_length=16)
    scores: dict[str, float] = Field(sa_column=Column(JSON, nullable=False))
    notes: str = Field(default="", max_length=2000)
    rated_by: str = ""
    rated_at: datetime = Field(default_factory=utcnow)


class ScaleRatingCreate(SQLModel):
    scale: ScaleKey = Field(description="tetras_ul or ftm_ul (GET /scales has their items)")
    timepoint: ScaleTimepoint = Field(description="before or after the session's runs")
    scores: dict[str, Score] = Field(
        max_length=40,
        description="item key → score; leave out an item the subject could not do (it is not a 0)",
    )
    notes: str = Field(default="", max_length=2000)


class ScaleRatingPublic(SQLModel):
    id: int
    session_id: int
    scale: str
    timepoint: str
    scores: dict[str, float]
    notes: str
    rated_by: str
    rated_at: datetime
    total: float = Field(description="the sum over the items rated")
    rated: int = Field(description="how many items are rated")
    items: int = Field(description="how many items the scale has")
    max_total: float
    complete: bool


class ScaleChange(SQLModel):
    scale: str
    items: int = Field(description="the items rated both before and after: the totals are over these")
    before: float
    after: float
    change: float = Field(description="after − before: negative is less tremor after")


class SessionScales(SQLModel):
    session_id: int
    ratings: list[ScaleRatingPublic] = Field(description="the form in force per scale and time point")
    changes: list[ScaleChange]
    superseded: int = Field(description="forms entered again since: kept, not in force")


class ScaleItemPublic(SQLModel):
    key: str
    number: str = Field(description="the item's number in the scale")
    label: str
    side: str = Field(description="right, left or dominant (the dominant hand)")


class ScaleDefinitionPublic(SQLModel):
    scale: str
    name: str
    reference: str
    scores: list[float] = Field(description="the scores an item may take")
    max_total: float
    timepoints: list[str]
    items: list[ScaleItemPublic]


# ----------------------------------------------------------------------------- versioned sets


class ParameterSet(SQLModel, table=True):
    """Engine parameter changes ({"controller.k_chi": [..], ...}) applied before arming.
    A new version is a new row with the same name; a row used by a run is never changed."""

    __table_args__ = (UniqueConstraint("name", "version"),)
    id: int | None = Field(default=None, primary_key=True)
    name: str = Field(index=True, max_length=64)
    version: int = 1
    values: dict[str, Any] = Field(sa_column=Column(JSON, nullable=False))
    locked: bool = False  # True once a run used it
    created_at: datetime = Field(default_factory=utcnow)


# keys of a parameter set: "section.field" (server.routers.sets checks the section)
PARAMETER_SECTIONS = ("controller", "safety", "reference", "wki", "vme", "pipeline")
PARAMETER_KEY = rf"^({'|'.join(PARAMETER_SECTIONS)})\.[A-Za-z_][A-Za-z0-9_]*$"


class ParameterSetCreate(SQLModel):
    name: str = Field(min_length=1, max_length=64)
    values: dict[str, Any] = Field(
        description='engine parameter changes, {"controller.k_chi": [..], ...}',
        schema_extra={"json_schema_extra": {"propertyNames": {"pattern": PARAMETER_KEY}}},
    )


class ParameterSetPublic(SQLModel):
    id: int
    name: str
    version: int
    values: dict[str, Any]
    locked: bool
    created_at: datetime


class SafetyLimitsSet(SQLModel, table=True):
    """Per-subject safety limits, versioned (fields of tawe_engine.safety.SafetyLimits)."""

    __table_args__ = (UniqueConstraint("subject_id", "version"),)
    id: int | None = Field(default=None, primary_key=True)
    subject_id: int = Field(foreign_key="subject.id", index=True)
    version: int = 1
    limits: dict[str, Any] = Field(sa_column=Column(JSON, nullable=False))
    created_at: datetime = Field(default_factory=utcnow)


class SafetyLimitsPublic(SQLModel):
    id: int
    subject_id: int
    version: int
    limits: dict[str, Any]
    created_at: datetime


# ----------------------------------------------------------------------------- runs and data


class RunState(StrEnum):
    """A run's lifecycle (the supervisor's state machine, server.supervisor.RUN_TRANSITIONS)::

        created --arm--> armed --start--> running
        live --stop--> stopping, running --complete--> completing, live --abort--> aborting,
        live | ending --fail--> failing          (ending: stopping, completing, aborting)
        stopping | completing | aborting | failing --settle--> stopped | completed | aborted | failed

    The ending states last while the run's last rows are stored and its worker stops; the
    database is written at ``settle``, so it holds live and final states only."""

    CREATED = "created"
    ARMED = "armed"
    RUNNING = "running"
    STOPPING = "stopping"
    COMPLETING = "completing"
    ABORTING = "aborting"
    FAILING = "failing"
    STOPPED = "stopped"
    COMPLETED = "completed"
    ABORTED = "aborted"
    FAILED = "failed"

    @property
    def live(self) -> bool:
        return self in (RunState.CREATED, RunState.ARMED, RunState.RUNNING)

    @property
    def final(self) -> bool:
        return self in (RunState.STOPPED, RunState.COMPLETED, RunState.ABORTED, RunState.FAILED)

    @property
    def ended(self) -> bool:
        """Ending or final: nothing re-enters (no command, no e-stop that changes anything)."""
        return not self.live


class _RunStateColumn(TypeDecorator[RunState]):
    """A run state stored as its value (the column is the string it always was)."""

    impl = AutoString
    cache_ok = True

    def process_bind_param(self, value: Any, dialect: Dialect) -> str | None:
        return None if value is None else RunState(value).value

    def process_result_value(self, value: Any, dialect: Dialect) -> RunState | None:
        return None if value is None else RunState(value)


class Run(SQLModel, table=True):
    id: int | None = Field(default=None, primary_key=True)
    session_id: int = Field(foreign_key="session.id", index=True)
    state: RunState = Field(default=RunState.CREATED, sa_type=_RunStateColumn, index=True)
    mode: str = "sim"
    scenario: dict[str, Any] = Field(sa_column=Column(JSON, nullable=False))
    parameter_set_id: int | None = Field(default=None, foreign_key="parameterset.id")
    safety_limits_id: int | None = Field(default=None, foreign_key="safetylimitsset.id")
    snapshot: dict[str, Any] = Field(default_factory=dict, sa_column=Column(JSON, nullable=False))
    created_by: str = ""
    code_version: str = ""
    reason: str = ""
    sample_count: int = 0
    timing: dict[str, Any] = Field(default_factory=dict, sa_column=Column(JSON, nullable=False))
    layout_signature: str = ""
    created_at: datetime = Field(default_factory=utcnow)
    started_at: datetime | None = None
    ended_at: datetime | None = None
    protocol_id: int | None = Field(default=None, foreign_key="protocol.id", index=True)  # a block of this protocol
    protocol_block: int | None = None  # its index in the protocol's order (0-based)
    replay_of: int | None = Field(default=None, foreign_key="run.id", index=True)  # the run this one replays (tawe_lab.replay)


class RunCreate(SQLModel):
    session_id: int = Field(ge=1, le=MAX_ID)
    scenario: dict[str, Any] = Field(default_factory=dict, description="the scenario TOML as JSON (docs/scenario.md)")
    parameter_set_id: int | None = Field(default=None, ge=1, le=MAX_ID)
    safety_limits_id: int | None = Field(default=None, ge=1, le=MAX_ID)


class RunPublic(SQLModel):
    id: int
    session_id: int
    state: RunState
    mode: str
    scenario: dict[str, Any]
    parameter_set_id: int | None
    safety_limits_id: int | None
    snapshot: dict[str, Any] = Field(
        default_factory=dict,
        description='what the run was started with: {"parameters": {"section.field": value}, "mode", "safety_limits":'
        ' {"source": "subject" or "scenario", "id", "version", "subject_id"}}',
    )
    created_by: str
    code_version: str
    reason: str
    sample_count: int
    timing: dict[str, Any]
    created_at: datetime
    started_at: datetime | None
    ended_at: datetime | None
    protocol_id: int | None = None
    protocol_block: int | None = None
    replay_of: int | None = None

    @computed_field  # type: ignore[prop-decorator]
    @property
    def final(self) -> bool:
        """The run has ended and everything it recorded is stored (clients need no list of states)."""
        return RunState(self.state).final


# ----------------------------------------------------------------------------- protocols


class ProtocolState(StrEnum):
    """A protocol's lifecycle (server.protocols.PROTOCOL_TRANSITIONS)::

    created --start--> running <--pause/resume--> paused
    running --(a block with a prompt)--> awaiting_operator --resume--> running
    running --(the last block ended)--> complete
    created | running | paused | awaiting_operator --abort, an E-STOP or a trip--> aborted
    running | paused | awaiting_operator --(the service restarted)--> interrupted --resume--> running
    """

    CREATED = "created"
    RUNNING = "running"
    PAUSED = "paused"
    AWAITING_OPERATOR = "awaiting_operator"
    COMPLETE = "complete"
    ABORTED = "aborted"
    INTERRUPTED = "interrupted"

    @property
    def ended(self) -> bool:
        return self in (ProtocolState.COMPLETE, ProtocolState.ABORTED)


CONDITIONS = ("off", "passive", "active", "sham")
Condition = Literal["off", "passive", "active", "sham"]


class ProtocolBlockIn(SQLModel):
    condition: Condition
    duration_s: float = Field(ge=3.0, le=1800.0, description="the block's recording, from its start (s)")
    parameter_set_id: int | None = Field(default=None, ge=1, le=MAX_ID)
    prompt: str | None = Field(
        default=None,
        max_length=500,
        description="shown to the operator before the block (e.g. 'ask the subject to relax the arm'); the protocol waits"
        " for POST /protocols/{id}/resume, then counts down rest_s",
    )


class Randomize(SQLModel):
    seed: int = Field(ge=0, le=2**31 - 1)


class ProtocolCreate(SQLModel):
    session_id: int = Field(ge=1, le=MAX_ID)
    blocks: list[ProtocolBlockIn] = Field(min_length=1, max_length=40)
    rest_s: float = Field(default=10.0, ge=0.0, le=1800.0, description="rest between blocks (s), counted down")
    start_prompt: str | None = Field(
        default=None, max_length=500, description="shown to the operator before the first block runs, whatever the order"
    )
    randomize: Randomize | None = Field(
        default=None, description="balanced order from this seed (permuted blocks, each condition once per round)"
    )
    blind: bool = Field(default=False, description="conditions hidden from viewers and operators until the protocol ends")
    example: str = Field(default="active_fixed", max_length=64, description="the example scenario each block runs")
    scenario: dict[str, Any] | None = Field(default=None, description="or a scenario of its own (docs/scenario.md)")
    safety_limits_id: int | None = Field(
        default=None, ge=1, le=MAX_ID, description="a version of the subject's safety limits (default: the latest)"
    )


class Protocol(SQLModel, table=True):
    id: int | None = Field(default=None, primary_key=True)
    session_id: int = Field(foreign_key="session.id", index=True)
    state: ProtocolState = Field(default=ProtocolState.CREATED, sa_type=AutoString, index=True)
    plan: dict[str, Any] = Field(sa_column=Column(JSON, nullable=False))  # the ProtocolCreate as given
    # in the order they run: [{"index", "condition", "duration_s", "parameter_set_id", "prompt", "run_id", "state", "metrics"}]
    blocks: list[dict[str, Any]] = Field(default_factory=list, sa_column=Column(JSON, nullable=False))
    next_block: int = 0  # the first block not yet complete
    seed: int | None = None
    blind: bool = False
    reason: str = ""
    summary: dict[str, Any] = Field(default_factory=dict, sa_column=Column(JSON, nullable=False))
    created_by: str = ""
    created_at: datetime = Field(default_factory=utcnow)
    started_at: datetime | None = None
    ended_at: datetime | None = None
    unblinded_by: str | None = None
    unblinded_at: datetime | None = None


class ProtocolBlockPublic(SQLModel):
    index: int
    condition: str  # "blinded" while hidden from the caller
    duration_s: float
    run_id: int | None
    state: str  # pending, running, completed, stopped, aborted, failed, repeat
    metrics: dict[str, Any] | None = None


class ProtocolPublic(SQLModel):
    id: int
    session_id: int
    state: ProtocolState
    blind: bool
    blinded: bool = Field(description="conditions are hidden from this caller now")
    seed: int | None
    rest_s: float
    next_block: int
    blocks: list[ProtocolBlockPublic]
    prompt: str | None = Field(default=None, description="what the operator is asked now (awaiting_operator)")
    rest_until_epoch: float | None = Field(default=None, description="the rest before the next block ends at this instant")
    summary: dict[str, Any] | None = Field(
        default=None, description='{"reduction_by_condition": {condition: {"wfe", "rud"}}, ...}; null while blinded'
    )
    reason: str
    created_by: str
    created_at: datetime
    started_at: datetime | None
    ended_at: datetime | None
    unblinded_by: str | None


class StudyState(StrEnum):
    """A batch study's lifecycle (server.studies.STUDY_TRANSITIONS)::

    running --(its process ended, every case recorded without error)--> completed
    running --(its process ended otherwise: failed cases, or it could not run)--> failed
    running --cancel--> cancelled
    running --(the service stopped or restarted under it)--> interrupted
    failed | cancelled | interrupted --resume (the cases already recorded are kept)--> running
    """

    RUNNING = "running"
    COMPLETED = "completed"
    FAILED = "failed"
    CANCELLED = "cancelled"
    INTERRUPTED = "interrupted"


class Study(SQLModel, table=True):
    id: int | None = Field(default=None, primary_key=True)
    name: str = Field(index=True)
    spec: str  # the TOML as given
    workers: int = 1
    n_cases: int = 0
    state: StudyState = Field(default=StudyState.RUNNING, sa_type=AutoString, index=True)
    out_dir: str = ""
    summary: dict[str, Any] = Field(default_factory=dict, sa_column=Column(JSON, nullable=False))  # tawe study's JSON
    reason: str = ""
    created_by: str = ""
    created_at: datetime = Field(default_factory=utcnow)
    started_at: datetime | None = None
    ended_at: datetime | None = None


class StudyCreate(SQLModel):
    spec: str = Field(min_length=1, max_length=65536, description="the study TOML (docs/studies.md); base: a shipped example")
    workers: int = Field(default=1, ge=1, le=64, description="LocalCluster workers (the service keeps a core for a live run)")


class StudyPublic(SQLModel):
    id: int
    name: str
    state: StudyState
    workers: int
    n_cases: int
    n_recorded: int = Field(description="cases with a result or an error so far")
    spec: str
    summary: dict[str, Any] | None = Field(default=None, description="tawe study's JSON once it ended (docs/cli.md)")
    reason: str
    created_by: str
    created_at: datetime
    started_at: datetime | None
    ended_at: datetime | None


class Event(SQLModel, table=True):
    id: int | None = Field(default=None, primary_key=True)
    run_id: int = Field(foreign_key="run.id", index=True)
    t_s: float
    kind: str
    cause: str
    values: dict[str, Any] = Field(default_factory=dict, sa_column=Column(JSON, nullable=False))


class SampleChunk(SQLModel, table=True):
    """Consecutive telemetry rows of a run: ``data`` is rows (n, width) float64, C order."""

    __table_args__ = (UniqueConstraint("run_id", "seq"),)
    id: int | None = Field(default=None, primary_key=True)
    run_id: int = Field(foreign_key="run.id", index=True)
    seq: int
    first_cycle: int
    n_rows: int
    width: int
    data: bytes = Field(sa_column=Column(LargeBinary, nullable=False))


# ----------------------------------------------------------------------------- users and audit


class User(SQLModel, table=True):
    id: int | None = Field(default=None, primary_key=True)
    name: str = Field(index=True, unique=True, max_length=64)
    role: str = "viewer"
    created_at: datetime = Field(default_factory=utcnow)
    # Argon2id (server.passwords); None: no password sign-in (a script's account, or not set yet)
    password_hash: str | None = Field(default=None, max_length=256)
    password_changed_at: datetime | None = None


PASSWORD_MAX_LENGTH = 128  # server.passwords: the policy's bounds and checks


def _password_field(description: str) -> Any:
    return Field(min_length=1, max_length=PASSWORD_MAX_LENGTH, description=description)


class UserCreate(SQLModel):
    name: str = _code_field("an account name (a person or a script), no patient data")
    role: Role = "viewer"
    password: str | None = Field(
        default=None,
        max_length=PASSWORD_MAX_LENGTH,
        description="for sign-in with a user name (checked against the password policy); none: tokens only",
    )

    @field_validator("name")
    @classmethod
    def _plain(cls, v: str) -> str:
        return _check_code(v)


class SignIn(SQLModel):
    name: str = Field(min_length=1, max_length=64)
    password: str = _password_field("the user's password")


class FirstAdmin(SignIn):
    """The first admin's account, set up once with the code printed at the first start."""

    name: str = _code_field("the first admin's user name, e.g. 'a.clinician'")
    password: str = _password_field("their password (the policy: GET /auth/status)")

    @field_validator("name")
    @classmethod
    def _plain(cls, v: str) -> str:
        return _check_code(v)


class PasswordChange(SQLModel):
    current_password: str = _password_field("the password in use now")
    new_password: str = _password_field("the new password (the policy: GET /auth/status)")


class PasswordSet(SQLModel):
    password: str = _password_field("the user's new password (the policy: GET /auth/status)")


class SignedIn(SQLModel):
    token: str = Field(description="the session's bearer token: shown this once, only its SHA-256 is stored")
    expires_at: datetime
    name: str
    role: str


class UserUpdate(SQLModel):
    role: Role | None = None


class UserPublic(SQLModel):
    id: int
    name: str
    role: str
    created_at: datetime
    active_tokens: int = 0
    has_password: bool = False  # may sign in with a password (POST /auth/sign-in)
    password_changed_at: datetime | None = None


class ApiToken(SQLModel, table=True):
    """Only the SHA-256 of a token is stored; the token itself is shown once, when issued."""

    id: int | None = Field(default=None, primary_key=True)
    user_id: int = Field(foreign_key="user.id", index=True)
    token_sha256: str = Field(index=True, unique=True)
    label: str = Field(default="", max_length=64)
    created_at: datetime = Field(default_factory=utcnow)
    revoked: bool = False
    revoked_at: datetime | None = None
    expires_at: datetime | None = None  # None: never (the TAWE_ADMIN_TOKEN the service is started with)
    kind: str = Field(default="script", max_length=16)  # TOKEN_KINDS: "session" tokens come from a sign-in


TOKEN_KINDS = ("script", "session")
MAX_TOKEN_DAYS = 365.0


class TokenCreate(SQLModel):
    user_id: int = Field(ge=1, le=MAX_ID)
    label: str = Field(default="", max_length=64, description="what the token is for, e.g. 'block-design script'")
    expires_in_days: float | None = Field(
        default=None,
        gt=0,
        le=MAX_TOKEN_DAYS,
        description="how long it is valid (default: the service's token lifetime, 90 days); never past the issuing token's own expiry",
    )


class TokenPublic(SQLModel):
    id: int
    user_id: int
    kind: str
    label: str
    created_at: datetime
    revoked: bool
    revoked_at: datetime | None
    expires_at: datetime | None


class TokenIssued(TokenPublic):
    token: str = Field(description="the bearer token: shown this once, only its SHA-256 is stored")


class AuditLog(SQLModel, table=True):
    id: int | None = Field(default=None, primary_key=True)
    at: datetime = Field(default_factory=utcnow)
    user: str
    method: str
    path: str
    status: int
    detail: str = ""
