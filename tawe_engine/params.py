"""Default physical parameters of the published TAWE simulation (SI units).

Transcribed from ``reference/tawe_params.toml`` (IORAC_Exo @ 1f7a89a, re-checked against the
MATLAB source); ``tests/tawe_engine/test_params.py`` checks every number against that file, so
the two cannot drift apart. The engine does not read files (DESIGN.md §3), hence the copy.

Euler triples (``rf1Dev`` …) are stored as [rx, ry, rz] and mean Ω = Rz(rz) Ry(ry) Rx(rx).
Inertias are [Ixx, Ixy, Ixz, Iyy, Iyz, Izz] about the body frame origin, in body axes, with the
off-diagonal entries used as given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from tawe_engine.errors import ConfigError

__all__ = ["Arm4DParams", "Body", "TaweParams", "inertia_matrix"]

Vec3 = tuple[float, float, float]
Inertia = tuple[float, float, float, float, float, float]


def inertia_matrix(I6: Inertia) -> np.ndarray:
    """(3, 3) tensor [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]] from the 6-vector layout."""
    xx, xy, xz, yy, yz, zz = I6
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]], dtype=float)


@dataclass(frozen=True)
class Body:
    """A rigid body whose centre of mass is the origin of frame ``frame``.

    gravity_accel: magnitude (m/s²) of the world −z acceleration applied to its mass
    (the published code applies p(2) to the hand and p(1) to the exoskeleton links).
    """

    name: str
    frame: str
    mass: float
    inertia: Inertia
    gravity_accel: float = 9.8067

    def __post_init__(self) -> None:
        if not (self.mass >= 0.0 and math.isfinite(self.mass)):
            raise ConfigError("mass must be a finite non-negative number", field=f"bodies.{self.name}.mass")
        if len(self.inertia) != 6 or not all(math.isfinite(v) for v in self.inertia):
            raise ConfigError("inertia needs 6 finite entries", field=f"bodies.{self.name}.inertia")
        if self.mass > 0.0:
            eig = np.linalg.eigvalsh(inertia_matrix(self.inertia))
            if eig.min() <= 0.0:
                raise ConfigError("inertia tensor must be positive definite", field=f"bodies.{self.name}.inertia")


def _default_bodies() -> tuple[Body, ...]:
    return (
        Body("hand", "hand_com", 0.656, (0.001481904, -0.0003819888, 6.73712e-05, 0.00093808, 0.0001447136, 0.002200224)),
        Body("pan", "exo_pan_com", 0.092, (2.08564e-05, -1.0258e-06, -2.86672e-07, 1.68452e-05, -9.09052e-07, 2.27976e-05)),
        Body("link1", "exo_link1_com", 0.028, (4.172e-05, -5.4208e-06, -8.0332e-06, 3.1192e-05, -1.89784e-05, 1.58816e-05)),
        Body("link2", "exo_link2_com", 0.032, (6.9408e-05, -4.8512e-06, 1.06176e-05, 5.952e-05, 2.60416e-05, 1.54016e-05)),
        Body("link3", "exo_link3_com", 0.012, (6.8184e-07, 2.4132e-07, 1.16988e-10, 1.956e-06, -2.8272e-11, 2.1312e-06)),
        Body("link4", "exo_link4_com", 0.018, (2.8836e-06, 7.7436e-09, -7.3962e-07, 2.6874e-06, -4.2858e-07, 2.9808e-06)),
        Body("link_joint", "exo_link_joint_com", 0.03, (6.78e-06, 4.617e-07, 4.95e-14, 9.318e-06, -1.9278e-13, 1.5501e-05)),
    )


@dataclass(frozen=True)
class TaweParams:
    """Geometry, inertia, damping and gravity of forearm + hand + TAWE (parameter sheet §A-B).

    Lengths in m, angles in rad. ``l23`` and ``l24`` are the Euler-joint offsets d_y and d_x
    between frames L4-L5 and L5-L6 of Table 2.1 that the workspace study varies (Fig. 2.8).
    """

    l11: Vec3 = (-0.00628, 0.07, -0.041)
    l12: Vec3 = (-0.001011374600837516, 0.061987350495216205, 0.02798)
    l13: Vec3 = (-0.005, -0.03, 0.001)
    l21xyz: Vec3 = (-0.0686, 0.012, 0.0215)
    l21: float = 0.12
    l22: float = 0.12
    l23: float = 0.03
    l24: float = 0.01
    l25: float = -0.025
    rf1IMU1: Vec3 = (0.0, 0.0, 0.0)
    rf1Dev: Vec3 = (-0.17453292519943295, 0.2617993877991494, 0.08726646259971647)
    rf1IMU2: Vec3 = (0.0, 0.0, -0.17453292519943295)
    rf2Med: Vec3 = (0.0, 0.0, 0.0)
    riw: tuple[float, float, float, float, float, float] = (-0.3699, 0.7732, -1.8355, 0.7874, 0.1527, 0.3268)
    lm13: Vec3 = (-0.01538, 0.01649, -0.02805)
    lm2: tuple[Vec3, ...] = (
        (-0.00308, -0.01054, -0.00187),
        (0.02042, 0.04805, 0.0),
        (0.03456, 0.06, 0.0),
        (0.00906, 0.00828, 0.0),
        (0.00172, -0.00449, -0.01065),
        (-0.00132, -0.01835, -0.00232),
    )
    bodies: tuple[Body, ...] = field(default_factory=_default_bodies)
    g: float = 9.8067
    b_wrist: float = 0.1
    b_exo: float = 0.05

    def __post_init__(self) -> None:
        for name in ("l11", "l12", "l13", "l21xyz", "rf1IMU1", "rf1Dev", "rf1IMU2", "rf2Med", "lm13"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ConfigError("must be three finite numbers", field=name)
        for name in ("l21", "l22", "l23", "l24", "l25", "g", "b_wrist", "b_exo"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ConfigError("must be finite", field=name)
        if self.l21 <= 0.0 or self.l22 <= 0.0:
            raise ConfigError("exoskeleton link lengths must be positive", field="l21/l22")
        if abs(self.l23) > 0.2 or abs(self.l24) > 0.2:
            raise ConfigError("Euler-joint offsets above 20 cm are not a TAWE geometry", field="l23/l24")
        if self.b_wrist < 0.0 or self.b_exo < 0.0:
            raise ConfigError("damping must be non-negative", field="b_wrist/b_exo")
        if len(self.riw) != 6 or len(self.lm2) != 6:
            raise ConfigError("six exoskeleton joints expected", field="riw/lm2")

    def with_offsets(self, *, d_y: float, d_x: float) -> TaweParams:
        """Copy with the Euler-joint offsets (d_y = l23, d_x = l24) of Fig. 2.8 changed."""
        return replace(self, l23=d_y, l24=d_x)

    def with_hand(self, *, mass: float | None = None, inertia: Inertia | None = None) -> TaweParams:
        """Copy with the hand's mass and/or inertia overridden."""
        bodies = tuple(
            replace(b, mass=b.mass if mass is None else mass, inertia=b.inertia if inertia is None else inertia)
            if b.name == "hand"
            else b
            for b in self.bodies
        )
        return replace(self, bodies=bodies)


@dataclass(frozen=True)
class Arm4DParams:
    """The stationary 4-DOF upper-limb exoskeleton of sec. 4.4.1 (parameter sheet §E).

    Mass and inertia sit at the joint frames (as in the published code); gravity acts at the
    COM frames. ``uncertain3``/``uncertain4`` are the adaptive bodies (diagonal inertia) with
    their load tetrahedra (eq. 4.42-4.43), zero in simulation.
    """

    link0: Vec3 = (0.025, 0.11830127018922193, 0.0)
    link1: Vec3 = (-0.25, 0.325, 0.0)
    link2: Vec3 = (0.075, 0.16, 0.0)
    link3: Vec3 = (-0.075, 0.21, 0.0)
    link4: Vec3 = (0.0, 0.2, 0.0)
    com: tuple[Vec3, Vec3, Vec3, Vec3] = (
        (-0.2553625, 0.109992, -5.5e-06),
        (-0.014562, 0.085009, 0.007247),
        (-0.03462, 0.09624, 0.001515),
        (0.08243, 0.16204, -0.00266),
    )
    masses: tuple[float, float, float, float] = (19.64325, 3.878, 6.31975, 5.1755)
    inertias: tuple[Inertia, Inertia, Inertia, Inertia] = (
        (1.98492125, -2.77470475, -5.575e-05, 6.5590785, -1.45e-05, 8.4197225),
        (0.18293025, -0.01068825, 0.00899025, 0.04992875, 0.017543, 0.205835),
        (0.39180443475, -0.11406219125, 0.00142785825, 0.1119650765, -0.00287228875, 0.45863260575),
        (0.90260592625, 0.32750457525, -0.00365561925, 0.1809988955, -0.00573813925, 1.06158597875),
    )
    frame3_pre_rotation_z: float = -0.5235987755982988
    g: float = 9.81
    c_joint: float = 0.01
    r_tetra: float = 0.20412414523193148
    uncertain: tuple[tuple[float, float, float, float], tuple[float, float, float, float]] = (
        (0.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0, 0.0),
    )
    q0: tuple[float, float, float, float] = (
        math.radians(30.0),
        math.radians(-60.0),
        math.radians(-45.0),
        math.radians(60.0),
    )

    def __post_init__(self) -> None:
        if any(m <= 0.0 for m in self.masses):
            raise ConfigError("link masses must be positive", field="masses")
        if self.c_joint < 0.0:
            raise ConfigError("damping must be non-negative", field="c_joint")
        for k, u in enumerate(self.uncertain):
            if len(u) != 4 or u[0] < 0.0 or min(u[1:]) < 0.0:
                raise ConfigError("uncertain body needs [m, Ixx, Iyy, Izz] >= 0", field=f"uncertain[{k}]")
