"""Enumerations of the ODrive CANSimple protocol (firmware 0.6).

Values and names are the firmware's, as in the official odrive-cansimple-0.6.10.dbc and
ODrive's `odrive.enums`; the project DBC's VAL_ tables carry the same names so that
`cantools decode` prints them (tests/test_codec.py checks the two agree, and
tests/test_dbc_official.py that both agree with the official DBC). The Reboot `Action`
names are lower case in the official DBC ("reboot"); RebootAction keeps Python's upper case.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag

__all__ = [
    "AxisError",
    "AxisState",
    "ControlMode",
    "InputMode",
    "ODriveError",
    "ProcedureResult",
    "RebootAction",
    "error_names",
]


class AxisState(IntEnum):
    """`Axis_State` of the heartbeat and `Axis_Requested_State` of Set_Axis_State."""

    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    SENSORLESS_CONTROL = 5
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8
    LOCKIN_SPIN = 9
    ENCODER_DIR_FIND = 10
    HOMING = 11
    ENCODER_HALL_POLARITY_CALIBRATION = 12
    ENCODER_HALL_PHASE_CALIBRATION = 13
    ANTICOGGING_CALIBRATION = 14


class ControlMode(IntEnum):
    """`Control_Mode` of Set_Controller_Mode."""

    VOLTAGE_CONTROL = 0
    TORQUE_CONTROL = 1
    VELOCITY_CONTROL = 2
    POSITION_CONTROL = 3


class InputMode(IntEnum):
    """`Input_Mode` of Set_Controller_Mode."""

    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2
    POS_FILTER = 3
    MIX_CHANNELS = 4
    TRAP_TRAJ = 5
    TORQUE_RAMP = 6
    MIRROR = 7
    TUNING = 8


class ProcedureResult(IntEnum):
    """`Procedure_Result` of the heartbeat: outcome of the last state request/procedure."""

    SUCCESS = 0
    BUSY = 1
    CANCELLED = 2
    DISARMED = 3
    NO_RESPONSE = 4
    POLE_PAIR_CPR_MISMATCH = 5
    PHASE_RESISTANCE_OUT_OF_RANGE = 6
    PHASE_INDUCTANCE_OUT_OF_RANGE = 7
    UNBALANCED_PHASES = 8
    INVALID_MOTOR_TYPE = 9
    ILLEGAL_HALL_STATE = 10
    TIMEOUT = 11
    HOMING_WITHOUT_ENDSTOP = 12
    INVALID_STATE = 13
    NOT_CALIBRATED = 14
    NOT_CONVERGING = 15


class RebootAction(IntEnum):
    """`Action` byte of the Reboot message."""

    REBOOT = 0
    SAVE_CONFIGURATION = 1
    ERASE_CONFIGURATION = 2
    ENTER_DFU_MODE = 3


class AxisError(IntFlag):
    """ODriveError bits (firmware 0.6): heartbeat `Axis_Error`, Get_Error `Active_Errors`
    and `Disarm_Reason`."""

    NONE = 0
    INITIALIZING = 0x1
    SYSTEM_LEVEL = 0x2
    TIMING_ERROR = 0x4
    MISSING_ESTIMATE = 0x8
    BAD_CONFIG = 0x10
    DRV_FAULT = 0x20
    MISSING_INPUT = 0x40
    DC_BUS_OVER_VOLTAGE = 0x100
    DC_BUS_UNDER_VOLTAGE = 0x200
    DC_BUS_OVER_CURRENT = 0x400
    DC_BUS_OVER_REGEN_CURRENT = 0x800
    CURRENT_LIMIT_VIOLATION = 0x1000
    MOTOR_OVER_TEMP = 0x2000
    INVERTER_OVER_TEMP = 0x4000
    VELOCITY_LIMIT_VIOLATION = 0x8000
    POSITION_LIMIT_VIOLATION = 0x10000
    WATCHDOG_TIMER_EXPIRED = 0x1000000
    ESTOP_REQUESTED = 0x2000000
    SPINOUT_DETECTED = 0x4000000
    BRAKE_RESISTOR_DISARMED = 0x8000000
    THERMISTOR_DISCONNECTED = 0x10000000
    CALIBRATION_ERROR = 0x40000000


# The firmware's (and odrive.enums') name for the same bit set.
ODriveError = AxisError


_ERROR_BITS: tuple[tuple[int, str], ...] = tuple(
    (int(e), str(e.name)) for e in AxisError if int(e) != 0
)


def error_names(bits: int) -> list[str]:
    """Readable names of the set bits of an ODriveError word, lowest bit first.

    Bits the firmware table does not name come out as hex strings, e.g. "0x80", one per bit,
    so that nothing reported by a drive is silently dropped.
    """
    bits = int(bits) & 0xFFFFFFFF
    names: list[str] = []
    known = 0
    for value, name in _ERROR_BITS:
        if bits & value:
            names.append(name)
            known |= value
    rest = bits & ~known
    bit = 1
    while rest:
        if rest & bit:
            names.append(f"0x{bit:x}")
            rest &= ~bit
        bit <<= 1
    names_sorted = sorted(names, key=_bit_of)
    return names_sorted


def _bit_of(name: str) -> int:
    if name.startswith("0x"):
        return int(name, 16)
    return int(AxisError[name])
