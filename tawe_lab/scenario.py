"""The TOML scenario format, validated at the edge by pydantic (docs/scenario.md,
docs/scenario.schema.json).

Unknown or mistyped keys are errors (``extra = "forbid"``); every value is SI. A scenario is
turned into engine objects (plant parameters, wrist model, excitation) by
:func:`tawe_lab.sim.build_simulation`.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from tawe_engine.control.controllers import ControllerConfig
from tawe_engine.control.loop_model import NOMINAL_USER_PID
from tawe_engine.errors import ConfigError
from tawe_engine.pipeline import PipelineConfig
from tawe_engine.safety import XM430_CURRENT_CEILING_A, SafetyLimits
from tawe_lab.config_schema import StrictSection, section_model
from tawe_lab.example_scenarios import example_text

__all__ = ["Scenario", "ScenarioError", "load_scenario", "parse_scenario", "scenario_json_schema"]

PosFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
ServoCurrent = Annotated[float, Field(gt=0.0, le=XM430_CURRENT_CEILING_A, allow_inf_nan=False)]


_Strict = StrictSection


class RunSection(_Strict):
    """[run]: duration and rates; plant_rate_hz must be a multiple of control_rate_hz."""

    duration_s: Annotated[float, Field(gt=0.0, le=7200.0, allow_inf_nan=False)] = 20.0
    seed: Annotated[int, Field(ge=0)] = 0
    plant_rate_hz: Annotated[float, Field(ge=100.0, le=20000.0)] = 1000.0
    control_rate_hz: Annotated[float, Field(ge=10.0, le=2000.0)] = 250.0

    @model_validator(mode="after")
    def _rates(self) -> RunSection:
        ratio = self.plant_rate_hz / self.control_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
            raise ValueError("plant_rate_hz must be an integer multiple of control_rate_hz")
        return self


class UserPIDSection(_Strict):
    """Hypothetical user PID gains (eq. 4.15) per DOF [wfe, rud]."""

    kp: tuple[NonNegFloat, NonNegFloat] = NOMINAL_USER_PID[0]
    ki: tuple[NonNegFloat, NonNegFloat] = NOMINAL_USER_PID[1]
    kd: tuple[NonNegFloat, NonNegFloat] = NOMINAL_USER_PID[2]


class SubjectSection(_Strict):
    """[subject]: the wrist model and optional SI overrides of the published subject."""

    wrist_model: Literal["frtw", "fwtr", "wrwr", "ellipsoidal"] = "frtw"
    hand_mass_kg: Annotated[float, Field(gt=0.0, le=3.0)] | None = None
    hand_inertia_kgm2: tuple[Finite, Finite, Finite, Finite, Finite, Finite] | None = None
    ellipsoid_radii_m: tuple[PosFloat, PosFloat, PosFloat] | None = None
    d_a1_m: tuple[Finite, Finite, Finite] | None = Field(default=None, description="IMU1 -> W1 (l11)")
    d_a2_m: tuple[Finite, Finite, Finite] | None = Field(default=None, description="W2 -> IMU2 (l12)")
    wrist_damping_nms: NonNegFloat | None = None
    initial_rho_rad: tuple[Finite, Finite] = (0.0, 0.0)
    user_pid: UserPIDSection = UserPIDSection()

    @field_validator("initial_rho_rad")
    @classmethod
    def _rom(cls, v: tuple[float, float]) -> tuple[float, float]:
        if abs(v[0]) > math.radians(85) or not (math.radians(-45) <= v[1] <= math.radians(30)):
            raise ValueError("initial wrist pose must lie within WFE ±85°, RUD −45°…30°")
        return v


class ExoskeletonSection(_Strict):
    """[exoskeleton]: design overrides (Euler-joint offsets of Fig. 2.8)."""

    d_y_m: Annotated[float, Field(ge=-0.1, le=0.1)] | None = None
    d_x_m: Annotated[float, Field(ge=-0.1, le=0.1)] | None = None


class VoluntarySection(_Strict):
    """[voluntary]: the user's intended motion, a quasi-periodic harmonic sum per DOF whose
    peak is exactly amplitude_rad (see tawe_engine.signals.quasi_periodic)."""

    amplitude_rad: tuple[NonNegFloat, NonNegFloat] = (0.4, 0.2)
    freq_hz: tuple[list[PosFloat], list[PosFloat]] = ([0.2, 0.25, 0.3, 0.35, 0.4], [0.2, 0.25, 0.3, 0.35, 0.4])
    offset_rad: tuple[Finite, Finite] = (0.0, 0.0)

    @model_validator(mode="after")
    def _check(self) -> VoluntarySection:
        for j, name in enumerate(("wfe", "rud")):
            if not self.freq_hz[j]:
                raise ValueError(f"freq_hz[{j}] ({name}) needs at least one frequency")
            if max(self.freq_hz[j]) > 2.0:
                raise ValueError(f"voluntary frequencies above 2 Hz ({name}) overlap the tremor band")
        lim = (math.radians(80), math.radians(40))
        for j in range(2):
            if self.amplitude_rad[j] + abs(self.offset_rad[j]) > lim[j]:
                raise ValueError("voluntary motion would leave the wrist range of motion (WFE ±80°, RUD ±40°)")
        return self


class TremorSection(_Strict):
    """[[tremor]]: one tremor torque component on a wrist DOF."""

    dof: Literal["wfe", "rud"]
    freq_hz: Annotated[float, Field(ge=1.0, le=20.0)]
    amplitude_nm: Annotated[float, Field(ge=0.0, le=2.0)]
    sweep_hz: NonNegFloat = 0.0
    sweep_period_s: PosFloat = 10.0
    phase_rad: Finite | None = None

    @model_validator(mode="after")
    def _sweep(self) -> TremorSection:
        if self.sweep_hz >= self.freq_hz:
            raise ValueError("sweep_hz must be smaller than freq_hz")
        return self


class _ControllerChoices(_Strict):
    """[controller]: exoskeleton controller; ``off`` leaves the exoskeleton worn but unpowered.

    The engine arms at the first cycle and starts the controller at ``exo_on_s`` (output ramped
    in over safety.ramp_s). ``active`` adds the BMFLC tremor term (eq. 4.40-4.41) over
    ``bmflc_band_hz`` in steps of ``bmflc_step_hz``. Gains default to the TAWE IO-RAC of
    docs/control.md."""

    kind: Literal["off", "pd", "smc", "iorac", "transparent", "servo_position"] = Field(
        default="off",
        description="off: worn, unpowered; pd / smc / iorac: the tracking controllers (docs/control.md); transparent:"
        " powered and armed but only the device's own gravity and friction compensated (a protocol's sham condition);"
        " servo_position: the servos hold the reference (sec. 6.3.2)",
    )
    active: bool = False
    exo_on_s: NonNegFloat = 2.0
    bmflc_band_hz: tuple[PosFloat, PosFloat] = (3.0, 7.0)
    bmflc_step_hz: Annotated[float, Field(ge=0.05, le=2.0)] = 0.25
    phase_compensation: bool = True
    wrist_model: Literal["frtw", "fwtr", "wrwr", "ellipsoidal"] | None = Field(
        default=None,
        description="the wrist model the controller's model assumes; default: the nominal frtw (the subject's own only"
        " with estimation.kinematics = known)",
    )
    reference: Literal["vme", "intended"] = Field(
        default="vme",
        description="r_y from the voluntary-movement estimate (eq. 5.3), or the [voluntary] trajectory itself,"
        " prescribed (sec. 4.4.2; use with the user's controller off)",
    )

    @model_validator(mode="after")
    def _band(self) -> _ControllerChoices:
        lo, hi = self.bmflc_band_hz
        if not lo < hi:
            raise ValueError("bmflc_band_hz must be (low, high) with low < high")
        return self


# The controller's gains and the model refresh rate: declared once, in the engine's configs.
CONTROLLER_GAINS = (
    "k_eps", "k_chi", "k_smc", "c_r1", "gamma_inv_bmflc", "fb_gain", "fb_peak_hz", "fb_peak_q", "fb_peak_gain_db",
)  # fmt: skip
# (to a type checker the generated sections are their bases; read their engine fields with
# tawe_lab.config_schema.engine_values, which is typed through the dataclass they come from)
if TYPE_CHECKING:
    ControllerSection = _ControllerChoices
else:
    ControllerSection = section_model(
        "ControllerSection",
        [
            (ControllerConfig, CONTROLLER_GAINS),
            (PipelineConfig, ("model_divisor", "rho_dot_estimator", "rho_observer_bandwidth_hz")),
        ],
        base=_ControllerChoices,
        doc=_ControllerChoices.__doc__ or "",
        defaults={"gamma_inv_bmflc": 1.0},
        shapes={"k_eps": (2,), "k_chi": (2,), "k_smc": (2,)},
    )


class ServoSection(_Strict):
    """[servos]: the XM430s' Current Limit per servo (A). With ``controller.kind =
    "servo_position"`` they run in current-based position mode and the limit is what bounds
    their force (sec. 6.3.2 used 0.2 and 0.15 A); otherwise in current mode."""

    current_limit_a: tuple[ServoCurrent, ServoCurrent] = Field(
        default=(1.0, 1.0),
        description="Current Limit per servo (A); the servos are given at most torque_max_nm / k_t of it"
        " (tawe sim --json reports effective_current_limit_a)",
    )


if TYPE_CHECKING:
    SafetySection = StrictSection
else:
    SafetySection = section_model(
        "SafetySection",
        [(SafetyLimits, None)],
        doc="[safety]: the limits the engine's supervisor enforces (DESIGN.md §6), declared once in"
        " tawe_engine.safety.SafetyLimits; none may exceed the hardware ceilings (2 N·m, the XM430's current and"
        " velocity ranges, the workspace's range of motion).",
    )


class _EstimationChoices(_Strict):
    """[estimation]: WKI model (ch. 3) and voluntary-movement estimator (ch. 5)."""

    wki_model: Literal["full", "simplified"] = Field(
        default="simplified",
        description="simplified (default: 17 states, steady in closed loop) or full (ch. 3, 119 states with the FLC"
        " and linear terms; as accurate in the loop on the published subject: docs/engine.md)",
    )
    wki_sparsity: bool = True
    wki_initial_guess: Literal["nominal", "zero"] = Field(
        default="nominal", description="start the WKI at the published subject's kinematics or at the text's zeros"
    )
    vme: Literal["default", "svr", "bmflc", "iir"] = "default"
    wki_prior_length_m: Annotated[float, Field(gt=0.0, le=0.1)] = Field(
        default=0.01,
        description="standard deviation (m) of the WKI's prior on the attachment vectors d_a,1 and d_a,2 around"
        " the initial guess (their P_xx,0): how far a strap may sit from the nominal place",
    )
    kinematics: Literal["identified", "known"] = Field(
        default="identified",
        description="identified: the WKI starts from the published subject and identifies this one; known: the"
        " controller and y use the subject's true kinematics and the EKF does not update (sec. 4.4.2)",
    )


if TYPE_CHECKING:
    EstimationSection = _EstimationChoices
else:
    EstimationSection = section_model(
        "EstimationSection",
        [(PipelineConfig, ("wki_divisor",))],
        base=_EstimationChoices,
        doc=_EstimationChoices.__doc__ or "",
    )


class BaseExcitationSection(_Strict):
    """[base_excitation]: translational forearm acceleration, a sum of sinusoids per world axis
    a_j(t) = Σ_k amplitude_m_s2[j] / K · sin(2π f_k t) (m/s²); rotation of the forearm is not modelled."""

    amplitude_m_s2: tuple[NonNegFloat, NonNegFloat, NonNegFloat] = (0.0, 0.0, 0.0)
    freq_hz: list[Annotated[float, Field(gt=0.0, le=30.0)]] = Field(default_factory=lambda: [1.0])

    @model_validator(mode="after")
    def _check(self) -> BaseExcitationSection:
        if not self.freq_hz:
            raise ValueError("freq_hz needs at least one frequency")
        if max(self.amplitude_m_s2) > 20.0:
            raise ValueError("base accelerations above 20 m/s² are not a seated-subject experiment")
        return self


class NoiseSection(_Strict):
    """[noise]: sensor noise. ``true`` uses the default level, a number sets the standard
    deviation (encoder: rad; imu: gyro rad/s and accelerometer in m/s² scaled by 10)."""

    encoder: bool | NonNegFloat = False
    imu: bool | NonNegFloat = False
    current: bool | NonNegFloat = Field(
        default=True, description="servo current sensor noise (A); true: two units of the XM430's 2.69 mA"
    )


class Scenario(_Strict):
    """A complete headless simulation scenario."""

    run: RunSection = RunSection()
    subject: SubjectSection = SubjectSection()
    exoskeleton: ExoskeletonSection = ExoskeletonSection()
    voluntary: VoluntarySection = VoluntarySection()
    tremor: list[TremorSection] = Field(default_factory=list)
    controller: ControllerSection = ControllerSection()
    noise: NoiseSection = NoiseSection()
    base_excitation: BaseExcitationSection = BaseExcitationSection()
    servos: ServoSection = ServoSection()
    safety: SafetySection = SafetySection()
    estimation: EstimationSection = EstimationSection()

    @model_validator(mode="after")
    def _exo_on(self) -> Scenario:
        if self.controller.exo_on_s + 2.0 >= self.run.duration_s:
            raise ValueError(
                "controller.exo_on_s + 2 s must be before the end of the run (run.duration_s): the metrics use that segment"
            )
        return self


class ScenarioError(ConfigError):
    """An invalid scenario: ``problems`` is one (field path, message) per problem, the path as
    a tuple of keys and list indices (``("tremor", 0, "freq_hz")``); the message has them all,
    one line each."""

    def __init__(self, source: str, problems: list[tuple[tuple[str | int, ...], str]]) -> None:
        self.problems = problems
        lines = [f"{source}: invalid scenario"]
        lines += [f"  {'.'.join(str(p) for p in loc) or '(root)'}: {msg}" for loc, msg in problems]
        super().__init__("\n".join(lines))


def _problems(err: ValidationError) -> list[tuple[tuple[str | int, ...], str]]:
    out: list[tuple[tuple[str | int, ...], str]] = []
    for e in err.errors():
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key (check the spelling; see docs/scenario.md)"
        out.append((tuple(e["loc"]), msg))
    return out


def parse_scenario(data: dict[str, object], source: str = "scenario") -> Scenario:
    """Validate a scenario mapping; raises :class:`ScenarioError` with field-named messages."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(source, _problems(err)) from None


def load_scenario(path: str | Path, *, duration_s: float | None = None) -> Scenario:
    """Read and validate a TOML scenario file (``duration_s`` overrides [run].duration_s)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"cannot read scenario file: {err.strerror}", field=str(p)) from None
    return _scenario_from_toml(text, str(p), duration_s)


def example_scenario(name: str, *, duration_s: float | None = None) -> Scenario:
    """A shipped example (:mod:`tawe_lab.example_scenarios`), validated, as :func:`load_scenario`."""
    return _scenario_from_toml(example_text(name), f"examples/{name.removesuffix('.toml')}.toml", duration_s)


def _scenario_from_toml(text: str, source: str, duration_s: float | None) -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from None
    if duration_s is not None:
        run = dict(data.get("run", {}))  # type: ignore[call-overload]
        run["duration_s"] = duration_s
        data["run"] = run
    return parse_scenario(data, source)


def scenario_json_schema() -> dict[str, object]:
    """JSON schema of the scenario format (written to docs/scenario.schema.json)."""
    return Scenario.model_json_schema()
