"""The 3D view's body and device meshes (server/body_meshes.py): closed, wound outwards, of the
volume their shapes have, and placed from the model's geometry (the hand along the line to its
centre of mass, sized by it; the forearm back from the wrist centre)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.body_meshes import FOREARM_LENGTH_M, Mesh, box, hand, merge, placed, tube
from server.viewer import HAND_FRAME, _Body, _Pose
from tawe_engine.kinematics.tawe_chain import build_tawe_tree
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import device_params


def signed_volume(mesh: Mesh) -> float:
    v, f = mesh
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def assert_closed(mesh: Mesh) -> None:
    """Every directed edge once and its reverse once: closed and consistently wound."""
    _, f = mesh
    edges = [(int(a), int(b)) for tri in f for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0]))]
    assert len(edges) == len(set(edges))
    assert set(edges) == {(b, a) for a, b in edges}


@pytest.mark.parametrize("n", [8, 24])
def test_a_tube_is_closed_and_has_its_frustum_volume(n: int) -> None:
    L, (a0, b0), (a1, b1) = 0.2, (0.03, 0.02), (0.04, 0.035)
    m = tube(L, (a0, b0), (a1, b1), n)
    assert_closed(m)
    # the polygon's area factor n/2·sin(2π/n) in place of π; a and b linear in y
    k = n / 2 * math.sin(2 * math.pi / n)
    exact = k * L * (a0 * b0 + (a0 * (b1 - b0) + b0 * (a1 - a0)) / 2 + (a1 - a0) * (b1 - b0) / 3)
    assert signed_volume(m) == pytest.approx(exact, rel=1e-12)
    assert m[0][:, 1].min() == 0.0 and m[0][:, 1].max() == L


def test_a_box_and_placed_and_merged_meshes() -> None:
    b = box(0.1, 0.2, 0.3)
    assert_closed(b)
    assert signed_volume(b) == pytest.approx(0.006, rel=1e-12)
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    moved = placed(b, turn, (1.0, 2.0, 3.0))
    assert signed_volume(moved) == pytest.approx(0.006, rel=1e-9)  # a rotation and a move keep it
    np.testing.assert_allclose(moved[0].mean(axis=0), [1.0, 2.0, 3.0], atol=1e-15)
    np.testing.assert_allclose(np.ptp(moved[0], axis=0), [0.2, 0.1, 0.3])  # x and y swapped by the turn
    two = merge(b, moved)
    assert_closed(two)
    assert two[1].max() == 15
    assert signed_volume(two) == pytest.approx(0.012, rel=1e-9)


def test_the_forearm_and_hand_follow_the_models_geometry() -> None:
    tree = build_tawe_tree(device_params(parse_scenario({})))
    pose = _Pose(tree)
    d = pose.at(np.zeros(tree.n_q))
    body = _Body.at_rest(pose)
    for mesh in (body.forearm, body.hand, *(m for _, m, _ in body.exo_parts)):
        assert signed_volume(mesh) > 0
    assert_closed(body.forearm)
    wrist = d.p[tree.index[HAND_FRAME]]
    v = body.forearm[0]
    # the forearm: from the wrist centre back along −y (the world is the forearm IMU A1)
    assert v[:, 1].max() == pytest.approx(wrist[1]) and v[:, 1].min() == pytest.approx(wrist[1] - FOREARM_LENGTH_M)
    assert np.ptp(v[:, 0]) > np.ptp(v[:, 2])  # wider than thick
    # the hand: along the line to its centre of mass, the palm 1.2 and the fingers 0.9 of that distance
    com = d.R[tree.index[HAND_FRAME]].T @ (d.p[tree.index["hand_com"]] - wrist)
    dist = float(np.linalg.norm(com))
    u = com / dist
    reach = body.hand[0] @ u
    assert reach.min() == pytest.approx(0.0, abs=1e-3 * dist)
    assert 1.9 * dist < reach.max() < 2.2 * dist
    assert 0.05 < dist < 0.12  # the published subject's hand: its centre of mass 82 mm from the wrist
    # every part is one closed mesh per piece: palm, four fingers and the thumb each closed
    pieces = hand(com)
    assert pieces[0].shape[0] == 2 * 24 + 2 + 5 * (2 * 12 + 2)
