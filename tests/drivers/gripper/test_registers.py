"""The Robotiq-style register map: byte layout, bit fields and config loading."""

from __future__ import annotations

import pytest

from common.errors import ConfigError
from drivers.gripper.registers import (
    ROBOTIQ_REGISTER_MAP,
    ActionRequest,
    ActivationStatus,
    GripperRegisters,
    ObjectStatus,
    RegisterMap,
    decode_action,
    decode_status,
    encode_action,
    encode_status,
    fault_name,
    register_map_from_mapping,
)

M = ROBOTIQ_REGISTER_MAP


def test_default_map_is_robotiq() -> None:
    """Output block at 0x03E8, input block at 0x07D0, three registers each, read with 0x04."""
    assert (M.output_address, M.output_count) == (0x03E8, 3)
    assert (M.input_address, M.input_count) == (0x07D0, 3)
    assert M.read_function == 0x04


def test_close_command_matches_the_robotiq_manual_bytes() -> None:
    """rACT|rGTO with position, speed, force 255 is 0x0900 0x00FF 0xFFFF on the wire."""
    regs = encode_action(ActionRequest(True, True, position=255, speed=255, force=255), M)
    assert regs == (0x0900, 0x00FF, 0xFFFF)
    assert decode_action(regs, M) == ActionRequest(True, True, 255, 255, 255)
    assert encode_action(ActionRequest(True, False), M) == (0x0100, 0x0000, 0x0000)


def test_status_bits_decode_like_the_manual() -> None:
    """Status byte 0x31 is activated and not moving; 0xB9 is a contact while closing."""
    s = decode_status((0x3100, 0x0000, 0x0000), M)
    assert s.activated
    assert s.activation is ActivationStatus.ACTIVATED
    assert not s.go_to
    assert s.ready
    c = decode_status((0xB900, 0x0EC8, 0xC712), M)
    assert c.object_status is ObjectStatus.CONTACT_CLOSING
    assert c.object_status.contact
    assert c.go_to
    assert (c.fault, c.position_echo, c.position, c.current) == (0x0E, 0xC8, 0xC7, 0x12)
    assert fault_name(c.fault) == "overcurrent"


def test_status_round_trip_and_moved_fields() -> None:
    """A map with fields at other bytes and addresses encodes and decodes consistently."""
    moved = RegisterMap(
        output_address=0x0100,
        input_address=0x0200,
        input_count=4,
        position_byte=7,
        current_byte=6,
        read_function=0x03,
    )
    state = GripperRegisters(
        activated=True,
        go_to=True,
        activation=ActivationStatus.ACTIVATED,
        object_status=ObjectStatus.AT_POSITION,
        fault=0x0B,
        position_echo=17,
        position=18,
        current=19,
        controller_fault=0x3,
    )
    regs = encode_status(state, moved)
    assert len(regs) == 4
    assert regs[3] == (19 << 8) | 18  # bytes 6 (current) and 7 (position) form register 3
    assert decode_status(regs, moved) == state
    assert decode_status(encode_status(state, M), M) == state


def test_inconsistent_maps_are_refused() -> None:
    """Overlapping or out-of-block byte indices and a write function for reading are rejected."""
    with pytest.raises(ValueError, match="distinct"):
        RegisterMap(speed_byte=5)
    with pytest.raises(ValueError, match="distinct"):
        RegisterMap(position_byte=6)
    with pytest.raises(ValueError, match="read_function"):
        RegisterMap(read_function=0x10)
    with pytest.raises(ValueError, match="expected 3 registers"):
        decode_status((0, 0), M)


def test_map_from_config_names_the_bad_key() -> None:
    """Config tables build maps; unknown keys and non-integers raise ConfigError with the key."""
    assert (
        register_map_from_mapping({"input_address": 0x0800}, "f.toml", "g").input_address == 0x0800
    )
    with pytest.raises(ConfigError, match=r"g\.colour"):
        register_map_from_mapping({"colour": 1}, "f.toml", "g")
    with pytest.raises(ConfigError, match=r"g\.speed_byte"):
        register_map_from_mapping({"speed_byte": "4"}, "f.toml", "g")
    with pytest.raises(ConfigError, match="distinct"):
        register_map_from_mapping({"force_byte": 0}, "f.toml", "g")
