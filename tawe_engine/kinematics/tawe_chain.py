"""The closed chain forearm - wrist - hand - TAWE (Table 2.1, Table 2.2, parameter sheet §A.3).

Generalized coordinates (n_q = 8)::

    q = [rho_wfe, rho_rud, q_exo1, ..., q_exo6]

The forearm (frame ``arm_imu1`` = A1) is the world; the exoskeleton base ``exo_imu1`` (E1) is
rigidly the same frame (eq. 2.18 is satisfied by construction). The wrist joint sits between
``arm_base_dev`` (W1) and ``arm_dev_flex`` (W2); ``arm_imu2`` is A2, ``exo_imu2`` is E2. The
end attachment (eq. 2.19, with the typo fixed: ξ*_a,end ⊗ ξ_e,end) closes the chain:

    r_λ,end = [p_A2 − p_E2 ;  vec(ξ_A2 ⊗ ξ*_E2)] = 0   (6,)

Exo joint k has angle q_exo,k + riw_k (the published initial offsets), so at q = 0 the chain is
closed to within 0.01 mm (checked in the tests).
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

from tawe_engine.kinematics.tree import FrameSpec, TreeData, TreeModel, tree_kinematics
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import TaweParams

__all__ = ["ACTUATED_Q", "BODY_FRAMES", "EXO_Q", "N_Q", "WRIST_Q", "ExoForwardKinematics", "build_tawe_tree"]

Array = NDArray[np.float64]

N_Q = 8
WRIST_Q = (0, 1)  # rho_wfe, rho_rud
EXO_Q = (2, 3, 4, 5, 6, 7)
ACTUATED_Q = (2, 3)  # servo joints w1, w2

BODY_FRAMES = (
    "hand_com",
    "exo_pan_com",
    "exo_link1_com",
    "exo_link2_com",
    "exo_link3_com",
    "exo_link4_com",
    "exo_link_joint_com",
)


def _neg(v: tuple[float, float, float]) -> tuple[float, float, float]:
    return (-v[0], -v[1], -v[2])


def build_tawe_tree(params: TaweParams | None = None, wrist: WristModel | None = None) -> TreeModel:
    """Frame tree of forearm + hand + exoskeleton with the given wrist model (default FRTW).

    The hand-side frames ``arm_base_dev`` (W1) and ``arm_imu2`` (A2) carry d_a,1 = l11,
    Ω_a,1 = Ω(rf1Dev) and d_a,2 = l12 of the parameter sheet; the identified kinematics of
    ch. 3 replaces exactly these (see :func:`tawe_engine.dynamics.reduced` users).
    """
    p = params or TaweParams()
    w = wrist or WristModel("frtw")
    riw = p.riw
    rz_adj = p.rf1IMU2
    # ExoIMU2 rotation is ypr(rf1IMU2)ᵀ; rf1IMU2 has only a z angle, so the transpose is Rz(−rz).
    if abs(rz_adj[0]) > 0 or abs(rz_adj[1]) > 0:
        raise ValueError("rf1IMU2 with x/y angles is not supported (the published model has z only)")
    frames = [
        FrameSpec("arm_imu1", None, rotation=p.rf1IMU1),
        FrameSpec("arm_base_dev", "arm_imu1", translation=p.l11, rotation=p.rf1Dev),
        FrameSpec("arm_dev_flex", "arm_base_dev", joint="wrist"),
        FrameSpec("arm_imu2", "arm_dev_flex", translation=p.l12),
        FrameSpec("arm_imu2_adjust", "arm_imu2", rotation=p.rf1IMU2),
        FrameSpec("hand_com", "arm_imu2_adjust", translation=p.lm13),
        FrameSpec("exo_imu1", "arm_imu1"),
        FrameSpec("exo_med", "exo_imu1", translation=p.l21xyz, rotation=p.rf2Med),
        FrameSpec("exo_pan", "exo_med", joint="z", coordinate=2, offset=riw[0]),
        FrameSpec("exo_link12", "exo_pan", joint="x", coordinate=3, offset=riw[1]),
        FrameSpec("exo_link23", "exo_link12", translation=(0.0, p.l21, 0.0), joint="x", coordinate=4, offset=riw[2]),
        FrameSpec("exo_link34", "exo_link23", translation=(0.0, p.l22, 0.0), joint="x", coordinate=5, offset=riw[3]),
        FrameSpec("exo_link45", "exo_link34", translation=(0.0, p.l23, 0.0), joint="y", coordinate=6, offset=riw[4]),
        FrameSpec("exo_attach", "exo_link45", translation=(p.l24, 0.0, p.l25), joint="z", coordinate=7, offset=riw[5]),
        FrameSpec("exo_imu2", "exo_attach", translation=p.l13, rotation=_neg(rz_adj)),
        FrameSpec("exo_pan_com", "exo_pan", translation=p.lm2[0]),
        FrameSpec("exo_link1_com", "exo_link12", translation=p.lm2[1]),
        FrameSpec("exo_link2_com", "exo_link23", translation=p.lm2[2]),
        FrameSpec("exo_link3_com", "exo_link34", translation=p.lm2[3]),
        FrameSpec("exo_link4_com", "exo_link45", translation=p.lm2[4]),
        FrameSpec("exo_link_joint_com", "exo_attach", translation=p.lm2[5]),
    ]
    return TreeModel(frames, N_Q, wrist=w, wrist_q=WRIST_Q)


class ExoForwardKinematics:
    """The WKI input measured by the exoskeleton (sec. 3.2.3, eq. 3.29): from the six joint
    angles, the rotation ξ_a,end (4,) and translation d_a,end (3,) of E2 (exo IMU2) in E1 (exo
    IMU1) axes — on the closed chain, the hand IMU A2 relative to the forearm IMU A1.

    Preallocated; ``measure`` allocates only its two small outputs.
    """

    def __init__(self, tree: TreeModel) -> None:

        self.tree = tree
        self.data = TreeData(tree)
        self._q = np.zeros(tree.n_q)
        self._qd = np.zeros(tree.n_q)
        self.i_base = tree.index["exo_imu1"]
        self.i_end = tree.index["exo_imu2"]

    def measure(self, q_exo: Array) -> tuple[Array, Array]:

        self._q[2:] = q_exo
        d = self.data
        tree_kinematics(*self.tree.arrays(), self._q, self._qd, *d.arrays())
        xi = np.empty(4)
        _relative_quat(d.quat[self.i_base], d.quat[self.i_end], xi)  # ξ_base* ⊗ ξ_end
        Rb = d.R[self.i_base]
        return xi, Rb.T @ (d.p[self.i_end] - d.p[self.i_base])


@nb.njit(cache=True)
def _relative_quat(a: Array, b: Array, out: Array) -> None:
    """out <- a* ⊗ b with w ≥ 0 (Hamilton, [w, x, y, z])."""
    aw, ax, ay, az = a[0], -a[1], -a[2], -a[3]
    out[0] = aw * b[0] - ax * b[1] - ay * b[2] - az * b[3]
    out[1] = aw * b[1] + ax * b[0] + ay * b[3] - az * b[2]
    out[2] = aw * b[2] - ax * b[3] + ay * b[0] + az * b[1]
    out[3] = aw * b[3] + ax * b[2] - ay * b[1] + az * b[0]
    if out[0] < 0.0:
        for k in range(4):
            out[k] = -out[k]
