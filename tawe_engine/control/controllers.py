"""Exoskeleton tracking controllers of ch. 4 for any n_q: PD, SMC and IO-RAC feedback with the
MRAC feed-forward (eq. 4.19-4.26, 4.34-4.36), BMFLC active tremor compensation (eq. 4.40-4.41)
and the input mapping to the actuators (eq. 4.8).

The model supplies, at each control instant, the *known* part of the dynamics and the
uncertainty structure of eq. 4.13 through :class:`ControlModel`::

    M_y0 ζ̇ + C_y0 ζ + g_y0   (n,)          known feed-forward
    J_p(ζ, ζ̇)              (n_p, n)        so that J_pᵀ p = the uncertain part (eq. 4.24)
    J_u,exo,y               (n_u, n)        u_exo,y = J_u,exo,yᵀ u_exo (eq. 4.7b)
    J_w,y                   (n_w, n)        disturbance map, used by IO-RAC's K_R (eq. 4.35)

With ε = y − r, χ = ε̇ + K_ε ε, ζ = ṙ − K_ε ε, ζ̇ = r̈ − K_ε ε̇ (eq. 4.19):

    u_exo,y = M_y0 ζ̇ + C_y0 ζ + g_y0 + J_pᵀ p̂ + u_fb                         (eq. 4.24, 4.36a)
    u_fb = −K_χ χ (PD), −K_SMC f_SMC(χ) − K_χ χ (SMC, eq. 4.20-4.23),
           −c_R1 (J_w,yᵀ J_w,y + K_χ) χ (IO-RAC, eq. 4.34-4.35)
    dp̂/dt = −Γ⁻¹ J_p χ                                                       (eq. 4.25, 4.36b)

The parameter update is integrated with the control period (explicit Euler on the held
χ and J_p: p̂ ← p̂ − dt Γ⁻¹ J_p χ), evaluated once per control cycle like the feedback.
Two standard robustness modifications, off by default, guard the update against measurement
noise (which makes J_p and χ correlated, so the plain gradient law drifts — found in the
engine's closed loop, docs/control.md): projection of p̂ onto a box of physically plausible
values (``p_lower``/``p_upper``, ``bmflc_amplitude_max``) and σ-leakage towards p̂₀.
The actuator command is the minimum-norm solution of J_u,exo,yᵀ u_exo = u_exo,y, i.e.
u_exo = (J_u,exo,yᵀ)⁺ u_exo,y. (Eq. 4.8 as printed, (J Jᵀ)⁻¹ J, needs J Jᵀ invertible, which an
over-actuated n_u > n_q system does not have; the two agree when n_u = n_q.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numba as nb
import numpy as np
from numpy.typing import NDArray

from tawe_engine.control.feedback_shaping import FeedbackShaping, FeedbackShapingConfig
from tawe_engine.errors import ConfigError
from tawe_engine.linalg import solve_square
from tawe_engine.schema import check_fields, param

__all__ = [
    "BMFLCTremorRegressor", "ControlModel", "ControllerConfig", "ModelTerms", "TrackingController", "f_smc", "shaping_config",
]  # fmt: skip

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ModelTerms:
    """What the model returns for given (t, ζ, ζ̇); shapes in the module docstring."""

    known: Array
    J_p: Array
    J_u: Array
    J_w: Array


class ControlModel(Protocol):
    """Supplies the known dynamics and the uncertainty structure (eq. 4.13) at the current state."""

    n_q: int
    n_p: int

    def terms(self, t: float, zeta: Array, zeta_dot: Array) -> ModelTerms: ...


def f_smc(z: Array, c: float) -> Array:
    """2(sigmoid(c z) − 0.5) = (1 − e^{−cz})/(1 + e^{−cz}) (eq. 4.23), elementwise."""
    return np.asarray(np.tanh(0.5 * c * np.asarray(z)), dtype=np.float64)


class BMFLCTremorRegressor:
    """J_g,y of eq. 4.40-4.41: per DOF, [sin(ω_k t), cos(ω_k t)] over N frequencies, block
    diagonal, so p_g (2 n_q N,) holds the tremor amplitudes of every DOF. The regressor is the
    BMFLC of eq. 4.2 as a function of time (the published code drops t; sheet §G.3)."""

    def __init__(self, freqs_hz: Array, n_q: int) -> None:
        self.freqs_hz = np.asarray(freqs_hz, dtype=float)
        if self.freqs_hz.ndim != 1 or self.freqs_hz.size == 0 or np.any(self.freqs_hz <= 0):
            raise ConfigError("need a non-empty list of positive frequencies", field="bmflc.freqs_hz")
        self.n_q = n_q
        self.N = self.freqs_hz.size
        self.n_p = 2 * n_q * self.N
        self._w = 2.0 * np.pi * self.freqs_hz
        self._J = np.zeros((self.n_p, n_q))

    def jacobian(self, t: float, phase: Array | None = None) -> Array:
        """(2 n_q N, n_q); a view reused between calls. ``phase`` (n_q, N) shifts each
        component's argument (the phase-compensated regressor of the update, see
        :class:`TrackingController`)."""
        J = self._J
        for i in range(self.n_q):
            arg = self._w * t if phase is None else self._w * t + phase[i]
            base = 2 * self.N * i
            J[base : base + self.N, i] = np.sin(arg)
            J[base + self.N : base + 2 * self.N, i] = np.cos(arg)
        return J


@dataclass(frozen=True)
class ControllerConfig:
    """kind: "pd" | "smc" | "iorac" | "transparent". Gains per eq. 4.19-4.36; ``gamma_inv`` is
    the diagonal of Γ⁻¹ for the model parameters and ``gamma_inv_bmflc`` for the BMFLC amplitudes.
    "transparent" (the sham condition of a protocol, not in the text) uses none of them: the
    exoskeleton's own known dynamics at the measured state, no feedback, no adaptation, no tremor
    term (:meth:`TrackingController.step`)."""

    kind: Literal["pd", "smc", "iorac", "transparent"] = "iorac"
    dt: float = 1.0 / 250.0  # the cycle period, set from the cycle rate (not a parameter)
    k_eps: tuple[float, ...] = param(
        (4.0, 4.0), unit="1/s", shape=(-1,), lo=0.0, lo_open=True, hi=1000.0, live=True,
        doc="K_ε, per DOF: the tracking error's convergence rate in χ = ε̇ + K_ε ε", eq="eq. 4.19",
    )  # fmt: skip
    k_chi: tuple[float, ...] = param(
        (0.25, 0.25), unit="N·m·s/rad", shape=(-1,), lo=0.0, lo_open=True, hi=100.0, live=True,
        doc="K_χ, per DOF: the feedback gain on χ", eq="eq. 4.20, 4.35",
    )  # fmt: skip
    k_smc: tuple[float, ...] = param(
        (0.5, 0.5), unit="N·m", shape=(-1,), lo=0.0, lo_open=True, hi=100.0, live=True,
        doc="K_SMC, per DOF: the sliding-mode term's gain (smc only)", eq="eq. 4.21-4.23",
    )  # fmt: skip
    c_smc: float = param(
        50.0, unit="s/rad", lo=0.0, lo_open=True, hi=1e4, live=True, doc="slope of the SMC's sigmoid f_SMC", eq="eq. 4.23"
    )
    c_r1: float = param(
        2.0, unit="1", lo=2.0, hi=1000.0, live=True,
        doc="c_R1 of the inverse-optimal feedback (≥ 2: IO-RAC's stability proof needs it)", eq="eq. 4.32-4.35",
    )  # fmt: skip
    gamma_inv: tuple[float, ...] = param(
        (), unit="SI", shape=(-1,), lo=0.0, hi=1e6, live=True,
        doc="diagonal of Γ⁻¹ for the model parameters (empty: all ones)", eq="eq. 4.25, 4.36b",
    )  # fmt: skip
    gamma_inv_bmflc: float = param(
        10.0, unit="SI", lo=0.0, hi=1e6, live=True, doc="Γ⁻¹ for the BMFLC tremor amplitudes", eq="eq. 4.40-4.41"
    )
    bmflc_freqs_hz: tuple[float, ...] = param(
        (), unit="Hz", shape=(-1,), lo=0.0, lo_open=True, hi=50.0,
        doc="frequencies of the BMFLC tremor term (empty: no active tremor compensation)", eq="eq. 4.40-4.41",
    )  # fmt: skip
    bmflc_phase_inertia: tuple[float, ...] = param(
        (), unit="kg·m²", shape=(-1,), lo=0.0, lo_open=True, hi=1.0,
        doc="per-DOF nominal M_y diagonal for the BMFLC phase compensation (empty: none)",
    )  # fmt: skip
    p_hat0: tuple[float, ...] = param(
        (), unit="SI", shape=(-1,), lo=-1e3, hi=1e3, doc="initial model parameters p̂₀ (empty: zeros)", eq="eq. 4.24"
    )
    adapt: bool = param(True, unit="", live=True, doc="integrate the parameter update (false: p̂ frozen)", eq="eq. 4.25")
    # robustness of the update under measurement noise (not in the text; docs/control.md):
    p_lower: tuple[float, ...] = param(
        (), unit="SI", shape=(-1,), lo=-1e3, hi=1e3, doc="box projection of the model parameters: lower bounds (empty: none)"
    )
    p_upper: tuple[float, ...] = param(
        (), unit="SI", shape=(-1,), lo=-1e3, hi=1e3, doc="box projection of the model parameters: upper bounds (empty: none)"
    )
    bmflc_amplitude_max: float | None = param(
        None, unit="N·m", lo=0.0, lo_open=True, hi=100.0, nullable=True,
        doc="box on each BMFLC amplitude (null: none)",
    )  # fmt: skip
    leakage: float = param(0.0, unit="1/s", lo=0.0, hi=1e3, doc="σ-modification: dp̂/dt −= σ (p̂ − p̂₀)")
    # the feedback's tremor-band shaping, χ_fb = g·PK(z) χ (not in the text; feedback_shaping.py, docs/control.md)
    fb_gain: float = param(
        1.0, unit="1", lo=0.0, lo_open=True, hi=10.0,
        doc="g: the feedback's gain away from the tremor band, relative to the text's (1 with 0 dB: unshaped)",
    )  # fmt: skip
    fb_peak_hz: float = param(
        5.0, unit="Hz", lo=0.0, lo_open=True, hi=50.0, doc="f₀: the centre of the feedback's tremor-band peak"
    )
    fb_peak_q: float = param(1.0, unit="1", lo=0.1, hi=20.0, doc="Q of the feedback's tremor-band peak")
    fb_peak_gain_db: float = param(0.0, unit="dB", lo=-40.0, hi=40.0, doc="G: the feedback's extra gain at f₀ (0: no peak)")
    n_q: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        if self.kind not in ("pd", "smc", "iorac", "transparent"):
            raise ConfigError("must be 'pd', 'smc', 'iorac' or 'transparent'", field="controller.kind")
        check_fields(self, "controller")
        n = len(self.k_eps)
        object.__setattr__(self, "n_q", n)
        if n == 0 or len(self.k_chi) != n or len(self.k_smc) != n:
            raise ConfigError("k_eps, k_chi and k_smc need one value per DOF", field="controller.gains")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ConfigError("must be positive", field="controller.dt")
        if len(self.p_lower) != len(self.p_upper) or any(lo > hi for lo, hi in zip(self.p_lower, self.p_upper)):
            raise ConfigError("p_lower and p_upper need equal lengths and lower ≤ upper", field="controller.p_lower")
        if len(self.bmflc_phase_inertia) not in (0, n):
            raise ConfigError("needs one value per DOF (or none)", field="controller.bmflc_phase_inertia")


# what a live gain change may not touch: p̂'s meaning (kind, DOFs, the BMFLC's band and phase)
STRUCTURE = ("kind", "n_q", "bmflc_freqs_hz", "bmflc_phase_inertia")
SHAPING = ("fb_gain", "fb_peak_hz", "fb_peak_q", "fb_peak_gain_db")  # FeedbackShapingConfig's, in its order


def shaping_config(config: ControllerConfig) -> FeedbackShapingConfig:
    """The feedback shaping a controller configuration asks for (feedback_shaping.py)."""
    return FeedbackShapingConfig(1.0 / config.dt, *(getattr(config, k) for k in SHAPING))


class TrackingController:
    """PD / SMC / IO-RAC with MRAC feed-forward and optional BMFLC tremor compensation.

    ``step(t, y, y_dot, r, r_dot, r_ddot, model)`` -> u_exo (n_u,); ``p_hat`` is the adaptive
    state (model parameters followed by the BMFLC amplitudes when active).
    """

    def __init__(self, config: ControllerConfig, n_p: int, *, fast: bool = True) -> None:
        self.config = config
        self.fast = fast
        n = config.n_q
        self.K_eps = np.diag(config.k_eps)
        self.K_chi = np.diag(config.k_chi)
        self.K_smc = np.asarray(config.k_smc)
        self.tremor = BMFLCTremorRegressor(np.asarray(config.bmflc_freqs_hz), n) if config.bmflc_freqs_hz else None
        n_g = self.tremor.n_p if self.tremor else 0
        self.n_p_model = n_p
        gi = np.asarray(config.gamma_inv, dtype=float) if config.gamma_inv else np.ones(n_p)
        if gi.size != n_p:
            raise ConfigError(f"gamma_inv needs {n_p} entries", field="controller.gamma_inv")
        self.gamma_inv = np.concatenate([gi, np.full(n_g, config.gamma_inv_bmflc)])
        p0 = np.asarray(config.p_hat0, dtype=float) if config.p_hat0 else np.zeros(n_p)
        if p0.size != n_p:
            raise ConfigError(f"p_hat0 needs {n_p} entries", field="controller.p_hat0")
        self.p_hat = np.concatenate([p0, np.zeros(n_g)])
        self.p_hat0 = self.p_hat.copy()
        self._set_bounds(config)
        self.last: dict[str, Array] = {}
        self._phase: Array | None = self._update_phase(config)
        self.shaping = self._make_shaping(config)

    @property
    def bmflc_phase(self) -> Array | None:
        """(n_q, N): the phase compensation φ of the BMFLC update's regressor (None: none)."""
        return None if self._phase is None else self._phase.copy()

    @staticmethod
    def _make_shaping(config: ControllerConfig) -> FeedbackShaping | None:
        """The feedback shaping's filter (None when unshaped); a new one starts at rest on the next χ."""
        shaping = shaping_config(config)
        return None if shaping.identity else FeedbackShaping(shaping, config.n_q)

    def _set_bounds(self, config: ControllerConfig) -> None:
        n_p, n_all = self.n_p_model, self.p_hat.size
        lo, hi = np.full(n_all, -np.inf), np.full(n_all, np.inf)
        if config.p_lower:
            if len(config.p_lower) != n_p:
                raise ConfigError(f"p_lower/p_upper need {n_p} entries", field="controller.p_lower")
            lo[:n_p], hi[:n_p] = config.p_lower, config.p_upper
        amax = math.inf if config.bmflc_amplitude_max is None else config.bmflc_amplitude_max
        lo[n_p:], hi[n_p:] = -amax, amax
        self._lo, self._hi = lo, hi
        self._bounded = bool(np.any(np.isfinite(lo)) or np.any(np.isfinite(hi)))
        np.clip(self.p_hat, lo, hi, out=self.p_hat)

    def _update_phase(self, config: ControllerConfig) -> Array | None:
        if self.tremor is None or not config.bmflc_phase_inertia:
            return None
        m = np.asarray(config.bmflc_phase_inertia, dtype=float)
        if m.size != config.n_q or np.any(m <= 0):
            raise ConfigError("needs one positive inertia per DOF", field="controller.bmflc_phase_inertia")
        if config.kind == "iorac":
            k_fb = config.c_r1 * (1.0 + np.asarray(config.k_chi))  # ≈ c_R1 (J_wᵀJ_w + K_χ), J_w ~ I
        else:
            k_fb = np.asarray(config.k_chi)
        w = 2.0 * np.pi * self.tremor.freqs_hz
        # phase of the force → χ response of m χ̇ = f − k χ, plus the ZOH and one-cycle update delay
        return np.asarray(-np.arctan2(np.outer(m, w), k_fb[:, None]) - 1.5 * config.dt * w[None, :])

    def set_config(self, config: ControllerConfig) -> None:
        """Swap gains at a cycle boundary; the structure (kind, DOFs, BMFLC band, phase
        compensation) must stay, so p̂ keeps its meaning."""
        old = self.config
        for name in STRUCTURE:
            if getattr(config, name) != getattr(old, name):
                raise ConfigError("cannot change while the controller exists (it changes p̂)", field=f"controller.{name}")
        if len(config.gamma_inv or ()) not in (0, self.n_p_model):
            raise ConfigError(f"gamma_inv needs {self.n_p_model} entries", field="controller.gamma_inv")
        self.config = config
        self.K_eps = np.diag(config.k_eps)
        self.K_chi = np.diag(config.k_chi)
        self.K_smc = np.asarray(config.k_smc)
        gi = np.asarray(config.gamma_inv, dtype=float) if config.gamma_inv else np.ones(self.n_p_model)
        self.gamma_inv[: self.n_p_model] = gi
        self.gamma_inv[self.n_p_model :] = config.gamma_inv_bmflc
        self._phase = self._update_phase(config)
        self._set_bounds(config)
        if any(getattr(config, k) != getattr(old, k) for k in SHAPING):
            self.shaping = self._make_shaping(config)

    def step(self, t: float, y: Array, y_dot: Array, r: Array, r_dot: Array, r_ddot: Array, model: ControlModel) -> Array:
        if self.config.kind == "transparent":
            return self._step_transparent(t, y_dot, model)
        if self.fast:
            return self._step_fast(t, y, y_dot, r, r_dot, r_ddot, model)
        return self._step_reference(t, y, y_dot, r, r_dot, r_ddot, model)

    def _step_transparent(self, t: float, y_dot: Array, model: ControlModel) -> Array:
        """The sham condition: u_y = M_ct·0 + C_ct ẏ + g_ct, the known bodies' (the exoskeleton's
        links, its damping) own dynamics at the measured velocity (eq. 2.43 with ζ = ẏ, ζ̇ = 0),
        mapped to the servos as in eq. 4.8. No reference, no feedback (χ unused), no p̂ update,
        no tremor term: the device carries its own weight and friction and nothing else. One
        plain form (it has no fast one); (n_q,) in, (n_u,) out."""
        if not hasattr(self, "_zero_acc"):
            self._zero_acc = np.zeros(self.config.n_q)
        mt = model.terms(t, np.asarray(y_dot), self._zero_acc)
        u_y = mt.known
        Jt = mt.J_u.T
        u_exo = np.linalg.solve(Jt, u_y) if Jt.shape[0] == Jt.shape[1] else np.linalg.pinv(Jt) @ u_y
        zero = np.zeros_like(u_y)
        self.last = {"chi": zero, "u_ff": u_y, "u_fb": zero, "u_y": u_y}
        return np.asarray(u_exo, dtype=np.float64)

    def _ensure_buffers(self) -> None:
        if hasattr(self, "_buf"):
            return
        n = self.config.n_q
        self._buf = {k: np.zeros(n) for k in ("eps", "eps_dot", "chi", "zeta", "zeta_dot", "u_ff", "u_fb", "u_y")}
        self._w = 2.0 * np.pi * self.tremor.freqs_hz if self.tremor is not None else np.zeros(0)
        self._kind_code = {"pd": 0, "smc": 1, "iorac": 2}[self.config.kind]

    def _step_fast(self, t: float, y: Array, y_dot: Array, r: Array, r_dot: Array, r_ddot: Array, model: ControlModel) -> Array:
        """The same law as :meth:`_step_reference` with the arithmetic in numba kernels."""
        self._ensure_buffers()
        c, b = self.config, self._buf
        _errors_kernel(
            np.asarray(y, np.float64), np.asarray(y_dot, np.float64), np.asarray(r, np.float64),
            np.asarray(r_dot, np.float64), np.asarray(r_ddot, np.float64), self.K_eps,
            b["eps"], b["eps_dot"], b["chi"], b["zeta"], b["zeta_dot"],
        )  # fmt: skip
        mt = model.terms(t, b["zeta"], b["zeta_dot"])
        if mt.J_u.shape[0] != mt.J_u.shape[1]:
            return self._step_reference(t, y, y_dot, r, r_dot, r_ddot, model)
        u_exo = np.zeros(mt.J_u.shape[0])
        phase = self._phase if self._phase is not None else np.zeros((0, 0))
        chi_fb = b["chi"] if self.shaping is None else self.shaping.step(b["chi"])
        ok = _law_kernel(
            self._kind_code, t, b["chi"], chi_fb, mt.known, mt.J_p, mt.J_u, mt.J_w, self.K_chi, self.K_smc, c.c_smc, c.c_r1,
            self._w, phase, self.p_hat, self.gamma_inv, c.dt, c.adapt, c.leakage, self.p_hat0, self._lo, self._hi,
            self._bounded, b["u_ff"], b["u_fb"], b["u_y"], u_exo,
        )  # fmt: skip
        if not ok:
            u_exo[:] = np.nan  # singular input map: the supervisor trips on it
        self.last = {"chi": b["chi"], "u_ff": b["u_ff"], "u_fb": b["u_fb"], "u_y": b["u_y"]}
        return u_exo

    def _step_reference(
        self, t: float, y: Array, y_dot: Array, r: Array, r_dot: Array, r_ddot: Array, model: ControlModel
    ) -> Array:
        """Plain numpy form of the control law (the reference the fast form is tested against)."""
        c = self.config
        eps = np.asarray(y) - np.asarray(r)  # eq. 4.9
        eps_dot = np.asarray(y_dot) - np.asarray(r_dot)
        chi = eps_dot + self.K_eps @ eps  # eq. 4.19
        zeta = np.asarray(r_dot) - self.K_eps @ eps
        zeta_dot = np.asarray(r_ddot) - self.K_eps @ eps_dot
        mt = model.terms(t, zeta, zeta_dot)
        J_p = mt.J_p if self.tremor is None else np.vstack([mt.J_p, self.tremor.jacobian(t)])
        u_ff = mt.known + J_p.T @ self.p_hat  # eq. 4.24
        J_upd = J_p
        if self.tremor is not None and self._phase is not None:
            J_upd = np.vstack([mt.J_p, self.tremor.jacobian(t, self._phase)])
        chi_fb = chi if self.shaping is None else self.shaping.step_reference(chi).copy()  # feedback_shaping.py
        if c.kind == "pd":
            u_fb = -self.K_chi @ chi_fb  # eq. 4.20
        elif c.kind == "smc":
            u_fb = -self.K_smc * f_smc(chi_fb, c.c_smc) - self.K_chi @ chi_fb  # eq. 4.20, 4.23
        else:
            K_R_inv = mt.J_w.T @ mt.J_w + self.K_chi  # eq. 4.35
            u_fb = -c.c_r1 * K_R_inv @ chi_fb  # eq. 4.34
        u_y = u_ff + u_fb  # eq. 4.36a
        if c.adapt:
            self.p_hat -= c.dt * self.gamma_inv * (J_upd @ chi)  # eq. 4.25 / 4.36b, explicit Euler
            if c.leakage > 0.0:
                self.p_hat -= (c.dt * c.leakage) * (self.p_hat - self.p_hat0)
            if self._bounded:
                np.clip(self.p_hat, self._lo, self._hi, out=self.p_hat)  # projection onto the box
        Jt = mt.J_u.T
        if Jt.shape[0] == Jt.shape[1]:  # square: the minimum-norm solution is the solution
            u_exo = np.linalg.solve(Jt, u_y)
        else:
            u_exo = np.linalg.pinv(Jt) @ u_y  # eq. 4.8 (minimum-norm)
        self.last = {"chi": chi, "u_ff": u_ff, "u_fb": u_fb, "u_y": u_y}
        return np.asarray(u_exo, dtype=np.float64)


@nb.njit(cache=True)
def _errors_kernel(
    y: Array, y_dot: Array, r: Array, r_dot: Array, r_ddot: Array, K_eps: Array,
    eps: Array, eps_dot: Array, chi: Array, zeta: Array, zeta_dot: Array,
) -> None:  # fmt: skip
    """ε, ε̇, χ, ζ, ζ̇ of eq. 4.9 and 4.19."""
    n = y.shape[0]
    for i in range(n):
        eps[i] = y[i] - r[i]
        eps_dot[i] = y_dot[i] - r_dot[i]
    for i in range(n):
        ke = 0.0
        ked = 0.0
        for j in range(n):
            ke += K_eps[i, j] * eps[j]
            ked += K_eps[i, j] * eps_dot[j]
        chi[i] = eps_dot[i] + ke
        zeta[i] = r_dot[i] - ke
        zeta_dot[i] = r_ddot[i] - ked


@nb.njit(cache=True)
def _law_kernel(
    kind: int, t: float, chi: Array, chi_fb: Array, known: Array, J_p: Array, J_u: Array, J_w: Array, K_chi: Array, K_smc: Array,
    c_smc: float, c_r1: float, w: Array, phase: Array, p_hat: Array, gamma: Array, dt: float, adapt: bool,
    leakage: float, p_hat0: Array, lo: Array, hi: Array, bounded: bool,
    u_ff: Array, u_fb: Array, u_y: Array, u_exo: Array,
) -> bool:  # fmt: skip
    """u_ff (eq. 4.24, with the BMFLC term of eq. 4.40-4.41), u_fb (eq. 4.20-4.23, 4.34-4.35, on the
    shaped χ_fb; χ_fb is χ when unshaped),
    the parameter update (eq. 4.25, 4.36b; explicit Euler, leakage, box projection) and
    u_exo = J_uᵀ⁻¹ u_y (eq. 4.8, square J_u). False if J_u is singular."""
    n = chi.shape[0]
    n_p = J_p.shape[0]
    N = w.shape[0]
    has_phase = phase.shape[0] > 0
    for i in range(n):
        s = known[i]
        for k in range(n_p):
            s += J_p[k, i] * p_hat[k]
        base = n_p + 2 * N * i
        for k in range(N):
            a = w[k] * t
            s += np.sin(a) * p_hat[base + k] + np.cos(a) * p_hat[base + N + k]
        u_ff[i] = s
    for i in range(n):
        kc = 0.0
        for j in range(n):
            kc += K_chi[i, j] * chi_fb[j]
        if kind == 0:
            u_fb[i] = -kc
        elif kind == 1:
            u_fb[i] = -K_smc[i] * np.tanh(0.5 * c_smc * chi_fb[i]) - kc
        else:
            s = kc
            for j in range(n):
                g = 0.0
                for m in range(J_w.shape[0]):
                    g += J_w[m, i] * J_w[m, j]
                s += g * chi_fb[j]
            u_fb[i] = -c_r1 * s
        u_y[i] = u_ff[i] + u_fb[i]
    if adapt:
        for k in range(n_p):
            s = 0.0
            for i in range(n):
                s += J_p[k, i] * chi[i]
            p_hat[k] -= dt * gamma[k] * s
        for i in range(n):
            base = n_p + 2 * N * i
            for k in range(N):
                a = w[k] * t + (phase[i, k] if has_phase else 0.0)
                p_hat[base + k] -= dt * gamma[base + k] * np.sin(a) * chi[i]
                p_hat[base + N + k] -= dt * gamma[base + N + k] * np.cos(a) * chi[i]
        if leakage > 0.0:
            for k in range(p_hat.shape[0]):
                p_hat[k] -= dt * leakage * (p_hat[k] - p_hat0[k])
        if bounded:
            for k in range(p_hat.shape[0]):
                p_hat[k] = min(max(p_hat[k], lo[k]), hi[k])
    A = np.empty((n, n))
    B = np.empty((n, 1))
    for i in range(n):
        B[i, 0] = u_y[i]
        for j in range(n):
            A[i, j] = J_u[j, i]
    LU = np.empty((n, n))
    X = np.empty((n, 1))
    if not solve_square(A, B, LU, X):
        return False
    for i in range(n):
        u_exo[i] = X[i, 0]
    return True
