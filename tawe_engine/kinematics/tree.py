"""Recursive kinematics of a tree of frames (eq. B.2a-B.2h), as a numba kernel.

A :class:`TreeModel` holds constants (the "model"); a :class:`TreeData` holds the preallocated
per-frame results (the "data"), reused every call. Frames are stored parents-first. Each frame
has a fixed offset ``t0`` (parent axes) and a fixed rotation ``R0`` followed by its joint:

* ``FIXED``:    R_local = R0
* ``REVOLUTE``: R_local = R0 · Ω_axis(q[qi] + offset)
* ``WRIST``:    R_local = R0 · Ω_wrist(ρ), translation t0 + R0 · d_wrist(ρ), with
                ρ = q[wrist_qi] and the wrist model of :mod:`tawe_engine.kinematics.wrist`

For every frame the kernel returns, in world axes: rotation R (3,3), quaternion (4,), position
p (3,), angular and linear velocity w, v (3,), Jacobians Jw, Jv (3, n_q) with w = Jw q̇ and
v = Jv q̇, and the velocity-product accelerations aw = J̇w q̇, av = J̇v q̇ (the accelerations
at q̈ = 0), which the dynamics needs for its bias forces and the constraints for J̇ q̇.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import NDArray

from tawe_engine import geometry as geo
from tawe_engine.errors import ConfigError
from tawe_engine.kinematics.wrist import WristModel, wrist_local

__all__ = ["FIXED", "REVOLUTE", "WRIST", "FrameSpec", "TreeData", "TreeModel", "tree_kinematics"]

Array = NDArray[np.float64]
FIXED, REVOLUTE, WRIST = 0, 1, 2
_AXIS = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class FrameSpec:
    """One frame of a tree: ``rotation`` is a z-y-x Euler triple [rx, ry, rz] (rad)."""

    name: str
    parent: str | None
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    joint: str = "fixed"  # "fixed" | "x" | "y" | "z" | "wrist"
    coordinate: int = -1
    offset: float = 0.0


class TreeModel:
    """Constant arrays describing a frame tree with n_q generalized coordinates."""

    def __init__(self, frames: list[FrameSpec], n_q: int, wrist: WristModel | None = None, wrist_q: tuple[int, int] = (0, 1)):
        names = [f.name for f in frames]
        if len(set(names)) != len(names):
            raise ConfigError("frame names must be unique", field="frames")
        index = {n: i for i, n in enumerate(names)}
        nf = len(frames)
        self.names: tuple[str, ...] = tuple(names)
        self.index = index
        self.n_q = n_q
        self.n_frames = nf
        self.parent = np.full(nf, -1, dtype=np.int64)
        self.kind = np.zeros(nf, dtype=np.int64)
        self.axis = np.zeros(nf, dtype=np.int64)
        self.qi = np.full(nf, -1, dtype=np.int64)
        self.offset = np.zeros(nf)
        self.R0 = np.zeros((nf, 3, 3))
        self.q0 = np.zeros((nf, 4))
        self.t0 = np.zeros((nf, 3))
        for i, f in enumerate(frames):
            if f.parent is not None:
                if f.parent not in index or index[f.parent] >= i:
                    raise ConfigError(f"parent {f.parent!r} must be listed before {f.name!r}", field="frames")
                self.parent[i] = index[f.parent]
            self.R0[i] = geo.euler_zyx_to_matrix(f.rotation)
            self.q0[i] = geo.euler_zyx_to_quat(f.rotation)
            self.t0[i] = f.translation
            if f.joint == "fixed":
                self.kind[i] = FIXED
            elif f.joint in _AXIS:
                if not 0 <= f.coordinate < n_q:
                    raise ConfigError(f"joint coordinate out of range for frame {f.name!r}", field="frames")
                self.kind[i] = REVOLUTE
                self.axis[i] = _AXIS[f.joint]
                self.qi[i] = f.coordinate
                self.offset[i] = f.offset
            elif f.joint == "wrist":
                if wrist is None:
                    raise ConfigError("a wrist frame needs a wrist model", field="frames")
                self.kind[i] = WRIST
            else:
                raise ConfigError(f"unknown joint {f.joint!r} in frame {f.name!r}", field="frames")
        self.wrist = wrist if wrist is not None else WristModel("frtw")
        self.wrist_params = self.wrist.packed
        self.wrist_q = np.asarray(wrist_q, dtype=np.int64)
        for arr in (self.parent, self.kind, self.axis, self.qi, self.offset, self.R0, self.q0, self.t0):
            arr.setflags(write=False)

    def arrays(self) -> tuple[NDArray[Any], ...]:
        """The constant arrays in the order the kernels take them."""
        return (
            self.parent,
            self.kind,
            self.axis,
            self.qi,
            self.offset,
            self.R0,
            self.q0,
            self.t0,
            self.wrist_params,
            self.wrist_q,
        )


class TreeData:
    """Preallocated per-frame kinematic results for a :class:`TreeModel`."""

    def __init__(self, model: TreeModel):
        nf, nq = model.n_frames, model.n_q
        self.R = np.zeros((nf, 3, 3))
        self.quat = np.zeros((nf, 4))
        self.p = np.zeros((nf, 3))
        self.w = np.zeros((nf, 3))
        self.v = np.zeros((nf, 3))
        self.Jw = np.zeros((nf, 3, nq))
        self.Jv = np.zeros((nf, 3, nq))
        self.aw = np.zeros((nf, 3))
        self.av = np.zeros((nf, 3))
        self.ok = np.ones(1, dtype=np.bool_)

    def arrays(self) -> tuple[NDArray[Any], ...]:
        return (self.R, self.quat, self.p, self.w, self.v, self.Jw, self.Jv, self.aw, self.av, self.ok)


@nb.njit(cache=True)
def _quat_mul_into(a: Array, b: Array, out: Array) -> None:
    """out <- a ⊗ b (Hamilton); out may not alias a or b."""
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]


@nb.njit(cache=True)
def tree_kinematics(
    parent: Array, kind: Array, axis: Array, qi: Array, offset: Array, R0: Array, q0: Array, t0: Array,
    wparams: Array, wq: Array,
    q: Array, qd: Array,
    R: Array, quat: Array, p: Array, w: Array, v: Array, Jw: Array, Jv: Array, aw: Array, av: Array, ok: Array,
) -> None:  # fmt: skip
    """Fill the per-frame world kinematics (eq. B.2) for coordinates q and rates q̇ (n_q,)."""
    nf = parent.shape[0]
    nq = q.shape[0]
    Rl = np.empty((3, 3))
    ql = np.empty(4)
    Jwl = np.zeros((3, nq))  # local angular Jacobian, parent axes
    Jtl = np.zeros((3, nq))  # local translation Jacobian, parent axes
    awl = np.zeros(3)
    atl = np.zeros(3)
    tl = np.empty(3)
    wR = np.empty((3, 3))
    wqt = np.empty(4)
    wJw = np.empty((3, 2))
    wJd = np.empty((3, 2))
    waw = np.empty(3)
    wd = np.empty(3)
    wad = np.empty(3)
    rho = np.empty(2)
    rhod = np.empty(2)
    r = np.empty(3)
    rd = np.empty(3)
    wl_w = np.empty(3)  # R_p ω_l
    tdot = np.empty(3)  # R_p ṫ_l
    ok[0] = True
    for i in range(nf):
        k = kind[i]
        # ---- local transform and local derivatives (parent axes)
        for a in range(3):
            awl[a] = 0.0
            atl[a] = 0.0
            for b in range(nq):
                Jwl[a, b] = 0.0
                Jtl[a, b] = 0.0
        if k == 0:
            for a in range(3):
                tl[a] = t0[i, a]
                for b in range(3):
                    Rl[a, b] = R0[i, a, b]
            for a in range(4):
                ql[a] = q0[i, a]
        elif k == 1:
            ax = axis[i]
            th = q[qi[i]] + offset[i]
            c = np.cos(th)
            s = np.sin(th)
            # R_l = R0 · Ω_axis(θ): columns of R0 mixed
            a1 = (ax + 1) % 3
            a2 = (ax + 2) % 3
            for a in range(3):
                tl[a] = t0[i, a]
                Rl[a, ax] = R0[i, a, ax]
                Rl[a, a1] = R0[i, a, a1] * c + R0[i, a, a2] * s
                Rl[a, a2] = -R0[i, a, a1] * s + R0[i, a, a2] * c
                Jwl[a, qi[i]] = R0[i, a, ax]
            ch = np.cos(0.5 * th)
            sh = np.sin(0.5 * th)
            e = np.zeros(4)
            e[0] = ch
            e[1 + ax] = sh
            _quat_mul_into(q0[i], e, ql)
        else:
            rho[0] = q[wq[0]]
            rho[1] = q[wq[1]]
            rhod[0] = qd[wq[0]]
            rhod[1] = qd[wq[1]]
            if not wrist_local(wparams, rho, rhod, wR, wqt, wJw, waw, wd, wJd, wad):
                ok[0] = False
            for a in range(3):
                sr = t0[i, a]
                sa = 0.0
                sw = 0.0
                for b in range(3):
                    sr += R0[i, a, b] * wd[b]
                    sa += R0[i, a, b] * wad[b]
                    sw += R0[i, a, b] * waw[b]
                    acc = 0.0
                    for h in range(3):
                        acc += R0[i, a, h] * wR[h, b]
                    Rl[a, b] = acc
                tl[a] = sr
                atl[a] = sa
                awl[a] = sw
                for j in range(2):
                    s1 = 0.0
                    s2 = 0.0
                    for b in range(3):
                        s1 += R0[i, a, b] * wJw[b, j]
                        s2 += R0[i, a, b] * wJd[b, j]
                    Jwl[a, wq[j]] += s1
                    Jtl[a, wq[j]] += s2
            _quat_mul_into(q0[i], wqt, ql)

        pi = parent[i]
        if pi < 0:
            for a in range(3):
                p[i, a] = tl[a]
                w[i, a] = 0.0
                v[i, a] = 0.0
                aw[i, a] = awl[a]
                av[i, a] = atl[a]
                for b in range(3):
                    R[i, a, b] = Rl[a, b]
                for b in range(nq):
                    Jw[i, a, b] = Jwl[a, b]
                    Jv[i, a, b] = Jtl[a, b]
            for a in range(4):
                quat[i, a] = ql[a]
            for a in range(3):
                s = 0.0
                s2 = 0.0
                for b in range(nq):
                    s += Jwl[a, b] * qd[b]
                    s2 += Jtl[a, b] * qd[b]
                w[i, a] = s
                v[i, a] = s2
            continue

        # ---- compose with the parent (eq. B.2a-B.2h)
        for a in range(3):
            s = 0.0
            for b in range(3):
                s += R[pi, a, b] * tl[b]
            r[a] = s
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for h in range(3):
                    acc += R[pi, a, h] * Rl[h, b]
                R[i, a, b] = acc
            p[i, a] = p[pi, a] + r[a]
        _quat_mul_into(quat[pi], ql, quat[i])
        nn = 1.0 / np.sqrt(quat[i, 0] ** 2 + quat[i, 1] ** 2 + quat[i, 2] ** 2 + quat[i, 3] ** 2)
        for a in range(4):
            quat[i, a] *= nn
        # Jacobians: Jw_i = Jw_p + R_p Jw_l ; Jv_i = Jv_p − [r]× Jw_p + R_p Jt_l
        for b in range(nq):
            jx = Jw[pi, 0, b]
            jy = Jw[pi, 1, b]
            jz = Jw[pi, 2, b]
            for a in range(3):
                Jw[i, a, b] = Jw[pi, a, b] + R[pi, a, 0] * Jwl[0, b] + R[pi, a, 1] * Jwl[1, b] + R[pi, a, 2] * Jwl[2, b]
            Jv[i, 0, b] = Jv[pi, 0, b] - (r[1] * jz - r[2] * jy)
            Jv[i, 1, b] = Jv[pi, 1, b] - (r[2] * jx - r[0] * jz)
            Jv[i, 2, b] = Jv[pi, 2, b] - (r[0] * jy - r[1] * jx)
            for a in range(3):
                Jv[i, a, b] += R[pi, a, 0] * Jtl[0, b] + R[pi, a, 1] * Jtl[1, b] + R[pi, a, 2] * Jtl[2, b]
        # velocities of the local motion, world axes
        for a in range(3):
            s1 = 0.0
            s2 = 0.0
            for b in range(nq):
                s1 += Jwl[a, b] * qd[b]
                s2 += Jtl[a, b] * qd[b]
            awl_a = s1
            atl_a = s2
            wqt[a] = awl_a  # reuse as scratch: ω_l (parent axes)
            wd[a] = atl_a  # ṫ_l (parent axes)
        for a in range(3):
            s1 = 0.0
            s2 = 0.0
            s3 = 0.0
            s4 = 0.0
            for b in range(3):
                s1 += R[pi, a, b] * wqt[b]
                s2 += R[pi, a, b] * wd[b]
                s3 += R[pi, a, b] * awl[b]
                s4 += R[pi, a, b] * atl[b]
            wl_w[a] = s1
            tdot[a] = s2
            wad[a] = s3  # R_p α_l (bias)
            waw[a] = s4  # R_p ẗ_l (bias)
        wp0, wp1, wp2 = w[pi, 0], w[pi, 1], w[pi, 2]
        # ṙ = ω_p × r + R_p ṫ_l
        rd[0] = wp1 * r[2] - wp2 * r[1] + tdot[0]
        rd[1] = wp2 * r[0] - wp0 * r[2] + tdot[1]
        rd[2] = wp0 * r[1] - wp1 * r[0] + tdot[2]
        for a in range(3):
            w[i, a] = w[pi, a] + wl_w[a]
            v[i, a] = v[pi, a] + rd[a]
        # α_i = α_p + ω_p × (R_p ω_l) + R_p α_l
        aw[i, 0] = aw[pi, 0] + (wp1 * wl_w[2] - wp2 * wl_w[1]) + wad[0]
        aw[i, 1] = aw[pi, 1] + (wp2 * wl_w[0] - wp0 * wl_w[2]) + wad[1]
        aw[i, 2] = aw[pi, 2] + (wp0 * wl_w[1] - wp1 * wl_w[0]) + wad[2]
        # a_i = a_p + α_p × r + ω_p × ṙ + ω_p × (R_p ṫ_l) + R_p ẗ_l
        ap0, ap1, ap2 = aw[pi, 0], aw[pi, 1], aw[pi, 2]
        av[i, 0] = av[pi, 0] + (ap1 * r[2] - ap2 * r[1]) + (wp1 * rd[2] - wp2 * rd[1]) + (wp1 * tdot[2] - wp2 * tdot[1]) + waw[0]
        av[i, 1] = av[pi, 1] + (ap2 * r[0] - ap0 * r[2]) + (wp2 * rd[0] - wp0 * rd[2]) + (wp2 * tdot[0] - wp0 * tdot[2]) + waw[1]
        av[i, 2] = av[pi, 2] + (ap0 * r[1] - ap1 * r[0]) + (wp0 * rd[1] - wp1 * rd[0]) + (wp0 * tdot[1] - wp1 * tdot[0]) + waw[2]
