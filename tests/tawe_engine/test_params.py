"""The engine's embedded defaults equal the machine-readable parameter sheet."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from tawe_engine.params import Arm4DParams, TaweParams

REF = Path(__file__).resolve().parents[2] / "reference" / "tawe_params.toml"


def _sheet() -> dict:  # type: ignore[type-arg]
    return tomllib.loads(REF.read_text(encoding="utf-8"))


def test_tawe_geometry_matches_sheet() -> None:
    g = _sheet()["tawe"]["geometry"]
    p = TaweParams()
    for name in ("l11", "l12", "l13", "l21xyz", "rf1IMU1", "rf1Dev", "rf1IMU2", "rf2Med", "riw", "lm13"):
        np.testing.assert_allclose(getattr(p, name), g[name], rtol=0, atol=1e-15, err_msg=name)
    for name in ("l21", "l22", "l23", "l24", "l25"):
        assert getattr(p, name) == g[name], name


def test_tawe_bodies_match_sheet() -> None:
    s = _sheet()["tawe"]
    by_name = {b["name"]: b for b in s["bodies"]}
    com = {f["name"]: f["translation"] for f in s["frames"]}
    p = TaweParams()
    np.testing.assert_allclose(
        [com[n] for n in ("ExoPanCOM", "ExoLink1COM", "ExoLink2COM", "ExoLink3COM", "ExoLink4COM", "ExoLinkJointCOM")], p.lm2
    )
    for b in p.bodies:
        ref = by_name[b.name]
        assert b.mass == ref["mass"], b.name
        np.testing.assert_allclose(b.inertia, ref["inertia"], rtol=1e-12, err_msg=b.name)
        assert b.gravity_accel == ref["gravity_accel"]
    assert p.g == s["gravity"]["g"]
    assert (p.b_wrist, p.b_exo) == (s["damping"]["b1act_sim"], s["damping"]["b2act_sim"])


def test_arm4d_matches_sheet() -> None:
    a = _sheet()["arm4d"]
    p = Arm4DParams()
    for name in ("link0", "link1", "link2", "link3", "link4"):
        np.testing.assert_allclose(getattr(p, name), a["geometry"][name], err_msg=name)
    np.testing.assert_allclose(p.com, [a["geometry"][f"COM{k}"] for k in range(1, 5)])
    bodies = {b["name"]: b for b in a["bodies"]}
    for k in range(4):
        assert p.masses[k] == bodies[f"link{k + 1}"]["mass"]
        np.testing.assert_allclose(p.inertias[k], bodies[f"link{k + 1}"]["inertia"])
    assert (p.g, p.c_joint, p.r_tetra) == (a["g"], a["cJoint"], a["rTetra"])
