"""The live 3D view (viser): the forearm and the hand (meshes made from the model's geometry,
server.body_meshes), the six exoskeleton links, its servos and cuffs, from forward kinematics at
the live state, with frame toggles; in simulation the identified wrist frame W1 against the true
one. Owned by the app's lifespan; a thread reads the newest telemetry row of the active run from
the engine's ring (not the 5 Hz writer), computes the poses once and draws them for every client
at ``rate_hz``.

viser listens on a private loopback port and is reached only through the service at /viewer/
(server.routers.viewer: ticket, Origin, message size). Each browser gets its own scene and its
own controls: one client's toggles never change another's view, nor what the service computes.

Kinematics: the frame tree of the published subject on the exoskeleton as built
(:func:`tawe_lab.sim.device_params`), at q = [y (the WKI's wrist angles), q_exo (the encoders)];
in simulation the true tree of the run's subject at its true angles is drawn too (grey). W1
identified = A1 ⊗ (d_a,1, ξ_a,1) from the WKI's estimate; W1 true = the true tree's
``arm_base_dev``. Lengths in metres, the world is the forearm IMU A1.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.body_meshes import Mesh, box, forearm, hand, placed
from tawe_engine.geometry import quat_mul, quat_normalize
from tawe_engine.kinematics.tawe_chain import build_tawe_tree
from tawe_engine.kinematics.tree import TreeData, TreeModel, tree_kinematics
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.states import EngineState
from tawe_engine.telemetry import TELEMETRY
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import build_simulation, device_params

__all__ = ["MAX_CLIENTS", "LiveViewer"]
log = logging.getLogger(__name__)

Array = NDArray[np.float64]
ARM = ("arm_imu1", "arm_base_dev", "arm_dev_flex", "arm_imu2", "hand_com")
EXO = ("exo_imu1", "exo_med", "exo_pan", "exo_link12", "exo_link23", "exo_link34", "exo_link45", "exo_attach", "exo_imu2")
SL = TELEMETRY.slices
FRAMES = ("arm_imu1", "arm_base_dev", "arm_imu2", "exo_imu2")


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
                    h = self.scene.add_cylinder(
                        f"{self.name}/{k}", radius=self.radius, height=length, color=self.color, **NO_SHADOWS
                    )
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


SKIN = (224, 172, 138)
# no shadow maps: without a GPU (software WebGL) they are most of a frame's cost, and the view's
# depth reads from the shading alone
NO_SHADOWS: dict[str, Any] = {"cast_shadow": False, "receive_shadow": False}
HAND_FRAME = "arm_dev_flex"  # the hand's frame: origin at the wrist centre, turned by the wrist angles
SERVO_M = (0.0285, 0.0465, 0.034)  # a Dynamixel XM430's case (m)


@dataclass
class _Body:
    """The meshes every client's scene is given (server.body_meshes), from the device tree at
    rest: the forearm in the world, the hand in HAND_FRAME, and the exoskeleton's parts in their
    frames as (frame, mesh, colour): the two servos at the first two joints, the cuffs on the
    forearm and the hand."""

    forearm: Mesh
    hand: Mesh
    exo_parts: list[tuple[str, Mesh, tuple[int, int, int]]]

    @classmethod
    def at_rest(cls, pose: _Pose) -> _Body:
        d, ix = pose.data, pose.tree.index
        wrist = d.p[ix[HAND_FRAME]]
        com_local = d.R[ix[HAND_FRAME]].T @ (d.p[ix["hand_com"]] - wrist)
        servo, dark = box(*SERVO_M), (40, 40, 46)
        cuff, light = box(0.07, 0.05, 0.004), (120, 160, 210)
        return cls(
            forearm=forearm(wrist.copy()),
            hand=hand(com_local),
            exo_parts=[
                # servo 1 on the base under the first (pan, z) joint, servo 2 on the pan stage
                # beside the second (x) joint, each case against its joint's axis
                ("exo_med", placed(servo, np.eye(3), (0.0, 0.0, -0.5 * SERVO_M[2] - 0.002)), dark),
                ("exo_pan", placed(servo, np.eye(3), (-0.5 * SERVO_M[0] - 0.002, 0.0, 0.0)), dark),
                ("exo_imu1", cuff, light),
                ("exo_attach", box(0.05, 0.04, 0.004), light),
            ],
        )


MAX_CLIENTS = 8  # browsers on the 3D view at once (each gets its own scene: bounded work)


@dataclass
class _Drawn:
    """What one tick computed, shared by every client: the device tree's poses, the identified
    and true W1 (position (3,), [w,x,y,z] (4,)) when known, the true tree's poses, a status line."""

    pose: _Pose
    w1_id: tuple[Array, Array] | None
    truth: _Pose | None
    w1_true: tuple[Array, Array] | None
    status: str


class _ClientView:
    """One browser's scene and controls (viser's per-client API)."""

    def __init__(self, client: Any, eye: Array, centre: Array, body: _Body) -> None:
        self.client = client
        client.camera.fov = np.radians(50.0)
        client.camera.position = tuple(eye)
        client.camera.look_at = tuple(centre)
        g, sc = client.gui, client.scene
        sc.set_up_direction("+z")
        # the cheapest lighting that still shows depth: the default lights without their shadow
        # maps and no environment map (an HDRI lookup per pixel): without a GPU the browser
        # renders the scene in software on the CPU the engine and the page also need
        sc.configure_default_lights(True, cast_shadow=False)
        sc.configure_environment_map(None)
        self.show_arm = g.add_checkbox("forearm and hand", True)
        self.show_exo = g.add_checkbox("exoskeleton", True)
        self.show_frames = g.add_checkbox("frames (A1, W1, A2, E2)", True)
        self.show_truth = g.add_checkbox("simulation: true kinematics", True)
        self.status = g.add_markdown("no active run")
        self.body = body
        v, f = body.forearm
        self.forearm = sc.add_mesh_simple("/body/forearm", v, f, color=SKIN, **NO_SHADOWS)
        v, f = body.hand
        self.hand = sc.add_mesh_simple("/body/hand", v, f, color=SKIN, **NO_SHADOWS)
        self.hand_true = sc.add_mesh_simple("/truth/hand", v, f, color=(200, 200, 200), opacity=0.35, **NO_SHADOWS)
        self.exo = _Links(sc, "/exo", EXO, (25, 118, 210), 0.005)
        self.exo_parts = [
            (name, sc.add_mesh_simple(f"/exo_parts/{name}_{k}", *mesh, color=colour, **NO_SHADOWS))
            for k, (name, mesh, colour) in enumerate(body.exo_parts)
        ]
        self.arm_true = _Links(sc, "/truth/arm", ARM, (190, 190, 190), 0.003)
        self.frames = {n: sc.add_frame(f"/frames/{n}", axes_length=0.025, axes_radius=0.0015) for n in FRAMES}
        self.w1_id = sc.add_frame("/frames/W1_identified", axes_length=0.035, axes_radius=0.002)
        self.w1_true = sc.add_frame("/truth/W1_true", axes_length=0.035, axes_radius=0.001)

    def draw(self, f: _Drawn) -> None:
        d = f.pose.data
        with self.client.atomic():
            self.exo.visible = self.show_exo.value
            self.exo.update(f.pose)
            self.forearm.visible = self.hand.visible = self.show_arm.value
            i = f.pose.tree.index[HAND_FRAME]
            self.hand.position, self.hand.wxyz = d.p[i], d.quat[i]
            for name, h in self.exo_parts:
                j = f.pose.tree.index[name]
                h.position, h.wxyz = d.p[j], d.quat[j]
                h.visible = self.show_exo.value
            for n, fr in self.frames.items():
                i = f.pose.tree.index[n]
                fr.position, fr.wxyz = d.p[i], d.quat[i]
                fr.visible = self.show_frames.value
            if f.w1_id is not None:
                self.w1_id.position, self.w1_id.wxyz = f.w1_id
            self.w1_id.visible = f.w1_id is not None and self.show_frames.value
            if f.truth is not None and f.w1_true is not None:
                self.w1_true.position, self.w1_true.wxyz = f.w1_true
                self.arm_true.visible = self.w1_true.visible = self.hand_true.visible = self.show_truth.value
                self.arm_true.update(f.truth)
                k = f.truth.tree.index[HAND_FRAME]
                self.hand_true.position, self.hand_true.wxyz = f.truth.data.p[k], f.truth.data.quat[k]
            else:
                self.w1_true.visible = self.hand_true.visible = False
        self.status.content = f.status


class LiveViewer:
    """``start()`` / ``stop()``; ``source()`` returns (row (width,) or None, scenario or None).
    ``port``: the loopback port viser binds (0: a free one; ``self.port`` says which after
    ``start()``)."""

    def __init__(self, source: Any, *, port: int = 0, host: str = "127.0.0.1", rate_hz: float = 30.0) -> None:
        self.port = port
        self.host = host
        self.source = source
        self.period = 1.0 / rate_hz
        self.frames_drawn = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._scenario_key: str | None = None
        self._true: _Pose | None = None
        self._clients: dict[int, _ClientView] = {}
        self._lock = threading.Lock()

    def start(self) -> None:
        import viser

        # viser prints its own (private) address on stdout: browsers use /viewer/, so say that instead
        with contextlib.redirect_stdout(io.StringIO()):
            self.server = srv = viser.ViserServer(host=self.host, port=self.port, verbose=False)
        self.port = srv.get_port()
        log.info("3D view: viser on %s:%d (private), reached through /viewer/", self.host, self.port)
        self.pose = _Pose(build_tawe_tree(device_params(parse_scenario({}))))
        # the camera starts on the model: it looks at the centre of the arm and the linkage at
        # rest (~0.17 m across) from ~0.27 m, a 50° field of view, slightly from above and the side
        rest = self.pose.at(np.zeros(self.pose.tree.n_q))
        body = _Body.at_rest(self.pose)
        # what a browser sees before (and between) runs: the device at rest
        rest_pose = _Pose(self.pose.tree)
        rest_pose.at(np.zeros(self.pose.tree.n_q))
        at_rest = _Drawn(rest_pose, None, None, None, "no active run: the device at rest")
        pts = rest.p[[self.pose.tree.index[n] for n in ARM + EXO]]
        centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        eye = centre + np.array([0.16, -0.19, 0.11])

        @srv.on_client_connect
        def _(client: Any) -> None:
            view = _ClientView(client, eye, centre, body)
            view.draw(at_rest)
            with self._lock:  # drawn from the next tick on
                self._clients[client.client_id] = view

        @srv.on_client_disconnect
        def _(client: Any) -> None:
            with self._lock:
                self._clients.pop(client.client_id, None)

        self._thread = threading.Thread(target=self._loop, name="tawe-viewer", daemon=True)
        self._thread.start()

    @property
    def clients(self) -> int:
        with self._lock:
            return len(self._clients)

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
                drawn = self._compute(row, scenario) if row is not None else None
                if drawn is not None:
                    with self._lock:
                        views = list(self._clients.values())
                    for v in views:
                        v.draw(drawn)
                    self.frames_drawn += 1
            except Exception as err:  # the view must never take the service down
                log.warning("3D view: %s", err)
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                nxt = time.monotonic()

    def _compute(self, row: Array, scenario: dict[str, Any] | None) -> _Drawn | None:
        y = row[SL["rho_rad"]]
        enc = row[SL["encoders_rad"]]
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(enc))):
            return None
        d = self.pose.at(np.concatenate([y, enc]))
        w1_id = None
        xi = row[SL["wki_xi_a1"]]
        da1 = row[SL["wki_d_a1_m"]]
        if np.all(np.isfinite(xi)) and np.all(np.isfinite(da1)):
            i0 = self.pose.tree.index["arm_imu1"]
            w1_id = (d.p[i0] + d.R[i0] @ da1, quat_mul(d.quat[i0], quat_normalize(xi)))
        truth = self._truth(scenario)
        qt = np.concatenate([row[SL["sim_rho_true_rad"]], row[SL["sim_q_exo_rad"]]])
        w1_true = None
        if truth is not None and np.all(np.isfinite(qt)):
            dt = truth.at(qt)
            i = truth.tree.index["arm_base_dev"]
            w1_true = (dt.p[i].copy(), dt.quat[i].copy())
        else:
            truth = None
        state = EngineState(int(row[SL["engine_state"]][0])).name.lower()
        return _Drawn(self.pose, w1_id, truth, w1_true, f"engine {state} · cycle {int(row[SL['cycle']][0])}")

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
