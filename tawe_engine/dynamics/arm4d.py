"""The stationary 4-DOF upper-limb exoskeleton of sec. 4.4.1 (Fig. 4.6, Table 4.1).

Joints (parameter sheet §E): q1 about y (after a fixed −30° z rotation), q2 about x,
q3 about y, q4 about x; n_q = 4, no closed chain. The two *uncertain bodies* of eq. 4.42 sit on
links 3 and 4: mass p_ma, diagonal inertia p_mo in the link frame, and a load tetrahedron
(circumradius 0.25 m, vertex frames ``link3_mpt1..4``/``link4_mpt1..4``) whose vertex point
masses p_g,1..3 and p_g,4 = p_ma − Σ p_g (eq. 4.43) carry its weight.

Deviation from the published code (sheet §G.8): there mass and inertia sit at the joint frames
while gravity acts at the COM frames. We put each link's mass and inertia at its COM frame
(inertia read as about the COM), which is the physically consistent reading.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tawe_engine.dynamics.plant import Excitation, MultibodyPlant, PlantConfig, UserPIDGains
from tawe_engine.kinematics.tree import FrameSpec, TreeData, TreeModel, tree_kinematics
from tawe_engine.params import Arm4DParams, Body

__all__ = ["ARM4D_NQ", "Arm4DPlant", "build_arm4d_tree", "tetrahedron_gravity_force", "tetrahedron_vertices"]

Array = NDArray[np.float64]
ARM4D_NQ = 4


def tetrahedron_vertices(r: float) -> Array:
    """Vertices (4, 3) of the regular load tetrahedron with parameter r (edge 2r, circumradius
    √6·r/2), centred on its frame origin (parameter sheet §B)."""
    s6, s3 = np.sqrt(6.0), np.sqrt(3.0)
    return np.array(
        [
            [-r, -r * s6 / 6.0, -r * s3 / 3.0],
            [r, -r * s6 / 6.0, -r * s3 / 3.0],
            [0.0, -r * s6 / 6.0, 2.0 * r * s3 / 3.0],
            [0.0, r * s6 / 2.0, 0.0],
        ]
    )


def build_arm4d_tree(p: Arm4DParams | None = None) -> TreeModel:
    """Frame tree of the 4-DOF arm with COM and tetrahedron-vertex frames."""
    p = p or Arm4DParams()
    frames = [
        FrameSpec("base", None),
        FrameSpec("link1", "base", translation=p.link0, rotation=(0.0, 0.0, p.frame3_pre_rotation_z), joint="y", coordinate=0),
        FrameSpec("link2", "link1", translation=p.link1, joint="x", coordinate=1),
        FrameSpec("link3", "link2", translation=p.link2, joint="y", coordinate=2),
        FrameSpec("link4", "link3", translation=p.link3, joint="x", coordinate=3),
        FrameSpec("end_point", "link4", translation=p.link4),
    ]
    for k in range(4):
        frames.append(FrameSpec(f"link{k + 1}_com", f"link{k + 1}", translation=p.com[k]))
    verts = tetrahedron_vertices(p.r_tetra)
    for link in (3, 4):
        for k in range(4):
            frames.append(FrameSpec(f"link{link}_mpt{k + 1}", f"link{link}_com", translation=tuple(verts[k])))  # type: ignore[arg-type]
    return TreeModel(frames, ARM4D_NQ)


def tetrahedron_gravity_force(tree: TreeModel, data: TreeData, link: int, vertex_masses: Array, g: float) -> Array:
    """Generalized force (4,) of point masses (4,) at the load-tetrahedron vertices of ``link``
    (3 or 4) under gravity −g·z: Σ_k J_d,kᵀ [0, 0, −g m_k] (eq. B.6, 4.43)."""
    out = np.zeros(tree.n_q)
    for k in range(4):
        i = tree.index[f"link{link}_mpt{k + 1}"]
        out += data.Jv[i][2] * (-g * vertex_masses[k])
    return out


class Arm4DPlant(MultibodyPlant):
    """The stationary arm as a simulated plant; joint torques u (4,) on all joints."""

    def __init__(
        self,
        params: Arm4DParams | None = None,
        *,
        config: PlantConfig | None = None,
        rate_hz: float = 500.0,
    ) -> None:
        self.params = params or Arm4DParams()
        tree = build_arm4d_tree(self.params)
        p = self.params
        bodies = tuple(Body(f"link{k + 1}", f"link{k + 1}_com", p.masses[k], p.inertias[k], gravity_accel=p.g) for k in range(4))
        cfg = config or PlantConfig(rate_hz=rate_hz, user_pid=UserPIDGains(enabled=False))
        super().__init__(
            tree,
            bodies,
            np.full(ARM4D_NQ, p.c_joint),
            (0, 1, 2, 3),
            wrist_q=None,
            attach=None,
            config=cfg,
            excitation=Excitation(),
        )
        self.tree_model = tree

    def reset(self, q: Array | None = None, qd: Array | None = None) -> None:
        """Initial state; default q0 of the published runs (30°, −60°, −45°, 60°)."""
        self.x[:] = 0.0
        self.x[:ARM4D_NQ] = self.params.q0 if q is None else q
        if qd is not None:
            self.x[ARM4D_NQ : 2 * ARM4D_NQ] = qd
        self.t = 0.0
        self.steps = 0

    def kinematics(self) -> TreeData:
        """Frame kinematics at the current state."""
        tree_kinematics(*self.tree.arrays(), self.q.copy(), self.qd.copy(), *self.data.arrays())
        return self.data
