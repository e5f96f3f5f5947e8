"""Register map of a Robotiq-style stepper gripper, and the bit layout of its bytes.

The gripper exposes two register blocks. Each register holds two bytes, the lower
byte index in the high half (``register k = byte 2k << 8 | byte 2k+1``), as Robotiq's
2F-85/2F-140/Hand-E manuals lay them out. Default (``ROBOTIQ_REGISTER_MAP``):

Output block (master writes, function 0x10), from ``0x03E8``, three registers:

====  ==================  ====================================================
byte  name                content
====  ==================  ====================================================
0     action request      bit 0 rACT (activate), bit 3 rGTO (go to request),
                          bit 4 rATR (automatic release), bit 5 rARD (release dir)
1     reserved
2     reserved
3     rPR position        0 = fully open ... 255 = fully closed
4     rSP speed           0 = slowest ... 255 = fastest
5     rFR force           0 = no force ... 255 = maximum force
====  ==================  ====================================================

Input block (master reads, function 0x04 by default; 0x03 also answers), from
``0x07D0``, three registers:

====  ==================  ====================================================
byte  name                content
====  ==================  ====================================================
0     gripper status      bit 0 gACT, bit 3 gGTO, bits 4-5 gSTA
                          (0 reset, 1 activating, 3 activated), bits 6-7 gOBJ
                          (0 moving, 1 contact opening, 2 contact closing, 3 at
                          requested position without contact)
1     reserved
2     fault status        bits 0-3 gFLT (see ``FAULT_NAMES``), bits 4-7 kFLT
3     gPR echo            the position request the gripper is executing
4     gPO position        measured, same scale as rPR
5     gCU current         motor current, ``current_a_per_count`` per count
====  ==================  ====================================================

A different firmware can move any field to another byte of its block (or the blocks to
other addresses) through config; the bit layout inside the action and status bytes is
the Robotiq one. SI conversions of the byte values live in ``units``, not here.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

from common.errors import ConfigError
from drivers.gripper.framing import READ_FUNCTIONS, READ_INPUT_REGISTERS

ACT_BIT = 0x01
GTO_BIT = 0x08
ATR_BIT = 0x10
ARD_BIT = 0x20
STA_SHIFT = 4
OBJ_SHIFT = 6

FAULT_NAMES: Mapping[int, str] = {
    0x00: "",
    0x05: "action delayed: activation not complete",
    0x07: "activation bit must be set before an action",
    0x08: "maximum operating temperature exceeded",
    0x09: "no communication for at least 1 s",
    0x0A: "supply under minimum voltage",
    0x0B: "automatic release in progress",
    0x0C: "internal fault",
    0x0D: "activation fault",
    0x0E: "overcurrent",
    0x0F: "automatic release completed",
}


class ActivationStatus(enum.IntEnum):
    """gSTA: where activation (homing) stands."""

    RESET = 0
    ACTIVATING = 1
    ACTIVATED = 3


class ObjectStatus(enum.IntEnum):
    """gOBJ: how the last motion ended."""

    MOVING = 0
    CONTACT_OPENING = 1
    CONTACT_CLOSING = 2
    AT_POSITION = 3

    @property
    def contact(self) -> bool:
        """True when the jaws stopped on an object."""
        return self in (ObjectStatus.CONTACT_OPENING, ObjectStatus.CONTACT_CLOSING)


@dataclass(frozen=True)
class RegisterMap:
    """Where the gripper keeps its fields: block addresses and byte indices in a block."""

    output_address: int = 0x03E8
    output_count: int = 3
    input_address: int = 0x07D0
    input_count: int = 3
    read_function: int = READ_INPUT_REGISTERS
    action_byte: int = 0
    position_request_byte: int = 3
    speed_byte: int = 4
    force_byte: int = 5
    status_byte: int = 0
    fault_byte: int = 2
    position_echo_byte: int = 3
    position_byte: int = 4
    current_byte: int = 5

    def __post_init__(self) -> None:
        problem = self.problem()
        if problem:
            raise ValueError(problem)

    def problem(self) -> str:
        """Empty when consistent, otherwise what is wrong."""
        for name in ("output_address", "input_address"):
            if not 0 <= getattr(self, name) <= 0xFFFF:
                return f"{name} must be a 16-bit address"
        if not 1 <= self.output_count <= 16 or not 1 <= self.input_count <= 16:
            return "output_count and input_count must be within 1..16 registers"
        if self.read_function not in READ_FUNCTIONS:
            return "read_function must be 3 (holding) or 4 (input)"
        outs = (self.action_byte, self.position_request_byte, self.speed_byte, self.force_byte)
        ins = (
            self.status_byte,
            self.fault_byte,
            self.position_echo_byte,
            self.position_byte,
            self.current_byte,
        )
        if len(set(outs)) != len(outs) or not all(0 <= b < 2 * self.output_count for b in outs):
            return f"output byte indices must be distinct and < {2 * self.output_count}"
        if len(set(ins)) != len(ins) or not all(0 <= b < 2 * self.input_count for b in ins):
            return f"input byte indices must be distinct and < {2 * self.input_count}"
        return ""


ROBOTIQ_REGISTER_MAP = RegisterMap()


def register_map_from_mapping(data: Mapping[str, Any], file: str, key: str) -> RegisterMap:
    """Build a ``RegisterMap`` from a config table (missing keys keep the Robotiq default)."""
    known = {f.name for f in fields(RegisterMap)}
    values: dict[str, int] = {}
    for name, value in data.items():
        if name not in known:
            raise ConfigError(file, f"{key}.{name}", f"one of {sorted(known)}")
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(file, f"{key}.{name}", "an integer (register address or byte index)")
        values[name] = value
    try:
        return RegisterMap(**values)
    except ValueError as exc:
        raise ConfigError(file, key, str(exc)) from exc


@dataclass(frozen=True)
class ActionRequest:
    """The output block as values: what the master asks for (raw byte scales)."""

    activate: bool
    go_to: bool
    position: int = 0
    speed: int = 0
    force: int = 0
    auto_release: bool = False


@dataclass(frozen=True)
class GripperRegisters:
    """The input block as values: what the gripper reports (raw byte scales)."""

    activated: bool
    go_to: bool
    activation: ActivationStatus
    object_status: ObjectStatus
    fault: int
    position_echo: int
    position: int
    current: int
    controller_fault: int = 0

    @property
    def ready(self) -> bool:
        """True when activation has completed."""
        return self.activated and self.activation is ActivationStatus.ACTIVATED


def _to_registers(block: Sequence[int]) -> tuple[int, ...]:
    return tuple((block[i] << 8) | block[i + 1] for i in range(0, len(block), 2))


def _to_bytes(registers: Sequence[int], count: int) -> list[int]:
    if len(registers) != count:
        raise ValueError(f"expected {count} registers, got {len(registers)}")
    out: list[int] = []
    for r in registers:
        out.extend(((r >> 8) & 0xFF, r & 0xFF))
    return out


def _byte(value: int, what: str) -> int:
    if not 0 <= value <= 0xFF:
        raise ValueError(f"{what} {value} outside 0..255")
    return value


def encode_action(request: ActionRequest, regmap: RegisterMap) -> tuple[int, ...]:
    """Output block registers for ``request``."""
    block = [0] * (2 * regmap.output_count)
    action = (ACT_BIT if request.activate else 0) | (GTO_BIT if request.go_to else 0)
    action |= ATR_BIT if request.auto_release else 0
    block[regmap.action_byte] = action
    block[regmap.position_request_byte] = _byte(request.position, "position")
    block[regmap.speed_byte] = _byte(request.speed, "speed")
    block[regmap.force_byte] = _byte(request.force, "force")
    return _to_registers(block)


def decode_action(registers: Sequence[int], regmap: RegisterMap) -> ActionRequest:
    """``ActionRequest`` from output block registers (ValueError on a wrong count)."""
    block = _to_bytes(registers, regmap.output_count)
    action = block[regmap.action_byte]
    return ActionRequest(
        activate=bool(action & ACT_BIT),
        go_to=bool(action & GTO_BIT),
        position=block[regmap.position_request_byte],
        speed=block[regmap.speed_byte],
        force=block[regmap.force_byte],
        auto_release=bool(action & ATR_BIT),
    )


def encode_status(state: GripperRegisters, regmap: RegisterMap) -> tuple[int, ...]:
    """Input block registers for ``state``."""
    block = [0] * (2 * regmap.input_count)
    status = (ACT_BIT if state.activated else 0) | (GTO_BIT if state.go_to else 0)
    status |= (int(state.activation) << STA_SHIFT) | (int(state.object_status) << OBJ_SHIFT)
    block[regmap.status_byte] = status
    block[regmap.fault_byte] = (_byte(state.controller_fault, "kFLT") << 4 & 0xF0) | (
        state.fault & 0x0F
    )
    block[regmap.position_echo_byte] = _byte(state.position_echo, "position echo")
    block[regmap.position_byte] = _byte(state.position, "position")
    block[regmap.current_byte] = _byte(state.current, "current")
    return _to_registers(block)


def decode_status(registers: Sequence[int], regmap: RegisterMap) -> GripperRegisters:
    """``GripperRegisters`` from input block registers (ValueError on a wrong count)."""
    block = _to_bytes(registers, regmap.input_count)
    status = block[regmap.status_byte]
    sta = (status >> STA_SHIFT) & 0x03
    fault = block[regmap.fault_byte]
    return GripperRegisters(
        activated=bool(status & ACT_BIT),
        go_to=bool(status & GTO_BIT),
        # gSTA 2 is unused by Robotiq; read it as still activating.
        activation=ActivationStatus(sta) if sta != 2 else ActivationStatus.ACTIVATING,
        object_status=ObjectStatus((status >> OBJ_SHIFT) & 0x03),
        fault=fault & 0x0F,
        position_echo=block[regmap.position_echo_byte],
        position=block[regmap.position_byte],
        current=block[regmap.current_byte],
        controller_fault=(fault >> 4) & 0x0F,
    )


def fault_name(code: int) -> str:
    """Readable gFLT text; empty for no fault."""
    return FAULT_NAMES.get(code, f"fault 0x{code:02X}")
