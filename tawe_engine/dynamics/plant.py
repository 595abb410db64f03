"""The simulated plant: constrained multibody human + TAWE system, fixed-step RK4 (app. B).

State ``x = [q (n), q̇ (n), ∫e_user (2)]`` with n = 8 for TAWE (q = [ρ_WFE, ρ_RUD, q_exo1..6]).
Generalized forces (MA.2, eq. 2.38-2.45):

* user torque on the wrist coordinates: the hypothetical user PID of eq. 4.15 tracking the
  voluntary reference r_user(t), written with ε = y − r so that it is stabilizing
  (the printed ``r − y`` contradicts eq. 4.16-4.17; see docs/dynamics.md), plus tremor
  torques and any external wrist torque;
* servo torques on the actuated exo joints (zero-order hold between control cycles);
* gravity and optional translational base (forearm) acceleration, linear joint damping.

The attachment constraint (eq. 2.19) is enforced by Lagrange multipliers with Baumgarte
stabilization (eq. B.7-B.9, :mod:`tawe_engine.dynamics.multibody`). The user PID and the
excitation are evaluated inside every RK4 stage (continuous-time human); servo inputs are held.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from tawe_engine.dynamics.multibody import constrained_accel, mass_bias_gravity
from tawe_engine.errors import ConfigError, SimulationError
from tawe_engine.kinematics.attachment import attachment_constraint
from tawe_engine.kinematics.closure import ChainClosure
from tawe_engine.kinematics.tawe_chain import ACTUATED_Q, BODY_FRAMES, N_Q, build_tawe_tree
from tawe_engine.kinematics.tree import TreeData, TreeModel, tree_kinematics
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import Body, TaweParams, inertia_matrix
from tawe_engine.signals import QuasiPeriodic

__all__ = ["Excitation", "MultibodyPlant", "PlantConfig", "TawePlant", "TremorComponent", "UserPIDGains"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class UserPIDGains:
    """Scalar gains of the hypothetical user PID (eq. 4.15), per wrist DOF [wfe, rud]."""

    kp: tuple[float, float] = (5.0, 5.0)
    ki: tuple[float, float] = (10.0, 10.0)
    kd: tuple[float, float] = (0.2, 0.2)
    enabled: bool = True

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            v = getattr(self, name)
            if len(v) != 2 or any((not math.isfinite(x)) or x < 0.0 for x in v):
                raise ConfigError("needs two finite non-negative gains [wfe, rud]", field=f"user_pid.{name}")


@dataclass(frozen=True)
class TremorComponent:
    """τ(t) = amplitude·sin(φ(t)) on one wrist DOF, instantaneous frequency
    f(t) = freq_hz + sweep_hz·sin(2πt/sweep_period_s)."""

    dof: int  # 0 = wfe, 1 = rud
    freq_hz: float
    amplitude_nm: float
    sweep_hz: float = 0.0
    sweep_period_s: float = 10.0
    phase_rad: float = 0.0


@dataclass(frozen=True)
class Excitation:
    """Time-dependent inputs, as sums of sinusoids evaluated inside the integrator.

    ref_*: voluntary reference r_user (2, K): r_j = off_j + Σ_k a_jk sin(2πf_jk t) + b_jk cos(2πf_jk t)
    tremor: components (see :class:`TremorComponent`)
    base_*: forearm translational acceleration (3, K), same form, m/s²
    """

    ref_freq_hz: Array = field(default_factory=lambda: np.zeros((2, 1)))
    ref_a: Array = field(default_factory=lambda: np.zeros((2, 1)))
    ref_b: Array = field(default_factory=lambda: np.zeros((2, 1)))
    ref_offset: Array = field(default_factory=lambda: np.zeros(2))
    tremor: tuple[TremorComponent, ...] = ()
    base_freq_hz: Array = field(default_factory=lambda: np.zeros((3, 1)))
    base_a: Array = field(default_factory=lambda: np.zeros((3, 1)))
    base_b: Array = field(default_factory=lambda: np.zeros((3, 1)))

    def arrays(self) -> tuple[NDArray[Any], ...]:
        trem = np.zeros((max(1, len(self.tremor)), 6))
        trem[:, 0] = -1.0
        for i, c in enumerate(self.tremor):
            trem[i] = (c.dof, c.amplitude_nm, c.freq_hz, c.sweep_hz, c.sweep_period_s, c.phase_rad)
        return (
            np.ascontiguousarray(self.ref_freq_hz, dtype=float),
            np.ascontiguousarray(self.ref_a, dtype=float),
            np.ascontiguousarray(self.ref_b, dtype=float),
            np.ascontiguousarray(self.ref_offset, dtype=float),
            trem,
            np.ascontiguousarray(self.base_freq_hz, dtype=float),
            np.ascontiguousarray(self.base_a, dtype=float),
            np.ascontiguousarray(self.base_b, dtype=float),
        )

    def reference(self, t: float) -> tuple[Array, Array, Array]:
        """r_user(t), ṙ_user(t), r̈_user(t), each (2,)."""
        r, rd, rdd = QuasiPeriodic(self.ref_freq_hz, self.ref_a, self.ref_b).derivatives(t)
        return self.ref_offset + r, rd, rdd


@dataclass(frozen=True)
class PlantConfig:
    """rate_hz: RK4 rate; baumgarte_omega: constraint stabilization pole (rad/s)."""

    rate_hz: float = 1000.0
    baumgarte_omega: float = 100.0
    user_pid: UserPIDGains = field(default_factory=UserPIDGains)

    def __post_init__(self) -> None:
        if not (50.0 <= self.rate_hz <= 20000.0):
            raise ConfigError("must be between 50 and 20000 Hz", field="plant_rate_hz")
        if not (0.0 <= self.baumgarte_omega * 2.0 / self.rate_hz <= 0.5):
            raise ConfigError("Baumgarte pole too fast for the integration step", field="baumgarte_omega")


# ----------------------------------------------------------------------------- numba kernels


@nb.njit(cache=True)
def _excitation(t: float, exc: tuple[Any, ...], r: Array, rd: Array, tau: Array, abase: Array) -> None:
    ref_f, ref_a, ref_b, ref_off, trem, base_f, base_a, base_b = exc
    two_pi = 2.0 * np.pi
    for j in range(2):
        s_r = ref_off[j]
        s_rd = 0.0
        for k in range(ref_f.shape[1]):
            wk = two_pi * ref_f[j, k]
            sn = np.sin(wk * t)
            cs = np.cos(wk * t)
            s_r += ref_a[j, k] * sn + ref_b[j, k] * cs
            s_rd += wk * (ref_a[j, k] * cs - ref_b[j, k] * sn)
        r[j] = s_r
        rd[j] = s_rd
        tau[j] = 0.0
    for i in range(trem.shape[0]):
        dof = int(trem[i, 0])
        if dof < 0:
            continue
        amp, f0, fs, ts, ph = trem[i, 1], trem[i, 2], trem[i, 3], trem[i, 4], trem[i, 5]
        phase = two_pi * f0 * t + ph
        if fs != 0.0:
            phase -= fs * ts * np.cos(two_pi * t / ts)
        tau[dof] += amp * np.sin(phase)
    for j in range(3):
        s = 0.0
        for k in range(base_f.shape[1]):
            wk = two_pi * base_f[j, k]
            s += base_a[j, k] * np.sin(wk * t) + base_b[j, k] * np.cos(wk * t)
        abase[j] = s


@nb.njit(cache=True)
def _rhs(
    t: float,
    x: Array,
    xd: Array,
    tree: tuple[Any, ...],
    data: tuple[Any, ...],
    bodies: tuple[Any, ...],
    ctrl: tuple[Any, ...],
    exc: tuple[Any, ...],
    con: tuple[Any, ...],
    ws: tuple[Any, ...],
) -> bool:
    """ẋ = f(t, x). Returns False when the mass or constraint matrix is singular."""
    parent, kind, axis, qi, offset, R0, q0, t0, wparams, wq = tree
    R, quat, p, w, v, Jw, Jv, aw, av, ok = data
    bframe, bmass, binertia, bgacc = bodies
    damping, act_idx, u_act, u_ext, kp, ki, kd, pid_on = ctrl
    iA, iE, omega_b, n_c = con
    M, h, Qg, rhs, psi, J, Jb, gamma, qdd, lam, r, rd, tau, abase, uuser = ws
    nq = M.shape[0]
    q = x[:nq]
    qd = x[nq : 2 * nq]
    tree_kinematics(parent, kind, axis, qi, offset, R0, q0, t0, wparams, wq, q, qd, R, quat, p, w, v, Jw, Jv, aw, av, ok)
    if not ok[0]:
        return False
    _excitation(t, exc, r, rd, tau, abase)
    mass_bias_gravity(R, w, Jw, Jv, aw, av, bframe, bmass, binertia, bgacc, abase, M, h, Qg)
    for a in range(nq):
        rhs[a] = Qg[a] - h[a] - damping[a] * qd[a]
    for j in range(2):
        u = tau[j] + u_ext[j]
        if pid_on:
            e = q[wq[j]] - r[j]
            ed = qd[wq[j]] - rd[j]
            uu = -kp[j] * e - ki[j] * x[2 * nq + j] - kd[j] * ed
            uuser[j] = uu
            u += uu
            xd[2 * nq + j] = e
        else:
            uuser[j] = 0.0
            xd[2 * nq + j] = 0.0
        if wq[j] >= 0:
            rhs[wq[j]] += u
    for j in range(act_idx.shape[0]):
        rhs[act_idx[j]] += u_act[j]
    if n_c > 0:
        attachment_constraint(quat, p, w, Jw, Jv, aw, av, iA, iE, psi, J, Jb)
        for a in range(n_c):
            pd = 0.0
            for b in range(nq):
                pd += J[a, b] * qd[b]
            gamma[a] = -Jb[a] - 2.0 * omega_b * pd - omega_b * omega_b * psi[a]
    good = constrained_accel(M, rhs, J[:n_c], gamma[:n_c], qdd, lam[:n_c])
    for a in range(nq):
        xd[a] = qd[a]
        xd[nq + a] = qdd[a]
    return bool(good)


@nb.njit(cache=True)
def _rk4_run(
    t: float,
    x: Array,
    dt: float,
    n: int,
    tree: tuple[Any, ...],
    data: tuple[Any, ...],
    bodies: tuple[Any, ...],
    ctrl: tuple[Any, ...],
    exc: tuple[Any, ...],
    con: tuple[Any, ...],
    ws: tuple[Any, ...],
    k: Array,
    evaluate_end: bool,
) -> int:
    """Advance x in place by n RK4 steps of dt. Returns the number of steps taken (< n on failure).
    With ``evaluate_end`` the dynamics are evaluated once more at the final state (ẋ in k[0],
    the workspace and the frame data filled), as :meth:`MultibodyPlant.evaluate` would, without a
    second call into compiled code."""
    m = x.shape[0]
    xs = np.empty(m)
    for step in range(n):
        tt = t + step * dt
        if not _rhs(tt, x, k[0], tree, data, bodies, ctrl, exc, con, ws):
            return step
        for a in range(m):
            xs[a] = x[a] + 0.5 * dt * k[0, a]
        if not _rhs(tt + 0.5 * dt, xs, k[1], tree, data, bodies, ctrl, exc, con, ws):
            return step
        for a in range(m):
            xs[a] = x[a] + 0.5 * dt * k[1, a]
        if not _rhs(tt + 0.5 * dt, xs, k[2], tree, data, bodies, ctrl, exc, con, ws):
            return step
        for a in range(m):
            xs[a] = x[a] + dt * k[2, a]
        if not _rhs(tt + dt, xs, k[3], tree, data, bodies, ctrl, exc, con, ws):
            return step
        finite = True
        for a in range(m):
            x[a] += dt / 6.0 * (k[0, a] + 2.0 * k[1, a] + 2.0 * k[2, a] + k[3, a])
            if not np.isfinite(x[a]):
                finite = False
        if not finite:
            return step
    if evaluate_end:
        _rhs(t + n * dt, x, k[0], tree, data, bodies, ctrl, exc, con, ws)
    return n


# ----------------------------------------------------------------------------- Python API


class MultibodyPlant:
    """A tree-structured multibody plant with optional attachment constraint, RK4 at rate_hz.

    Model (constants) and workspace are built once; :meth:`step` allocates nothing.
    """

    def __init__(
        self,
        tree: TreeModel,
        bodies: tuple[Body, ...],
        damping: Array,
        actuated: tuple[int, ...],
        *,
        wrist_q: tuple[int, int] | None,
        attach: tuple[str, str] | None,
        config: PlantConfig,
        excitation: Excitation,
    ) -> None:
        self.tree = tree
        self.config = config
        self.excitation = excitation
        self.dt = 1.0 / config.rate_hz
        nq = tree.n_q
        self.n_q = nq
        self.data = TreeData(tree)
        self.body_names = tuple(b.name for b in bodies)
        self._bodies = (
            np.array([tree.index[b.frame] for b in bodies], dtype=np.int64),
            np.array([b.mass for b in bodies]),
            np.array([inertia_matrix(b.inertia) for b in bodies]),
            np.array([b.gravity_accel for b in bodies]),
        )
        self._damping = np.asarray(damping, dtype=float)
        self._act_idx = np.asarray(actuated, dtype=np.int64)
        self._u_act = np.zeros(len(actuated))
        self._u_ext = np.zeros(2)
        g = config.user_pid
        self._pid = (np.asarray(g.kp, float), np.asarray(g.ki, float), np.asarray(g.kd, float))
        self._pid_on = bool(g.enabled and wrist_q is not None)
        self._ctrl = (self._damping, self._act_idx, self._u_act, self._u_ext, *self._pid, self._pid_on)
        self._exc = excitation.arrays()
        n_c = 6 if attach is not None else 0
        iA = tree.index[attach[0]] if attach else 0
        iE = tree.index[attach[1]] if attach else 0
        self._con = (iA, iE, float(config.baumgarte_omega), n_c)
        self.n_c = n_c
        self._ws = (
            np.zeros((nq, nq)),
            np.zeros(nq),
            np.zeros(nq),
            np.zeros(nq),
            np.zeros(6),
            np.zeros((6, nq)),
            np.zeros(6),
            np.zeros(6),
            np.zeros(nq),
            np.zeros(6),
            np.zeros(2),
            np.zeros(2),
            np.zeros(2),
            np.zeros(3),
            np.zeros(2),
        )
        self._k = np.zeros((4, 2 * nq + 2))
        self.x = np.zeros(2 * nq + 2)
        self.t = 0.0
        self.steps = 0
        self._evaluated_at = -1  # steps count at which the workspace holds an evaluation at x
        self._evaluated_x = np.zeros_like(self.x)  # ... of this state (a caller may write x)

    # state views
    @property
    def q(self) -> Array:
        return self.x[: self.n_q]

    @property
    def qd(self) -> Array:
        return self.x[self.n_q : 2 * self.n_q]

    def set_inputs(self, u_act: Array | None = None, u_wrist: Array | None = None) -> None:
        """Hold servo torques (actuated joints) and an external wrist torque until changed."""
        if u_act is not None:
            self._u_act[:] = u_act
        if u_wrist is not None:
            self._u_ext[:] = u_wrist
        self._evaluated_at = -1  # the inputs changed: an evaluation must be redone

    def step(self, n: int = 1, *, evaluate_end: bool = False) -> None:
        """Advance n RK4 steps. Raises :class:`SimulationError` if the state becomes invalid.
        ``evaluate_end``: also evaluate the dynamics at the final state, in the same compiled call
        (the next :meth:`evaluate` with unchanged inputs then costs nothing)."""
        done = _rk4_run(
            self.t,
            self.x,
            self.dt,
            n,
            self.tree.arrays(),
            self.data.arrays(),
            self._bodies,
            self._ctrl,
            self._exc,
            self._con,
            self._ws,
            self._k,
            evaluate_end,
        )
        self.steps += done
        self.t = self.steps * self.dt
        if done < n:
            self._evaluated_at = -1
            raise SimulationError(f"plant integration failed at t = {self.t:.4f} s (singular or non-finite state)")
        self._evaluated_at = self.steps if evaluate_end else -1
        if evaluate_end:
            self._evaluated_x[:] = self.x

    def evaluate(self) -> Array:
        """Evaluate the dynamics at the current state (fills workspace); returns ẋ. Free when
        the last :meth:`step` ended with ``evaluate_end`` and the inputs have not changed since."""
        if self._evaluated_at == self.steps and np.array_equal(self.x, self._evaluated_x):
            return np.array(self._k[0], dtype=np.float64)
        xd = np.zeros_like(self.x)
        _rhs(self.t, self.x, xd, self.tree.arrays(), self.data.arrays(), self._bodies, self._ctrl, self._exc, self._con, self._ws)
        self._evaluated_at = self.steps
        self._evaluated_x[:] = self.x
        self._k[0] = xd
        return xd

    @property
    def mass_matrix(self) -> Array:
        """M(q) at the last evaluation, (n, n)."""
        return self._ws[0]

    @property
    def user_torque(self) -> Array:
        """User PID torque (2,) at the last evaluation."""
        return self._ws[14]

    @property
    def tremor_torque(self) -> Array:
        return self._ws[12]

    @property
    def user_reference(self) -> Array:
        """The user's intended wrist trajectory r_user (2,) at the last evaluation."""
        return self._ws[10]

    @property
    def constraint_residual(self) -> Array:
        """ψ (6,) at the last evaluation (zeros without a constraint)."""
        return self._ws[4]

    def energy(self) -> tuple[float, float]:
        """(kinetic, potential) energy at the current state (J); potential from gravity only."""
        self.evaluate()
        M = self._ws[0]
        qd = self.qd
        T = 0.5 * float(qd @ M @ qd)
        frames, masses, _, gacc = self._bodies
        V = float(np.sum(masses * gacc * self.data.p[frames, 2]))
        return T, V


class TawePlant(MultibodyPlant):
    """Forearm (fixed) + hand + TAWE, closed by the end attachment; q = [ρ, q_exo] (8,)."""

    def __init__(
        self,
        params: TaweParams | None = None,
        wrist: WristModel | None = None,
        *,
        config: PlantConfig | None = None,
        excitation: Excitation | None = None,
    ) -> None:
        self.params = params or TaweParams()
        self.wrist = wrist or WristModel("frtw")
        tree = build_tawe_tree(self.params, self.wrist)
        damping = np.array([self.params.b_wrist] * 2 + [self.params.b_exo] * 6)
        for b in self.params.bodies:
            if b.frame not in tree.index or b.frame not in BODY_FRAMES:
                raise ConfigError(f"unknown body frame {b.frame!r}", field=f"bodies.{b.name}")
        super().__init__(
            tree,
            self.params.bodies,
            damping,
            ACTUATED_Q,
            wrist_q=(0, 1),
            attach=("arm_imu2", "exo_imu2"),
            config=config or PlantConfig(),
            excitation=excitation or Excitation(),
        )
        self.closure = ChainClosure(tree)

    def reset(self, rho: ArrayLike = (0.0, 0.0), rho_dot: ArrayLike = (0.0, 0.0), *, t: float = 0.0) -> None:
        """Place the system at wrist state (ρ, ρ̇) with the chain closed exactly."""
        res = self.closure.solve(np.asarray(rho, float), np.asarray(rho_dot, float))
        self.x[:] = 0.0
        self.x[:N_Q] = res.q
        self.x[N_Q : 2 * N_Q] = res.qd
        self.steps = round(t / self.dt)
        self.t = self.steps * self.dt
        self._evaluated_at = -1
