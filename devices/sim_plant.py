"""The simulated human + TAWE plant as a device: a sensor source and a servo sink sharing one
constrained multibody plant (tawe_engine.dynamics.plant), for the sim and headless modes.

Sensors, sampled at the start of each cycle from the plant state:
- six 12-bit absolute encoders on the exoskeleton joints: q_exo + N(0, σ_enc), quantized to
  2π/4096 rad;
- one IMU on the exoskeleton base (E1, on the forearm; sec. 6.1.1): gyro = Rᵀω + N(0, σ_g),
  accelerometer = Rᵀ(a − g) + N(0, σ_a) (the quasi-static specific force of the base);
- servo current = τ / k_t of the torque the servos actually apply (XM430-W350 torque constant,
  see docs/architecture.md): in current mode the command saturated at ``current_limit_a``, in
  position mode the servo loop's clipped output; plus the current sensor's noise
  (``current_sigma_a``, from its own generator ``current_rng``) and quantized to the XM430's
  2.69 mA; NaN while torque is off. A joint driven against a stop therefore reads its full
  current, and the current limit can trip in simulation.

Servos: torque commands are held over the next cycle (zero-order hold); with torque off the
exoskeleton is worn but unpowered (zero torque). In position mode (``servo_mode="position"``,
the XM430's current-based position mode) the goal angle is held and each plant step applies the
servo's position loop as the emulator models it (devices/dxl/control_table.py: a horn PD whose
current is clipped to ``current_limit_a``). :meth:`SimulatedTawe.advance` steps the plant
``plant_steps_per_cycle`` times (1 kHz under a 250 Hz cycle). Noise is drawn from a seeded
generator in a fixed order, so runs are reproducible.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import NDArray

from devices.dxl.control_table import CURRENT_UNIT_A, POSITION_KD_NMS_RAD, POSITION_KP_NM_RAD
from tawe_engine.dynamics.plant import Excitation, TawePlant
from tawe_engine.errors import DeviceFault
from tawe_engine.io import DeviceState, Lifecycle, SensorFrame

__all__ = ["ENCODER_LSB_RAD", "XM430_TORQUE_CONSTANT_NM_A", "SimSensors", "SimServos", "SimulatedTawe"]

Array = NDArray[np.float64]
ENCODER_LSB_RAD = 2.0 * math.pi / 4096.0
# XM430-W350 at 12 V: stall torque 4.1 N·m at 2.3 A (ROBOTIS e-manual) -> ≈ 1.78 N·m/A, linear model
XM430_TORQUE_CONSTANT_NM_A = 4.1 / 2.3


@nb.njit(cache=True)
def _measure(
    q: Array, R: Array, w: Array, av: Array, g: Array, nz: Array, enc_sigma: float, gyro_sigma: float, accel_sigma: float,
    enc: Array, gyro: Array, acc: Array,
) -> None:  # fmt: skip
    """The sensor model of the module docstring, in one kernel (it runs every cycle): q (8,) the
    plant's coordinates (exoskeleton joints at 2:8), R (3, 3), w, av (3,) of the IMU frame in the
    world, g (3,) gravity, nz (12,) standard normal draws [encoders, gyro, accelerometer]."""
    for k in range(6):
        enc[k] = np.round((nz[k] * enc_sigma + q[2 + k]) / ENCODER_LSB_RAD) * ENCODER_LSB_RAD
    for r in range(3):
        sg = 0.0
        sa = 0.0
        for c in range(3):
            sg += R[c, r] * w[c]
            sa += R[c, r] * (av[c] - g[c])
        gyro[r] = sg + gyro_sigma * nz[6 + r]
        acc[r] = sa + accel_sigma * nz[9 + r]


class SimulatedTawe:
    """Owns the plant; ``sensors`` and ``servos`` are its two device faces."""

    def __init__(
        self,
        plant: TawePlant,
        excitation: Excitation,
        *,
        plant_steps_per_cycle: int,
        rng: np.random.Generator,
        encoder_sigma_rad: float = ENCODER_LSB_RAD,
        gyro_sigma_rad_s: float = 0.01,
        accel_sigma_m_s2: float = 0.05,
        servo_mode: str = "current",
        current_limit_a: tuple[float, float] = (1.0, 1.0),
        current_sigma_a: float = 0.0,
        current_rng: np.random.Generator | None = None,
    ) -> None:
        if servo_mode not in ("current", "position"):
            raise DeviceFault(f"servo mode must be current or position, not {servo_mode!r}")
        self.servo_mode = servo_mode
        self.current_limit_a = np.asarray(current_limit_a, dtype=float)
        self._torque_limit = self.current_limit_a * XM430_TORQUE_CONSTANT_NM_A
        self._torque_floor = -self._torque_limit
        self.current_sigma = current_sigma_a
        self.current_rng = current_rng or np.random.default_rng(0)
        self.applied = np.zeros(2)  # the torque the servos apply now (N·m)
        self._current_noise = np.zeros(2)
        self.plant = plant
        self.excitation = excitation
        self.sub = plant_steps_per_cycle
        self.rng = rng
        self.encoder_sigma = encoder_sigma_rad
        self.gyro_sigma = gyro_sigma_rad_s
        self.accel_sigma = accel_sigma_m_s2
        self.sensors = SimSensors(self)
        self.servos = SimServos(self)
        self._i_imu = plant.tree.index["exo_imu1"]
        self._g = np.array([0.0, 0.0, -plant.params.g])
        self._seq = 0
        self._noise = np.zeros(12)  # encoders (6), gyro (3), accelerometer (3), drawn in one call
        self._hold: tuple[Array, float, float] | None = None

    def hold_wrist(self, rho_rad: Array | None, *, stiffness_nm_rad: float = 300.0, damping_nms_rad: float = 3.0) -> None:
        """Fault injection: hold the wrist at ``rho_rad`` (2,) — a jammed joint, a subject who
        braces, a hard stop — by a stiff spring-damper on the wrist coordinates, applied at every
        plant step; None releases it. Whatever the servos then push against shows in their
        current."""
        self._hold = None if rho_rad is None else (np.asarray(rho_rad, dtype=float).copy(), stiffness_nm_rad, damping_nms_rad)

    def _hold_torque(self) -> None:
        if self._hold is not None:
            at, k, d = self._hold
            pl = self.plant
            pl.set_inputs(u_wrist=-k * (pl.q[:2] - at) - d * pl.qd[:2])

    def _set_servo_torque(self, active: bool) -> None:
        """The torque the servos apply for the next plant step(s), into :attr:`applied`: zero with
        torque off; in position mode the servo's current-limited PD on the present state; in
        current mode the held command saturated at the servo's Current Limit."""
        pl, u = self.plant, self.applied
        if not active:
            u[:] = 0.0
        elif self.servo_mode == "position":
            np.subtract(self.servos.goal, pl.q[2:4], out=u)
            u *= POSITION_KP_NM_RAD
            u -= POSITION_KD_NMS_RAD * pl.qd[2:4]
            np.clip(u, self._torque_floor, self._torque_limit, out=u)
        else:
            np.clip(self.servos.torque, self._torque_floor, self._torque_limit, out=u)
        pl.set_inputs(u_act=u)

    def advance(self) -> None:
        """One cycle of plant time with the held servo command."""
        active = self.servos.state is DeviceState.ACTIVE
        pl = self.plant
        if self._hold is None and not (active and self.servo_mode == "position"):
            # the torque is constant over the cycle, and the next sample evaluates the plant at
            # this final state with it: all steps and that evaluation in one compiled call
            self._set_servo_torque(active)
            pl.step(self.sub, evaluate_end=True)
            return
        for k in range(self.sub):  # the servo's loop (or the injected hold) acts at every plant step
            self._set_servo_torque(active)
            self._hold_torque()
            pl.step(1, evaluate_end=k == self.sub - 1)

    def truth(self, out: dict[str, Array]) -> None:
        """Fill the simulation-only telemetry: true ρ, the intended voluntary ρ, tremor torque."""
        pl = self.plant
        out["sim_rho_true_rad"][:] = pl.q[:2]
        out["sim_rho_intended_rad"][:] = pl.user_reference  # from the last evaluation (this cycle's sample)
        out["sim_u_tremor_nm"][:] = pl.tremor_torque
        out["sim_u_user_nm"][:] = pl.user_torque
        out["sim_q_exo_rad"][:] = pl.q[2:8]
        out["sim_constraint_residual"][:] = np.abs(pl.constraint_residual).max()

    def _sample(self, frame: SensorFrame) -> None:
        pl = self.plant
        pl.evaluate()
        d = pl.data
        nz = self._noise
        self.rng.standard_normal(out=nz)
        i = self._i_imu
        _measure(
            pl.q, d.R[i], d.w[i], d.av[i], self._g, nz, self.encoder_sigma, self.gyro_sigma, self.accel_sigma,
            frame.encoders_rad, frame.gyro_rad_s, frame.accel_m_s2,
        )  # fmt: skip
        if self.servos.state is DeviceState.ACTIVE:
            cur, a, nz, sigma = frame.servo_current_a, self.applied, self._current_noise, self.current_sigma
            if sigma > 0.0:
                self.current_rng.standard_normal(out=nz)
            for k in range(2):  # two scalars: cheaper in Python than six array calls (it runs every cycle)
                c = float(a[k]) / XM430_TORQUE_CONSTANT_NM_A + (sigma * float(nz[k]) if sigma > 0.0 else 0.0)
                cur[k] = round(c / CURRENT_UNIT_A) * CURRENT_UNIT_A
        else:
            frame.servo_current_a[:] = np.nan
        frame.seq = self._seq
        frame.t_s = pl.t
        frame.hw_error = 0
        frame.valid = True
        self._seq += 1


class SimSensors(Lifecycle):
    """The sensor board face of the simulated plant (read-only device)."""

    def __init__(self, owner: SimulatedTawe) -> None:
        super().__init__("sim sensors")
        self._owner = owner

    def configure(self) -> None:
        self._to(DeviceState.INACTIVE)

    def activate(self) -> None:
        self._to(DeviceState.ACTIVE)

    def deactivate(self) -> None:
        self._to(DeviceState.INACTIVE)

    def close(self) -> None:
        self._to(DeviceState.UNCONFIGURED)

    def read(self, frame: SensorFrame) -> bool:
        if self.state is DeviceState.UNCONFIGURED:
            return False
        self._owner._sample(frame)
        return True


class SimServos(Lifecycle):
    """The two servos of the simulated plant: torque only while ACTIVE."""

    def __init__(self, owner: SimulatedTawe) -> None:
        super().__init__("sim servos")
        self._owner = owner
        self.torque = np.zeros(2)
        self.goal = np.zeros(2)

    def configure(self) -> None:
        self._to(DeviceState.INACTIVE)

    def activate(self) -> None:
        self.torque[:] = 0.0
        self.goal[:] = self._owner.plant.q[2:4]  # torque on without a jump (as the XM430 does)
        self._to(DeviceState.ACTIVE)

    def deactivate(self) -> None:
        self.torque[:] = 0.0
        self._to(DeviceState.INACTIVE)

    def close(self) -> None:
        self.torque[:] = 0.0
        self._to(DeviceState.UNCONFIGURED)

    def write(self, torque_nm: Array) -> None:
        self.require_active("torque write")
        if self._owner.servo_mode != "current":
            raise DeviceFault("sim servos are in position mode: torque write refused")
        if not np.all(np.isfinite(torque_nm)):
            raise DeviceFault("sim servos: a non-finite torque is refused")
        self.torque[:] = torque_nm

    def write_position(self, q_rad: Array) -> None:
        self.require_active("position write")
        if self._owner.servo_mode != "position":
            raise DeviceFault("sim servos are in current mode: position write refused")
        if not np.all(np.isfinite(q_rad)):
            raise DeviceFault("sim servos: a non-finite goal position is refused")
        self.goal[:] = q_rad
