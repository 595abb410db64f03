"""The emulated exoskeleton rig: the simulated human + TAWE plant in real time behind byte-level
device emulators, so the engine's hardware mode runs end to end with the real drivers.

One spawned process owns the plant (a scenario's subject, tremor and voluntary motion, stepped
at its rate against the wall clock), the XM430 bus emulator whose two servos drive exoskeleton
joints 1 and 2 (each servo's current — Goal Current, or its current-limited position PD — times
k_t is the joint torque; present position and velocity are the joint's), and the sensor-board
emulator streaming the six joint encoders and the IMU at 250 Hz from the same plant (sampled with
the scenario's sensor noise). Faults come in over the control pipe (``FaultCommand``: the bus
emulator's, plus ``unplug``, which closes the servo pty mid-run, and ``stall_board`` /
``resume_board``, which stop and restart the board's stream). At stop the rig returns its truth trace at 250 Hz: t, the true and
intended wrist angles, servo joint angles, tremor torque, servo torques.
"""

from __future__ import annotations

import os
import select
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from devices.dxl.control_table import MODELS
from devices.dxl.emulator import EmulatedServo, FaultCommand, ServoBusEmulator, hold_reply
from devices.dxl.protocol import PacketParser
from devices.emulate import hardware_like_scheduling
from devices.pty import open_pty
from devices.sensor_board import EncoderCalibration, encode_frame
from devices.sensor_emulator import frame_from_si
from devices.sim_plant import SimulatedTawe
from tawe_engine.io import SensorFrame
from tawe_engine.runtime.processes import process_context
from tawe_engine.runtime.scheduling import raise_priority
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import build_simulation

__all__ = ["Rig", "RigCoupling", "emulated_rig"]

TRACE = ("t_s", "rho_true_rad", "rho_intended_rad", "q_servo_rad", "u_tremor_nm", "u_servo_nm")


class RigCoupling:
    """Steps the plant to the bus's time and puts the servos on exoskeleton joints 1-2."""

    def __init__(self, sim: Any, t0: float) -> None:
        self.sim = sim
        sc = sim.scenario
        self.dev = SimulatedTawe(
            sim.plant, sim.excitation, plant_steps_per_cycle=1, rng=sim.noise_rng,
            encoder_sigma_rad=sim.encoder_sigma, gyro_sigma_rad_s=sim.gyro_sigma, accel_sigma_m_s2=sim.accel_sigma,
        )  # fmt: skip
        self.plant = sim.plant
        self.dt = 1.0 / sc.run.plant_rate_hz
        self.t0 = t0
        self.u = np.zeros(2)
        self.servos: list[EmulatedServo] = []

    def exchange(self, t: float, servos: list[EmulatedServo]) -> None:
        self.servos = servos
        pl = self.plant
        target = t - self.t0
        while pl.t + self.dt <= target + 1e-12:
            for k, s in enumerate(servos[:2]):
                s.q_rad = float(pl.q[2 + k])
                s.qd_rad_s = float(pl.qd[2 + k])
                self.u[k] = MODELS[s.model_number].torque_constant_nm_per_a * s.command_current()
            pl.set_inputs(u_act=self.u)
            pl.step(1)
        for k, s in enumerate(servos[:2]):
            s.q_rad = float(pl.q[2 + k])
            s.qd_rad_s = float(pl.qd[2 + k])


def _rig_main(conn: Connection, scenario: dict[str, Any]) -> None:
    # The rig stands in for hardware that never waits for a scheduler: the first core (the engine's
    # worker takes the last), SCHED_FIFO below the worker and its relay where permitted, else
    # niceness -15 (devices.emulate.hardware_like_scheduling)
    if not hardware_like_scheduling().realtime:
        raise_priority(-15)
    sim = build_simulation(parse_scenario(scenario))
    servo_m, servo_s, servo_path = open_pty()
    board_m, board_s, board_path = open_pty()
    t0 = time.monotonic()
    coupling = RigCoupling(sim, t0)
    bus = ServoBusEmulator([EmulatedServo(1), EmulatedServo(2)], coupling=coupling, wire_baud=1e6)
    bus.t_motion = t0
    cal = EncoderCalibration()
    parser = PacketParser()
    frame = SensorFrame()
    period = 1.0 / 250.0
    k_board = 0
    trace: list[list[float]] = []
    conn.send(("ready", servo_path, board_path, t0))
    servo_open = True
    board_stalled = False
    try:
        while True:
            now = time.monotonic()
            next_board = t0 + k_board * period
            fds: list[Any] = [conn] + ([servo_m] if servo_open else [])
            r = select.select(fds, [], [], max(0.0, min(next_board - now, 0.001)))[0]
            now = time.monotonic()
            if conn in r:
                msg = conn.recv()
                if msg == "stop":
                    break
                if isinstance(msg, FaultCommand):
                    if msg.kind == "unplug":
                        os.close(servo_m)
                        servo_open = False
                    elif msg.kind == "stall_board":  # the board stops sending (frozen firmware, USB hiccup)
                        board_stalled = True
                    elif msg.kind == "resume_board":
                        board_stalled = False
                    else:
                        bus.apply(msg)
                    conn.send(("ok", time.monotonic()))  # when it took effect (the clock is shared)
                continue
            if servo_open and servo_m in r:
                try:
                    data = os.read(servo_m, 4096)
                except OSError:
                    data = b""
                for pkt in parser.feed(data):
                    out = bus.handle(pkt, time.monotonic())
                    if out:
                        hold_reply(bus.response_delay(out), True)
                        os.write(servo_m, b"".join(out))
            bus.advance(now)  # the plant runs on the wall clock whether or not the host talks
            if now >= next_board:
                pl = sim.plant
                coupling.dev._sample(frame)  # noisy, quantized encoders and IMU from the plant
                raw = encode_frame(
                    frame_from_si(k_board, k_board * period, frame.encoders_rad, frame.gyro_rad_s, frame.accel_m_s2, cal)
                )
                try:
                    if not board_stalled:
                        os.write(board_m, raw)
                except BlockingIOError:
                    pass
                trace.append([pl.t, *pl.q[:2], *pl.user_reference, *pl.q[2:4], *pl.tremor_torque, *coupling.u])
                k_board += 1
    finally:
        conn.send(("trace", np.asarray(trace)))
        for fd in ([servo_m] if servo_open else []) + [servo_s, board_m, board_s]:
            try:
                os.close(fd)
            except OSError:
                pass


@dataclass
class Rig:
    servo_port: str
    board_port: str
    conn: Connection
    process: Any
    t0: float  # time.monotonic() at the rig's plant time 0 (the clock is shared by processes)
    trace: dict[str, np.ndarray] | None = None

    def fault(self, cmd: FaultCommand) -> float:
        """Inject a fault; returns the monotonic time at which the rig applied it."""
        self.conn.send(cmd)
        if not self.conn.poll(5.0):
            raise TimeoutError("rig did not acknowledge")
        _, t = self.conn.recv()
        return float(t)

    def stop(self) -> dict[str, np.ndarray]:
        if self.trace is None:
            self.conn.send("stop")
            while self.conn.poll(10.0):
                msg = self.conn.recv()
                if isinstance(msg, tuple) and msg[0] == "trace":
                    a = msg[1]
                    self.trace = {
                        "t_s": a[:, 0], "rho_true_rad": a[:, 1:3], "rho_intended_rad": a[:, 3:5], "q_servo_rad": a[:, 5:7],
                        "u_tremor_nm": a[:, 7:9], "u_servo_nm": a[:, 9:11],
                    }  # fmt: skip
                    break
        return self.trace or {}


@contextmanager
def emulated_rig(scenario: dict[str, Any]) -> Iterator[Rig]:
    ctx = process_context("tawe_lab.rig")
    parent, child = ctx.Pipe()
    p = ctx.Process(target=_rig_main, args=(child, scenario), daemon=True)
    p.start()
    child.close()
    if not parent.poll(60.0):
        p.terminate()
        raise TimeoutError("rig did not start")
    _, servo_path, board_path, t0 = parent.recv()
    rig = Rig(servo_path, board_path, parent, p, t0)
    try:
        yield rig
    finally:
        try:
            rig.stop()
        except (BrokenPipeError, OSError, EOFError):
            pass
        p.join(3.0)
        if p.is_alive():
            p.terminate()
