"""The 4-DOF arm's uncertainty structure (eq. 4.13, 4.42-4.43) against the plant's multibody kernel."""

from __future__ import annotations

import numpy as np
import pytest

from tawe_engine.control.arm4d_model import N_PER_BODY, Arm4DControlModel
from tawe_engine.dynamics.plant import Excitation, MultibodyPlant, PlantConfig, UserPIDGains
from tawe_engine.params import Body


def _generalized(
    model: Arm4DControlModel, bodies: tuple[Body, ...], q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
) -> np.ndarray:
    """M q̈ + C q̇ − Q_g from the plant's numba kernel for the given bodies on the model's tree."""
    plant = MultibodyPlant(
        model.tree, bodies, np.zeros(4), (0, 1, 2, 3), wrist_q=None, attach=None,
        config=PlantConfig(rate_hz=500.0, user_pid=UserPIDGains(enabled=False)), excitation=Excitation(),
    )  # fmt: skip
    plant.x[:4], plant.x[4:8] = q, qd
    plant.evaluate()
    M, h, Qg = plant._ws[0], plant._ws[1], plant._ws[2]
    return np.asarray(M @ qdd + h - Qg)


@pytest.mark.cross_cpu
def test_uncertainty_regressor_matches_the_multibody_kernel() -> None:
    rng = np.random.default_rng(0)
    model = Arm4DControlModel(uncertain=(3, 4))
    p = np.array([3.8, 0.18, 0.024, 0.17, 0.9, 1.1, 0.7, 4.5, 0.87, 0.18, 1.03, 1.2, 1.0, 1.3])
    for _ in range(3):
        q = rng.uniform(-1, 1, 4)
        qd = rng.uniform(-1, 1, 4)
        qdd = rng.uniform(-2, 2, 4)
        model.update(q, qd)
        Jp = model.terms(0.0, qd, qdd).J_p
        assert Jp.shape == (2 * N_PER_BODY, 4)
        # inertial part: each uncertain body at its link-frame origin, diagonal inertia, no gravity
        inertial = sum(
            _generalized(
                model,
                (Body(f"u{link}", f"link{link}", p[7 * b], (p[7 * b + 1], 0, 0, p[7 * b + 2], 0, p[7 * b + 3]), 0.0),),
                q,
                qd,
                qdd,
            )
            for b, link in enumerate((3, 4))
        )
        # gravity part: vertex point masses (q̇ = q̈ = 0 removes their inertial terms)
        grav = np.zeros(4)
        for b, link in enumerate((3, 4)):
            mv = [*list(p[7 * b + 4 : 7 * b + 7]), p[7 * b] - np.sum(p[7 * b + 4 : 7 * b + 7])]
            verts = tuple(
                Body(f"v{link}{k}", f"link{link}_mpt{k + 1}", mv[k], (1e-12, 0, 0, 1e-12, 0, 1e-12), model.params.g)
                for k in range(4)
            )
            grav += _generalized(model, verts, q, np.zeros(4), np.zeros(4))
        np.testing.assert_allclose(Jp.T @ p, inertial + grav, rtol=1e-6, atol=1e-8)


@pytest.mark.cross_cpu
def test_known_part_matches_the_kernel() -> None:
    """(With every link known: the published estimate of link 4 copies the true off-diagonal
    inertia onto reduced diagonals and is not positive definite, so it cannot be a Body.)"""
    rng = np.random.default_rng(1)
    model = Arm4DControlModel(uncertain=())
    q, qd, qdd = rng.uniform(-1, 1, 4), rng.uniform(-1, 1, 4), rng.uniform(-2, 2, 4)
    model.update(q, qd)
    known = model.terms(0.0, qd, qdd).known - model.params.c_joint * qd
    bodies = tuple(
        Body(f"l{k + 1}", f"link{k + 1}_com", model.params.masses[k], model.params.inertias[k], model.params.g) for k in range(4)
    )
    np.testing.assert_allclose(known, _generalized(model, bodies, q, qd, qdd), rtol=1e-6, atol=1e-8)
