"""Workspace maps (eq. 2.47-2.48, Fig. 2.8) and the 4-DOF arm (sec. 4.4.1)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from experiments.workspace import table_2_1_params
from tawe_engine.dynamics.arm4d import Arm4DPlant, tetrahedron_gravity_force, tetrahedron_vertices
from tawe_engine.dynamics.workspace import eigen_ratio, in_circumduction_envelope, workspace_map
from tawe_engine.kinematics.tree import TreeData, tree_kinematics
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import Arm4DParams


def test_eigen_ratio_and_envelope() -> None:
    assert eigen_ratio(np.array([[0.0, 1.0], [-1.0, 0.0]])) == pytest.approx((1.0, 1.0))  # complex pair
    assert eigen_ratio(np.diag([0.1, 0.4])) == pytest.approx((0.25, 0.1))
    env = in_circumduction_envelope(np.radians([0.0, 64.0, 0.0, 0.0, 66.0]), np.radians([0.0, 0.0, 24.0, -39.0, 0.0]))
    assert env.tolist() == [True, True, True, True, False]


@pytest.mark.parametrize("model", ["frtw", "fwtr"])
def test_final_design_is_well_conditioned(model: str) -> None:
    m = workspace_map(table_2_1_params().with_offsets(d_y=0.03, d_x=0.01), WristModel(model), step_deg=5.0)
    s = m.summary()
    assert s["fraction_ratio_above_0_5_in_envelope"] >= 0.95
    assert s["unreachable_in_envelope"] == 0


def test_zero_offset_frtw_has_a_bad_region_that_fwtr_does_not() -> None:
    bad = workspace_map(table_2_1_params().with_offsets(d_y=0.0, d_x=0.0), WristModel("frtw"), step_deg=5.0)
    good = workspace_map(table_2_1_params().with_offsets(d_y=0.0, d_x=0.0), WristModel("fwtr"), step_deg=5.0)
    assert bad.summary()["min_ratio_in_envelope"] < 0.25
    assert bad.summary()["min_abs_eig1_in_envelope"] < 0.25
    assert good.summary()["min_ratio_in_envelope"] > 0.5


@pytest.mark.cross_cpu
def test_arm4d_energy_and_tetrahedron() -> None:
    p = replace(Arm4DParams(), c_joint=0.0)
    plant = Arm4DPlant(p)
    plant.reset(qd=np.array([0.2, -0.1, 0.3, 0.1]))
    E0 = sum(plant.energy())
    plant.step(1000)
    assert abs(sum(plant.energy()) - E0) < 1e-4 * abs(E0)
    # tetrahedron: vertex masses summing to m with their centroid at the COM frame give the
    # same generalized gravity force as a point mass m there (eq. 4.43)
    verts = tetrahedron_vertices(p.r_tetra)
    np.testing.assert_allclose(verts.mean(axis=0), 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(verts, axis=1), 0.25, atol=1e-12)
    tree = plant.tree_model
    d = TreeData(tree)
    q = np.array(p.q0)
    tree_kinematics(*tree.arrays(), q, np.zeros(4), *d.arrays())
    m = 2.0
    f_tet = tetrahedron_gravity_force(tree, d, 4, np.full(4, m / 4), p.g)
    f_point = d.Jv[tree.index["link4_com"]][2] * (-p.g * m)
    np.testing.assert_allclose(f_tet, f_point, atol=1e-12)
