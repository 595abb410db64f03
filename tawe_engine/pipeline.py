"""One 250 Hz cycle of the full control framework (Fig. 6.5), the same in every mode.

    encoders q_exo (6,) --exo forward kinematics (eq. 3.29)--> ξ_a,end (4,), d_a,end (3,)
    gyro, accel (3,)    --tilt fusion--> gravity direction ĝ (3,)
    ξ_a,end, d_a,end    --WKI (ch. 3)--> y = ρ̂ (2,)    --filtered difference--> ẏ (2,)
    y                   --VME per DOF (ch. 5)--> y_vol (2,)
    y_vol               --reference planner (eq. 5.3)--> r, ṙ, r̈ (2,)   (or a prescribed trajectory)
    y, ẏ, r, ṙ, r̈      --controller (ch. 4)--> u_cmd (2,)  --safety supervisor--> u_out (2,)

Servo position mode (``controller_kind = "servo_position"``, the passive protocol of sec. 6.3.2): the
VME runs on the servo joint angles q_exo[0:2] themselves, the planner keeps its reference inside
``servo_reference``'s range, and the output is the servos' goal position (``goal``, rad) —
the servos' own current-limited position loop does the rest. Armed (or paused) the goal is the
present angle (no force); started, it blends from the present angle to r over the ramp-in.

Stages are gated on their upstream (sec. 6.2.2): when the WKI rejects its step or the VME
flags its input for more than ``upstream_stale_cycles`` cycles the controller *pauses* — zero
output, adaptation frozen — and resumes when both are healthy again (events
``controller_paused`` / ``controller_resumed``). Safety trips (see :mod:`tawe_engine.safety`)
latch the engine in ESTOP.

The engine state machine (:mod:`tawe_engine.states`) changes only through :meth:`Pipeline.command`,
and parameters only through :meth:`Pipeline.update_parameters`; the runtime calls both between
cycles, so every change applies atomically at a cycle boundary. Engine time is
``cycle × nominal period`` (deterministic); the *measured* period is passed in and used where
wall time matters (ẏ, the ramp-in).

WKI: the EKF updates the kinematic parameters every ``wki_divisor`` cycles; the output
y = [κ_1, κ_3] with κ = κ(ξ*_a,1 ⊗ ξ_a,end) (eq. 3.11) is computed every cycle from the
measured rotation and the current ξ_a,1 (measured on the sim plant: as accurate as the filter's
own κ state, docs/engine.md). ẏ is the difference of y over the measured period through a
2nd-order Butterworth at ``rho_dot_cutoff_hz`` (``rho_dot_estimator="difference"``, default), or
the extended-state observer's (``"observer"``, :mod:`tawe_engine.estimation.rho_observer`), fed
each cycle the measured y and J_uᵀ u_out of the cycle before; the controller then also takes
the observer's ŷ as its y (the VME, the supervisor and the telemetry keep the measured y).

Known kinematics (``wki_adapt=False``, the ch. 4 study's first case): the EKF never updates and
y = κ(ξ*_a,1 ⊗ ξ_a,end) uses the configured ξ_a,1 (the subject's true one in simulation).
Prescribed trajectory (``trajectory`` set): r_y is the given harmonic trajectory instead of the
planner's output — the "arbitrarily defined" r_y of sec. 4.4.2 and a prescribed-motion mode; the
VME still runs (telemetry) but no longer gates the controller.

Controller model: the controller uses the kinematics and known inertias given in
:class:`PipelineConfig` (the subject's nominal geometry, hand unknown) while its output y comes
from the WKI; ``model_divisor`` > 1 refreshes the model terms (M_ct, C_ct, g_ct, Λ, Λ̇, the hand
regressor's kinematics) every that many cycles and reuses them in between (DESIGN.md §8).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from tawe_engine.control.controllers import ControllerConfig, TrackingController
from tawe_engine.control.loop_model import check_shaped_feedback
from tawe_engine.control.reference import PrescribedTrajectory, ReferenceConfig, ReferencePlanner, TrajectoryConfig
from tawe_engine.control.tawe_model import N_HAND_PARAMS, TaweControlModel
from tawe_engine.dynamics.reduced import neutral_inertia
from tawe_engine.errors import ClosureError, ConfigError
from tawe_engine.estimation.lowpass import CausalLowPass, LowPassConfig
from tawe_engine.estimation.rho_observer import RhoObserver, RhoObserverConfig
from tawe_engine.estimation.tilt import TiltConfig, TiltEstimator
from tawe_engine.estimation.vme import make_vme
from tawe_engine.estimation.wki import WKIConfig, WristKinematicsIdentifier
from tawe_engine.io import SensorFrame
from tawe_engine.kinematics.tawe_chain import ExoForwardKinematics, build_tawe_tree
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import TaweParams
from tawe_engine.safety import TAWE_SERVO_TORQUE_CONSTANTS_NM_A, Event, SafetyLimits, SafetySupervisor
from tawe_engine.schema import catalogue, check_fields, param, specs
from tawe_engine.states import ENGINE_TRANSITIONS, EngineState, IllegalTransition, StateMachine
from tawe_engine.telemetry import TELEMETRY

__all__ = [
    "DEFAULT_IORAC",
    "HAND_P_LOWER",
    "HAND_P_UPPER",
    "Pipeline",
    "PipelineConfig",
    "config_with_changes",
    "parameter_catalogue",
]

Array = NDArray[np.float64]

# The published TAWE IO-RAC gains (parameter sheet §C.2) with Γ₁ one tenth of the published one:
# at the published rate the update learns the user's own voluntary torque as "hand model error"
# and resists voluntary motion (3.2° vs 0.5° tracking RMS on the same closed loop, docs/engine.md).
# Hand unknown, p̂ = 0 at start; the parameter box keeps the hand estimate physical under sensor noise (docs/control.md): mass and
# tetrahedron vertex masses 0…1.5 kg, inertia about the hand frame ≤ 0.01 kg·m² on the diagonal
# (the published hand: 0.656 kg, 0.9-2.2·10⁻³ kg·m² about its COM), |off-diagonal| ≤ 0.005.
HAND_P_LOWER = (0.0, 0.0, -0.005, -0.005, 0.0, -0.005, 0.0, 0.0, 0.0, 0.0)
HAND_P_UPPER = (1.5, 0.01, 0.005, 0.005, 0.01, 0.005, 0.01, 1.5, 1.5, 1.5)
DEFAULT_IORAC = ControllerConfig(
    kind="iorac",
    k_eps=(4.0, 4.0),
    k_chi=(0.25, 0.25),
    c_r1=2.0,
    gamma_inv=(0.1, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.1, 0.1, 0.1),
    p_lower=HAND_P_LOWER,
    p_upper=HAND_P_UPPER,
    bmflc_amplitude_max=0.5,
)


@dataclass(frozen=True)
class PipelineConfig:
    """Everything one cycle needs; validated once (each part validates its own fields)."""

    rate_hz: float = 250.0
    controller_kind: Literal["off", "pd", "smc", "iorac", "transparent", "servo_position"] = "off"
    control: ControllerConfig = DEFAULT_IORAC
    params: TaweParams = field(default_factory=TaweParams)
    wrist_model: str = param(
        "frtw", unit="", choices=("frtw", "fwtr", "wrwr", "ellipsoidal"), doc="the wrist model the controller's model assumes",
        eq="eq. 2.11-2.16",
    )  # fmt: skip
    wki: WKIConfig = field(default_factory=WKIConfig)
    vme: str = "default"
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    servo_reference: ReferenceConfig = field(
        default_factory=lambda: ReferenceConfig(lower_rad=(-1.2, -1.2), upper_rad=(1.2, 1.2))
    )  # servo_position mode: the range of the servo joints' reference (rad)
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    tilt: TiltConfig = field(default_factory=TiltConfig)
    upstream_stale_cycles: int = param(
        2, unit="cycles", kind="int", lo=0, hi=25,
        doc="the controller pauses when the WKI or the VME is unhealthy for more than this many cycles (sec. 6.2.2)",
    )  # fmt: skip
    rho_dot_estimator: str = param(
        "difference", unit="", choices=("observer", "difference"),
        doc="how ẏ (and the controller's y) are estimated: the extended-state observer with the applied torque, or the"
        " filtered difference of y", eq="docs/control.md",
    )  # fmt: skip
    rho_observer_bandwidth_hz: float = param(
        15.0, unit="Hz", lo=0.5, hi=60.0, live=True,
        doc="bandwidth of the observer of y and ẏ: higher follows faster and passes more encoder noise",
    )  # fmt: skip
    rho_dot_cutoff_hz: float = param(
        20.0, unit="Hz", lo=0.0, lo_open=True, hi=125.0, hi_open=True, doc="cut-off of the filtered difference that gives ẏ"
    )
    model_divisor: int = param(
        2, unit="cycles", kind="int", lo=1, hi=25,
        doc="refresh the controller's model terms every N cycles (measured: as good as every cycle, docs/engine.md)",
    )  # fmt: skip
    wki_divisor: int = param(
        4, unit="cycles", kind="int", lo=1, hi=25,
        doc="run the WKI parameter update every N cycles (measured: cheaper and more accurate, docs/engine.md)",
    )  # fmt: skip
    wki_adapt: bool = param(True, unit="", doc="false: known kinematics, the EKF never updates (sec. 4.4.2)")
    trajectory: TrajectoryConfig | None = None  # prescribed r_y instead of the planner
    # the servos' torque–current model (device calibration, not a parameter): measured current × k_t is the torque
    # that the supervisor holds under torque_max_nm in every actuation mode
    servo_torque_constant_nm_a: tuple[float, float] = TAWE_SERVO_TORQUE_CONSTANTS_NM_A

    def __post_init__(self) -> None:
        if self.controller_kind not in ("off", "pd", "smc", "iorac", "transparent", "servo_position"):
            raise ConfigError("must be off, pd, smc, iorac, transparent or servo_position", field="controller.kind")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError("must be positive", field="pipeline.rate_hz")
        check_fields(self, "pipeline")
        for name, sub in (
            ("wki", self.wki.rate_hz),
            ("reference", self.reference.rate_hz),
            ("servo_reference", self.servo_reference.rate_hz),
            ("tilt", self.tilt.rate_hz),
        ):
            if abs(sub - self.rate_hz) > 1e-9:
                raise ConfigError(f"must equal the cycle rate {self.rate_hz} Hz", field=f"{name}.rate_hz")
        if abs(self.control.dt * self.rate_hz - 1.0) > 1e-9:
            raise ConfigError("must be one cycle period", field="controller.dt")
        if not self.rho_dot_cutoff_hz < self.rate_hz / 2:
            raise ConfigError("must be below the Nyquist rate", field="pipeline.rho_dot_cutoff_hz")
        if not self.rho_observer_bandwidth_hz < self.rate_hz / 4:
            raise ConfigError("must be below a quarter of the cycle rate", field="pipeline.rho_observer_bandwidth_hz")
        if self.trajectory is not None:
            PrescribedTrajectory(self.trajectory, self.reference)  # validates it against the range of motion
        if self.controller_kind in ("pd", "smc", "iorac"):  # a shaped feedback must leave the loop its margin
            hz = self.rho_observer_bandwidth_hz if self.rho_dot_estimator == "observer" else self.rho_dot_cutoff_hz
            control = replace(self.control, kind=_kind(self.controller_kind))
            check_shaped_feedback(self.params, WristModel(self.wrist_model), control, self.rho_dot_estimator, hz)


class Pipeline:
    """The engine's cycle. ``cycle(frame, new_frame, period_s, heartbeat_age_s, overrun_streak)``
    returns u_out (2,) (a view, N·m) and fills :attr:`row` (the telemetry frame)."""

    def __init__(self, config: PipelineConfig | None = None) -> None:
        self.config = c = config or PipelineConfig()
        self.dt = 1.0 / c.rate_hz
        self.sm: StateMachine[EngineState] = StateMachine(EngineState.IDLE, ENGINE_TRANSITIONS, "engine")
        tree = build_tawe_tree(c.params, WristModel(c.wrist_model))
        self.fk = ExoForwardKinematics(tree)
        self.tilt = TiltEstimator(c.tilt)
        self.supervisor = SafetySupervisor(c.safety, torque_constant_nm_a=c.servo_torque_constant_nm_a)
        self.events: list[Event] = []
        self.row = TELEMETRY.row()
        self._sl = TELEMETRY.slices
        self.u_cmd = np.zeros(2)
        self.u_out = np.zeros(2)
        self.goal = np.zeros(2)  # servo_position mode: goal joint angles (rad)
        self._q_servo = np.zeros(2)
        self.rho_dot = np.zeros(2)
        self._rho_prev = np.zeros(2)
        self.rho = self._rho_prev
        self.y_ctl = self._rho_prev  # the controller's y: the observer's ŷ, or the measured y
        self._u_y = np.zeros(2)  # the generalized torque J_uᵀ u_out applied since the last frame
        self._a_rd = 0.0
        self.cycle_index = 0
        self.t = 0.0
        self.t_start = math.nan
        self.paused = True
        self.fault: str | None = None  # a failing safety check while idle (blocks arming)
        self._bad_upstream = 0
        self.model: TaweControlModel | None = None
        self.controller: TrackingController | None = None
        self._J_u = np.eye(2)
        self._build_estimators()
        self._build_controller()
        self._set_derivative_filter()

    # ------------------------------------------------------------------ construction
    def _build_estimators(self) -> None:
        c = self.config
        self.wki = WristKinematicsIdentifier(c.wki)
        self.vme = make_vme(c.vme, fs=c.rate_hz, n_channels=2)
        self.planner = ReferencePlanner(c.servo_reference if self.position_mode else c.reference)
        self.trajectory = None if c.trajectory is None else PrescribedTrajectory(c.trajectory, c.reference)
        self._have_rho = False
        self._wki_ok = not c.wki_adapt
        self._wki_status = "not run" if c.wki_adapt else "known kinematics"
        par = self.wki.parameters()
        for ch, name in (("wki_c_xi", "c_xi"), ("wki_d_a1_m", "d_a1_m"), ("wki_d_a2_m", "d_a2_m"), ("wki_xi_a1", "xi_a1")):
            self.row[self._sl[ch]] = np.asarray(par[name], dtype=float)

    @property
    def position_mode(self) -> bool:
        return self.config.controller_kind == "servo_position"

    def _build_controller(self) -> None:
        c = self.config
        if c.controller_kind in ("off", "servo_position"):
            self.model, self.controller = None, None
            return
        self.model = TaweControlModel(c.params, WristModel(c.wrist_model))
        self.controller = TrackingController(replace(c.control, kind=_kind(c.controller_kind)), n_p=N_HAND_PARAMS)
        self._J_u = self.model.J_u.copy()

    def _set_derivative_filter(self) -> None:
        c = self.config
        self._rd_filter = CausalLowPass(LowPassConfig(fs=c.rate_hz, cutoff_hz=c.rho_dot_cutoff_hz, order=2), 2)
        self._rd_raw = np.zeros(2)
        self.observer: RhoObserver | None = None
        self.y_ctl = self._rho_prev
        if c.rho_dot_estimator == "observer":
            inertia = neutral_inertia(c.params, WristModel(c.wrist_model))  # nominal hand, the engine's model
            self.observer = RhoObserver(RhoObserverConfig(c.rate_hz, inertia, c.rho_observer_bandwidth_hz))
            self.y_ctl = self.observer.y_hat

    @property
    def state(self) -> EngineState:
        return self.sm.state

    # ------------------------------------------------------------------ commands (between cycles)
    def command(self, name: str, *, cause: str = "operator") -> EngineState:
        """arm | disarm | start | stop | estop | clear_estop; raises IllegalTransition with the reason."""
        if name == "arm" and self.controller is None and not self.position_mode:
            raise IllegalTransition('the controller is "off": there is nothing to arm')
        if name == "arm" and self.fault is not None:
            raise IllegalTransition(f"cannot arm while a safety check fails ({self.fault})")
        if name == "start" and not self._have_rho:
            raise IllegalTransition("no wrist estimate yet (the WKI has not run): cannot start")
        before = self.sm.state
        after = self.sm.fire(name)
        if name == "start":
            self.t_start = self.t
        if name == "clear_estop":
            self.supervisor.reset_watchdogs()
        self.events.append(Event(self.t, "command", name, {"from": before.name.lower(), "to": after.name.lower(), "by": cause}))
        return after

    def trip(self, cause: str, values: dict[str, float | str]) -> None:
        """Latch ESTOP with a cause (the supervisor's trips and the operator's e-stop)."""
        before = self.sm.state
        if before is not EngineState.ESTOP:
            self.sm.fire("estop")
        v: dict[str, float | str] = {"from": before.name.lower()}
        v.update(values)
        self.events.append(Event(self.t, "trip", cause, v))
        self.u_out[:] = 0.0

    def marker(self, label: str) -> None:
        self.events.append(Event(self.t, "marker", label))

    def warning(self, cause: str, message: str) -> None:
        """Record something the operator should know that does not stop the run (for example
        that the loop did not get real-time scheduling)."""
        self.events.append(Event(self.t, "warning", cause, {"message": message}))

    def update_parameters(self, changes: dict[str, Any]) -> None:
        """Apply ``{"controller.k_chi": [..], "safety.torque_max_nm": 1.5, ...}`` atomically:
        everything is validated first (:func:`config_with_changes`, refusing what is unsafe while
        torque is enabled), then the stages that changed are rebuilt or retuned."""
        new_cfg = config_with_changes(self.config, changes, armed=self.sm.state.torque_enabled)
        # validated: apply
        old = self.config
        self.config = new_cfg
        if new_cfg.controller_kind != old.controller_kind and "servo_position" in (new_cfg.controller_kind, old.controller_kind):
            self._build_estimators()  # the planner works in another space
        if new_cfg.controller_kind != old.controller_kind or (
            self.controller is not None and new_cfg.control.bmflc_freqs_hz != old.control.bmflc_freqs_hz
        ):
            self._build_controller()
        elif self.controller is not None and new_cfg.control != old.control:
            self.controller.set_config(replace(new_cfg.control, kind=_kind(new_cfg.controller_kind)))
        if new_cfg.safety != old.safety:
            self.supervisor.set_limits(new_cfg.safety)
        if new_cfg.reference != old.reference:
            st = (self.planner.r.copy(), self.planner.r_dot.copy(), self.planner.r_ddot.copy())
            self.planner = ReferencePlanner(new_cfg.reference)
            self.planner.r[:], self.planner.r_dot[:], self.planner.r_ddot[:] = st
        if (new_cfg.wki, new_cfg.vme, new_cfg.wki_adapt, new_cfg.trajectory) != (old.wki, old.vme, old.wki_adapt, old.trajectory):
            self._build_estimators()
        derivative = ("rho_dot_cutoff_hz", "rho_dot_estimator", "rho_observer_bandwidth_hz", "params", "wrist_model")
        if any(getattr(new_cfg, k) != getattr(old, k) for k in derivative):
            started = self.observer is not None and self.observer.started
            self._set_derivative_filter()
            if started and self.observer is not None:  # a live change: the new observer starts where y is
                self.observer.reset(self.rho)
        self.events.append(Event(self.t, "parameters", "update", {k: str(v) for k, v in changes.items()}))

    # ------------------------------------------------------------------ the cycle
    def cycle(
        self,
        frame: SensorFrame,
        new_frame: bool,
        period_s: float,
        heartbeat_age_s: float = 0.0,
        overrun_streak: int = 0,
    ) -> Array:
        row, sl = self.row, self._sl
        self.t = self.cycle_index * self.dt
        row[sl["t_s"]] = self.t
        row[sl["cycle"]] = self.cycle_index
        row[sl["trip"]] = 0.0
        self.cycle_index += 1
        self.u_cmd[:] = 0.0
        self.u_out[:] = 0.0
        tripped = self.sm.state is EngineState.ESTOP

        trip = self.supervisor.check_frame(new_frame, frame.valid)
        if trip is None and new_frame and frame.valid:
            trip = self._estimate(frame, period_s)
        if trip is None and self._have_rho:
            trip = self.supervisor.check(
                self.rho, self.rho_dot, frame.servo_current_a, frame.hw_error, heartbeat_age_s, overrun_streak,
                self.sm.state.torque_enabled,
            )  # fmt: skip
        if trip is None and self.sm.state is EngineState.RUNNING and self.controller is not None and not self.paused:
            trip = self._control()
        if trip is not None and not tripped:
            if self.sm.state.torque_enabled:
                self.trip(*trip)
                row[sl["trip"]] = 1.0
            elif trip[0] != self.fault:  # idle, torque already off: a fault blocks arming, no latch
                self.events.append(Event(self.t, "fault", trip[0], dict(trip[1])))
        if (trip[0] if trip is not None else None) != self.fault:
            if trip is None and self.fault is not None:
                self.events.append(Event(self.t, "fault", "cleared", {"was": self.fault}))
            self.fault = trip[0] if trip is not None else None
        state = self.sm.state
        ramp = 0.0
        if state is EngineState.RUNNING and not self.paused:
            ramp = self.supervisor.ramp_factor(self.t - self.t_start)
            if not self.supervisor.limit(self.u_cmd, self._J_u, self.rho, ramp, self.u_out):
                self.trip("nonfinite", {"stage": "controller"})
                row[sl["trip"]] = 1.0
        state = self.sm.state
        if self.observer is not None:  # what the observer predicts with next cycle
            np.dot(self._J_u.T, self.u_out, out=self._u_y)
        row[sl["engine_state"]] = state.value
        row[sl["frame_seq"]] = frame.seq
        row[sl["servo_current_a"]] = frame.servo_current_a
        row[sl["u_cmd_nm"]] = self.u_cmd
        row[sl["u_out_nm"]] = self.u_out
        row[sl["torque_enabled"]] = 1.0 if state.torque_enabled else 0.0
        row[sl["ramp"]] = ramp
        row[sl["controller_paused"]] = 1.0 if self.paused else 0.0
        if self.controller is not None:
            row[sl["p_hat_hand_mass_kg"]] = self.controller.p_hat[0]
        if self.position_mode:
            if not self._servo_goal(ramp):
                self.trip("nonfinite", {"stage": "servo_goal"})
                row[sl["trip"]] = 1.0
            row[sl["servo_goal_rad"]] = self.goal if self.sm.state.torque_enabled else np.nan
            row[sl["engine_state"]] = self.sm.state.value
        return self.u_out

    def _servo_goal(self, ramp: float) -> bool:
        """servo_position mode: goal = q + ramp (r − q) while running, q (no force) otherwise,
        inside the servo reference range. False if not finite."""
        q, g = self._q_servo, self.goal
        if self.sm.state is EngineState.RUNNING and not self.paused:
            r = self.planner.r if self.trajectory is None else self.trajectory.r
            np.subtract(r, q, out=g)
            g *= ramp
            g += q
        else:
            g[:] = q
        rc = self.config.servo_reference
        np.clip(g, rc.lower_rad, rc.upper_rad, out=g)
        return _finite(g)

    @property
    def torque_enabled(self) -> bool:
        return self.sm.state.torque_enabled

    def _estimate(self, frame: SensorFrame, period_s: float) -> tuple[str, dict[str, float | str]] | None:
        row, sl = self.row, self._sl
        enc, gyro, acc = frame.encoders_rad, frame.gyro_rad_s, frame.accel_m_s2
        row[sl["encoders_rad"]] = enc
        row[sl["gyro_rad_s"]] = gyro
        row[sl["accel_m_s2"]] = acc
        if not _finite(enc, gyro, acc):
            return "nonfinite", {"stage": "sensors"}
        c = self.config
        xi, d = self.fk.measure(enc)
        if not _finite(xi, d):
            return "nonfinite", {"stage": "forward_kinematics"}
        row[sl["g_dir"]] = self.tilt.step(gyro, acc)
        if c.wki_adapt and (self.cycle_index - 1) % c.wki_divisor == 0:  # EKF parameter update (ch. 3)
            est = self.wki.step(xi, d)
            self._wki_ok = est.ok
            self._wki_status = est.status
            row[sl["wki_c_xi"]] = est.c_xi
            row[sl["wki_d_a1_m"]] = est.d_a1
            row[sl["wki_d_a2_m"]] = est.d_a2
            row[sl["wki_xi_a1"]] = est.xi_a1
        rho = self.wki.rho_from(xi)  # y = κ(ξ*_a,1 ⊗ ξ_a,end) (eq. 3.11), every cycle
        if not _finite(rho):
            return "nonfinite", {"stage": "wki"}
        row[sl["wki_ok"]] = 1.0 if self._wki_ok else 0.0
        # ẏ: difference over the measured period, 2nd-order Butterworth at rho_dot_cutoff_hz
        dt = period_s if period_s > 0.0 and math.isfinite(period_s) else self.dt
        if self.observer is not None:  # ŷ, ẏ from the torque applied and the measured y
            self.observer.step(rho, self._u_y)
            self.rho_dot[:] = self.observer.v_hat
        elif self._have_rho:
            np.subtract(rho, self._rho_prev, out=self._rd_raw)
            self._rd_raw /= dt
            self.rho_dot[:] = self._rd_filter.step(self._rd_raw)
        self._rho_prev[:] = rho
        self.rho = self._rho_prev
        if self.position_mode:
            self._q_servo[:] = enc[0:2]
        y_vol = np.asarray(self.vme.step(self._q_servo if self.position_mode else rho))
        vme_ok = not self.vme.flag
        if not _finite(self.rho_dot):
            return "nonfinite", {"stage": "rho_dot"}
        if vme_ok and not _finite(y_vol):
            return "nonfinite", {"stage": "vme"}
        row[sl["rho_rad"]] = rho
        row[sl["rho_dot_rad_s"]] = self.rho_dot
        row[sl["y_vol_rad"]] = y_vol
        row[sl["vme_ok"]] = 1.0 if vme_ok else 0.0
        p: ReferencePlanner | PrescribedTrajectory
        if self.trajectory is not None:
            healthy = self._wki_ok
            self._have_rho = True
            p = self.trajectory
            p.at(self.t)
        else:
            healthy = vme_ok if self.position_mode else self._wki_ok and vme_ok
            if not self._have_rho:
                self.planner.reset(y_vol)
                self._have_rho = True
            elif healthy:
                self.planner.step(y_vol)
            p = self.planner
        if not _finite(p.r, p.r_dot, p.r_ddot):
            return "nonfinite", {"stage": "reference"}
        row[sl["r_rad"]] = p.r
        row[sl["r_dot_rad_s"]] = p.r_dot
        row[sl["r_ddot_rad_s2"]] = p.r_ddot
        self._bad_upstream = 0 if healthy else self._bad_upstream + 1
        paused = self._bad_upstream > self.config.upstream_stale_cycles
        if paused != self.paused and self.controller is not None:
            if not paused and self.controller.shaping is not None:
                self.controller.shaping.reset()  # the shaped feedback resumes at rest on the new χ
            self.events.append(
                Event(self.t, "controller", "paused" if paused else "resumed", {"wki": self._wki_status, "vme_ok": float(vme_ok)})
            )
        self.paused = paused
        return None

    def _control(self) -> tuple[str, dict[str, float | str]] | None:
        assert self.model is not None and self.controller is not None
        if (self.cycle_index - 1) % self.config.model_divisor == 0:
            try:
                self.model.update(self.y_ctl, self.rho_dot)
            except ClosureError as err:
                return "model", {"error": str(err)}
            self._J_u = self.model.J_u
        p = self.planner if self.trajectory is None else self.trajectory
        u = self.controller.step(self.t, self.y_ctl, self.rho_dot, p.r, p.r_dot, p.r_ddot, self.model)
        if not _finite(u):
            return "nonfinite", {"stage": "controller"}
        self.u_cmd[:] = u
        return None


def _kind(k: str) -> Literal["pd", "smc", "iorac", "transparent"]:
    if k == "pd":
        return "pd"
    if k == "smc":
        return "smc"
    if k == "iorac":
        return "iorac"
    if k == "transparent":
        return "transparent"
    raise ConfigError("no controller to build for kind 'off'", field="controller.kind")


def _finite(*arrays: Array) -> bool:
    """True if every element is finite: NaN and ±Inf propagate into the sum (an overflow to Inf
    of absurdly large finite values also counts as not finite, which is the safe side). The
    stages' vectors are short: a Python sum of ``tolist()`` costs a fifth of ``ndarray.sum()``
    (0.3 vs 1.4 µs), and this runs ~17 times a cycle."""
    total = 0.0
    for a in arrays:
        total += sum(a.tolist()) if a.ndim == 1 else float(a.sum())
    return math.isfinite(total)


def _sections(c: PipelineConfig) -> dict[str, Any]:
    """The config objects behind each parameter section (vme.kind and controller.kind apart)."""
    return {"controller": c.control, "safety": c.safety, "reference": c.reference, "wki": c.wki, "pipeline": c}


def config_with_changes(c: PipelineConfig, changes: dict[str, Any], *, armed: bool) -> PipelineConfig:
    """``c`` with ``{"controller.k_chi": [..], "safety.torque_max_nm": 1.5, ...}`` applied, every
    value validated by its declaration (:mod:`tawe_engine.schema`: finite, in bounds, integral
    counts, one entry per DOF) and then by the config's cross-field checks; raises ConfigError
    naming the key. With ``armed`` (torque enabled) only fields declared ``live`` change, and
    safety limits only tighter, judged field by field (NaN refused). Pure: ``c`` is not changed
    (the service validates parameter sets with it)."""
    groups: dict[str, dict[str, Any]] = {}
    for key, value in changes.items():
        sec, _, name = key.partition(".")
        if not name:
            raise ConfigError("parameter names are section.field", field=key)
        groups.setdefault(sec, {})[name] = value
    sections = _sections(c)
    for sec, kv in groups.items():
        if sec == "vme":
            if set(kv) != {"kind"}:
                raise ConfigError("only vme.kind exists", field=f"vme.{sorted(set(kv) - {'kind'})[0]}")
            if armed:
                raise ConfigError("cannot change vme.kind while torque is enabled (disarm first)", field="vme.kind")
            continue
        if sec not in sections:
            raise ConfigError("unknown section (controller, safety, reference, wki, vme, pipeline)", field=_key_of(sec, kv))
        declared = specs(sections[sec])
        known = set(declared) | ({"kind"} if sec == "controller" else set())
        for k in kv:
            if k not in known:
                raise ConfigError(f"unknown parameter (known: {', '.join(sorted(known))})", field=f"{sec}.{k}")
        if armed and sec != "safety":
            frozen = sorted(k for k in kv if k == "kind" or not declared[k].live)
            if frozen:
                raise ConfigError(
                    f"cannot change {sec}.{frozen[0]} while torque is enabled (disarm first)", field=f"{sec}.{frozen[0]}"
                )
    new_cfg = c
    for sec, kv in groups.items():
        kv = dict(kv)
        if sec == "vme":
            make_vme(_string(kv["kind"], "vme.kind"), fs=c.rate_hz)  # validates the name
            new_cfg = replace(new_cfg, vme=kv["kind"])
        elif sec == "controller":
            if "kind" in kv:
                new_cfg = replace(new_cfg, controller_kind=_string(kv.pop("kind"), "controller.kind"))  # type: ignore[arg-type]
            new_cfg = replace(new_cfg, control=_replace_checked(new_cfg.control, kv, "controller"))
        elif sec == "safety":
            lim = _replace_checked(new_cfg.safety, kv, "safety")
            if armed:
                looser = lim.relaxed_fields(new_cfg.safety)
                if looser:
                    raise ConfigError(f"cannot relax {', '.join(looser)} while torque is enabled", field=f"safety.{looser[0]}")
            new_cfg = replace(new_cfg, safety=lim)
        elif sec == "reference":
            new_cfg = replace(new_cfg, reference=_replace_checked(new_cfg.reference, kv, "reference"))
        elif sec == "wki":
            new_cfg = replace(new_cfg, wki=_replace_checked(new_cfg.wki, kv, "wki"))
        else:
            new_cfg = _replace_checked(new_cfg, kv, "pipeline")
    return replace(new_cfg)  # re-run the whole-config validation


def _key_of(sec: str, kv: dict[str, Any]) -> str:
    return f"{sec}.{next(iter(kv))}" if kv else sec


def _string(v: Any, key: str) -> str:
    if not isinstance(v, str):
        raise ConfigError("must be a string", field=key)
    return v


def parameter_catalogue(c: PipelineConfig) -> list[dict[str, Any]]:
    """Every parameter :func:`config_with_changes` accepts, with its value in ``c`` and its
    declaration (unit, doc, bounds, kind, shape, live, tighter, eq; :func:`tawe_engine.schema.catalogue`).
    ``live``: may change while torque is enabled (safety limits: always, only tighter)."""
    out: list[dict[str, Any]] = [
        _kind_entry("controller.kind", c.controller_kind, ("off", "pd", "smc", "iorac", "transparent", "servo_position"))
    ]
    for sec, obj in _sections(c).items():
        out += catalogue(obj, sec, live_override=True if sec == "safety" else None)
    out.append(_kind_entry("vme.kind", c.vme, ("default", "svr", "bmflc", "iir")))
    return out


def _kind_entry(key: str, value: str, choices: tuple[str, ...]) -> dict[str, Any]:
    return {
        "key": key, "value": value, "unit": "", "doc": "which " + key.split(".")[0] + " runs", "kind": "str",
        "minimum": None, "maximum": None, "exclusive_minimum": False, "exclusive_maximum": False, "shape": [],
        "nullable": False, "choices": list(choices), "live": False, "tighter": None, "eq": "",
    }  # fmt: skip


def _replace_checked(obj: Any, kv: dict[str, Any], section: str) -> Any:
    try:
        return replace(obj, **kv)
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(str(err), field=section) from None
