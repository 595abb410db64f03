"""The XM430 control table (Protocol 2.0 firmware) and its units.

Source: ROBOTIS e-Manual, XM430-W350 / XM430-W210 "Control Table" (emanual.robotis.com/docs/en/
dxl/x/xm430-w350/, §2 Control Table of EEPROM and RAM area, and §2.4 for each item's unit and
range). Only the items the lab uses are listed; each is (address, size in bytes).

Units (e-Manual §2.4): position 4096 pulses per revolution (0.088°/pulse, 2048 = centre);
velocity 0.229 rev/min per unit; current 2.69 mA per unit (Goal/Present Current, Current Limit);
input voltage 0.1 V; temperature 1 °C; Bus Watchdog 20 ms per unit (1…127, 0 = off; the servo
sets it to −1 and stops when it expires); Return Delay Time 2 µs per unit.

Torque–current model (documented assumption, calibrate per servo): τ = k_t · I with
k_t = 1.78 N·m/A for the XM430-W350 (stall 4.1 N·m at 2.3 A at 12 V) and 1.30 N·m/A for the
W210 (3.0 N·m at 2.3 A at 12 V), the stall-torque / stall-current ratio of the e-Manual's
specifications. Friction and the no-load current are not modelled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

__all__ = [
    "CURRENT_UNIT_A",
    "HW_ERROR_BITS",
    "MODELS",
    "POSITION_KD_NMS_RAD",
    "POSITION_KP_NM_RAD",
    "POSITION_UNIT_RAD",
    "VELOCITY_UNIT_RAD_S",
    "WATCHDOG_UNIT_S",
    "Item",
    "OperatingMode",
    "ServoModel",
    "decode_hw_error",
]


class Item:
    """(address, size) of the control-table items used here."""

    MODEL_NUMBER = (0, 2)
    FIRMWARE_VERSION = (6, 1)
    ID = (7, 1)
    BAUD_RATE = (8, 1)
    RETURN_DELAY_TIME = (9, 1)
    DRIVE_MODE = (10, 1)
    OPERATING_MODE = (11, 1)
    TEMPERATURE_LIMIT = (31, 1)
    CURRENT_LIMIT = (38, 2)
    MAX_POSITION_LIMIT = (48, 4)
    MIN_POSITION_LIMIT = (52, 4)
    SHUTDOWN = (63, 1)
    TORQUE_ENABLE = (64, 1)
    LED = (65, 1)
    HARDWARE_ERROR_STATUS = (70, 1)
    BUS_WATCHDOG = (98, 1)
    GOAL_CURRENT = (102, 2)
    GOAL_POSITION = (116, 4)
    PRESENT_CURRENT = (126, 2)
    PRESENT_VELOCITY = (128, 4)
    PRESENT_POSITION = (132, 4)
    PRESENT_INPUT_VOLTAGE = (144, 2)
    PRESENT_TEMPERATURE = (146, 1)


# Present current, velocity and position are contiguous: one sync read of 10 bytes from 126.
FEEDBACK_START, FEEDBACK_LEN = 126, 10
EEPROM_END = 64  # addresses below TORQUE_ENABLE may be written only with torque off
TABLE_SIZE = 147


class OperatingMode(IntEnum):
    """Operating Mode (11), e-Manual §2.4.5 — the ones the lab uses."""

    CURRENT = 0
    POSITION = 3
    CURRENT_BASED_POSITION = 5


BAUD_RATES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000, 7: 4_500_000}

POSITION_UNIT_RAD = 2.0 * math.pi / 4096.0
POSITION_CENTRE = 2048
VELOCITY_UNIT_RAD_S = 0.229 * 2.0 * math.pi / 60.0
CURRENT_UNIT_A = 2.69e-3
VOLTAGE_UNIT_V = 0.1
WATCHDOG_UNIT_S = 0.020

# The position modes as seen from the horn: an equivalent PD (N·m/rad, N·m·s/rad) whose output
# current is limited by Current Limit — a model of the firmware's position loop with its default
# gains, not the firmware's own gain units. The emulator and the simulated servos both use it.
POSITION_KP_NM_RAD = 8.0
POSITION_KD_NMS_RAD = 0.3

# Hardware Error Status (70), e-Manual §2.4.27: bit -> meaning
HW_ERROR_BITS = {
    0: "input voltage error",
    2: "overheating error",
    3: "motor encoder error",
    4: "electrical shock error",
    5: "overload error",
}


@dataclass(frozen=True)
class ServoModel:
    name: str
    model_number: int
    torque_constant_nm_per_a: float
    current_limit_max: int  # Current Limit (38) range, units of 2.69 mA


MODELS = {
    1020: ServoModel("XM430-W350", 1020, 4.1 / 2.3, 1193),
    1030: ServoModel("XM430-W210", 1030, 3.0 / 2.3, 1193),
}


def decode_hw_error(bits: int) -> list[str]:
    """The set bits of Hardware Error Status as their e-Manual names (unknown bits named too)."""
    out = [HW_ERROR_BITS.get(b, f"bit {b}") for b in range(8) if bits >> b & 1]
    return out


def to_signed(value: int, size: int) -> int:
    """Two's complement of a little-endian unsigned control-table value of ``size`` bytes."""
    bits = 8 * size
    return value - (1 << bits) if value >= 1 << (bits - 1) else value
