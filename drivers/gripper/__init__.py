"""Modbus RTU stepper grippers: the Fin Ray gripper (paper 001), the rail dual gripper (paper 000).


- ``framing``: Modbus RTU frames and CRC-16/Modbus, master and slave side (the emulator
  uses the same code).
- ``registers``: the register map (Robotiq-style by default) and the bits of its bytes.
- ``units``: every byte/step ↔ SI conversion, and the Fin Ray fingertip calibration.
- ``config``: serial line and axis config values and their TOML parsing.
- ``modbus_rtu``: ``ModbusRtuClient``, the master on a pyserial port (timeouts, errors,
  reconnect with back-off).
- ``axis``: one slave axis with the Robotiq handshake; ``JawGripper`` (the ``Gripper``
  Protocol over an axis).
- ``finray``: ``FinRayGripper`` and its config.
- ``rail``: ``RailDualGripper`` (spacing axis + two jaws, one slave id each) and its config.
"""

from common.errors import ModbusExceptionResponse
from drivers.gripper.finray import FinRayGripper, FinRayGripperConfig, finray_config_from_mapping
from drivers.gripper.modbus_rtu import ModbusRtuClient
from drivers.gripper.rail import (
    RailDualGripper,
    RailDualGripperConfig,
    RailStatus,
    SpacingResult,
    rail_config_from_mapping,
)

__all__ = [
    "FinRayGripper",
    "FinRayGripperConfig",
    "ModbusExceptionResponse",
    "ModbusRtuClient",
    "RailDualGripper",
    "RailDualGripperConfig",
    "RailStatus",
    "SpacingResult",
    "finray_config_from_mapping",
    "rail_config_from_mapping",
]
