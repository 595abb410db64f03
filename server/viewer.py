"""The live 3D view (viser): forearm, hand and the six exoskeleton links from forward kinematics at
the live state, with frame toggles; in simulation the identified wrist frame W1 against the true
one. Owned by the app's lifespan; a thread reads the newest telemetry row of the active run from
the engine's ring (not the 5 Hz writer) and updates the scene at ``rate_hz``.

Kinematics: the frame tree of the published subject on the exoskeleton as built
(:func:`tawe_lab.sim.device_params`), at q = [y (the WKI's wrist angles), q_exo (the encoders)];
in simulation the true tree of the run's subject at its true angles is drawn too (grey). W1
identified = A1 ⊗ (d_a,1, ξ_a,1) from the WKI's estimate; W1 true = the true tree's
``arm_base_dev``. Lengths in metres, the world is the forearm IMU A1.
"""

from __future__ import annotations

import itertools
import threading
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tawe_engine.geometry import quat_mul, quat_normalize
from tawe_engine.kinematics.tawe_chain import build_tawe_tree
from tawe_engine.kinematics.tree import TreeData, TreeModel, tree_kinematics
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.states import EngineState
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import build_simulation, device_params

__all__ = ["LiveViewer"]

Array = NDArray[np.float64]
ARM = ("arm_imu1", "arm_base_dev", "arm_dev_flex", "arm_imu2", "hand_com")
EXO = ("exo_imu1", "exo_med", "exo_pan", "exo_link12", "exo_link23", "exo_link34", "exo_link45", "exo_attach", "exo_imu2")
SL = TELEMETRY.slices


class _Pose:
    """Frame poses of one tree at q (8,): positions (n, 3) and [w,x,y,z] quaternions (n, 4)."""

    def __init__(self, tree: TreeModel) -> None:
        self.tree = tree
        self.data = TreeData(tree)
        self.q = np.zeros(tree.n_q)
        self._qd = np.zeros(tree.n_q)

    def at(self, q: Array) -> TreeData:
        self.q[:] = q
        tree_kinematics(*self.tree.arrays(), self.q, self._qd, *self.data.arrays())
        return self.data


class _Links:
    """Rigid links between consecutive frames as cylinders (line rendering needs wide-line
    support that software WebGL lacks); created at the first pose, moved every frame."""

    def __init__(self, scene: Any, name: str, names: tuple[str, ...], color: tuple[int, int, int], radius: float) -> None:
        self.scene, self.name, self.names, self.color, self.radius = scene, name, names, color, radius
        self.handles: list[tuple[int, int, Any]] = []
        self.visible = True

    def update(self, pose: _Pose) -> None:
        idx = [pose.tree.index[n] for n in self.names]
        p = pose.data.p
        if not self.handles:
            for k, (a, b) in enumerate(itertools.pairwise(idx)):
                length = float(np.linalg.norm(p[b] - p[a]))
                if length > 1e-4:
                    h = self.scene.add_cylinder(f"{self.name}/{k}", radius=self.radius, height=length, color=self.color)
                    self.handles.append((a, b, h))
        for a, b, h in self.handles:
            d = p[b] - p[a]
            h.position = 0.5 * (p[a] + p[b])
            h.wxyz = _z_to(d / np.linalg.norm(d))
            h.visible = self.visible


def _z_to(d: Array) -> Array:
    """[w,x,y,z] quaternion turning +z onto the unit vector d."""
    c = float(d[2])
    if c < -0.999999:
        return np.array([0.0, 1.0, 0.0, 0.0])
    q = np.array([1.0 + c, -d[1], d[0], 0.0])  # (1 + z·d, z × d)
    return np.asarray(q / np.linalg.norm(q), dtype=np.float64)


class LiveViewer:
    """``start()`` / ``stop()``; ``source()`` returns (row (width,) or None, scenario or None)."""

    def __init__(self, port: int, source: Any, *, host: str = "127.0.0.1", rate_hz: float = 30.0) -> None:
        self.port = port
        self.host = host
        self.source = source
        self.period = 1.0 / rate_hz
        self.frames_drawn = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._scenario_key: str | None = None
        self._true: _Pose | None = None

    def start(self) -> None:
        import viser

        self.server = srv = viser.ViserServer(host=self.host, port=self.port, verbose=False)
        srv.scene.set_up_direction("+z")

        self.pose = _Pose(build_tawe_tree(device_params(parse_scenario({}))))
        # the camera starts on the model: it looks at the centre of the arm and the linkage at
        # rest (~0.17 m across) from ~0.27 m, a 50° field of view, slightly from above and the side
        rest = self.pose.at(np.zeros(self.pose.tree.n_q))
        pts = rest.p[[self.pose.tree.index[n] for n in ARM + EXO]]
        centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        eye = centre + np.array([0.16, -0.19, 0.11])

        @srv.on_client_connect
        def _(client: Any) -> None:
            client.camera.fov = np.radians(50.0)
            client.camera.position = tuple(eye)
            client.camera.look_at = tuple(centre)

        g = srv.gui
        self.show_arm = g.add_checkbox("forearm and hand", True)
        self.show_exo = g.add_checkbox("exoskeleton links", True)
        self.show_frames = g.add_checkbox("frames (A1, W1, A2, E2)", True)
        self.show_truth = g.add_checkbox("simulation: true kinematics", True)
        self.status = g.add_markdown("no active run")
        sc = srv.scene
        self.arm = _Links(sc, "/arm", ARM, (70, 70, 70), 0.006)
        self.exo = _Links(sc, "/exo", EXO, (25, 118, 210), 0.004)
        self.arm_true = _Links(sc, "/truth/arm", ARM, (190, 190, 190), 0.003)
        self.frames = {
            n: sc.add_frame(f"/frames/{n}", axes_length=0.025, axes_radius=0.0015)
            for n in ("arm_imu1", "arm_base_dev", "arm_imu2", "exo_imu2")
        }
        self.w1_id = sc.add_frame("/frames/W1_identified", axes_length=0.035, axes_radius=0.002)
        self.w1_true = sc.add_frame("/truth/W1_true", axes_length=0.035, axes_radius=0.001)
        self._thread = threading.Thread(target=self._loop, name="tawe-viewer", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.server.stop()

    def _loop(self) -> None:
        nxt = time.monotonic()
        while not self._stop.is_set():
            nxt += self.period
            try:
                row, scenario = self.source()
                if row is not None:
                    self._draw(row, scenario)
            except Exception as err:  # the view must never take the service down
                self.status.content = f"viewer error: {err}"
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                nxt = time.monotonic()

    def _draw(self, row: Array, scenario: dict[str, Any] | None) -> None:
        y = row[SL["rho_rad"]]
        enc = row[SL["encoders_rad"]]
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(enc))):
            return
        d = self.pose.at(np.concatenate([y, enc]))
        with self.server.atomic():
            self.arm.visible = self.show_arm.value
            self.exo.visible = self.show_exo.value
            self.arm.update(self.pose)
            self.exo.update(self.pose)
            for n, fr in self.frames.items():
                i = self.pose.tree.index[n]
                fr.position, fr.wxyz = d.p[i], d.quat[i]
                fr.visible = self.show_frames.value
            xi = row[SL["wki_xi_a1"]]
            da1 = row[SL["wki_d_a1_m"]]
            if np.all(np.isfinite(xi)) and np.all(np.isfinite(da1)):
                i0 = self.pose.tree.index["arm_imu1"]
                R0 = d.R[i0]
                self.w1_id.position = d.p[i0] + R0 @ da1
                self.w1_id.wxyz = quat_mul(d.quat[i0], quat_normalize(xi))
                self.w1_id.visible = self.show_frames.value
            truth = self._truth(scenario)
            qt = np.concatenate([row[SL["sim_rho_true_rad"]], row[SL["sim_q_exo_rad"]]])
            if truth is not None and np.all(np.isfinite(qt)):
                dt = truth.at(qt)
                i = truth.tree.index["arm_base_dev"]
                self.w1_true.position, self.w1_true.wxyz = dt.p[i], dt.quat[i]
                self.arm_true.visible = self.w1_true.visible = self.show_truth.value
                self.arm_true.update(truth)
            else:
                self.w1_true.visible = False
        state = EngineState(int(row[SL["engine_state"]][0])).name.lower()
        self.status.content = f"engine {state} · cycle {int(row[SL['cycle']][0])}"
        self.frames_drawn += 1

    def _truth(self, scenario: dict[str, Any] | None) -> _Pose | None:
        """The true tree of a simulated run's subject (built once per scenario)."""
        if scenario is None:
            return None
        key = repr(sorted(scenario.get("subject", {}).items())) + repr(scenario.get("exoskeleton"))
        if key != self._scenario_key:
            sim = build_simulation(parse_scenario(scenario))
            self._true = _Pose(build_tawe_tree(sim.plant.params, WristModel(sim.scenario.subject.wrist_model)))
            self._scenario_key = key
        return self._true
