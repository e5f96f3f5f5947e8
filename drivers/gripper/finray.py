"""The stepper-driven asymmetric Fin Ray gripper of paper 001, as a ``Gripper``.

One Modbus slave on its own serial line, Robotiq register map by default. ``grip``
asks for a fingertip force ``force_n`` (per finger, the ``F_n`` of paper 001 Table 17);
the firmware closes until contact, then closes ``2δ`` further with
``δ = (F − 0.11 N) / 2.56 N/mm`` (``units.FinRayCalibration``). Forces off the
calibrated line (δ outside 1…6 mm) are allowed up to ``force_max_n`` and logged as
``finray_force_extrapolated``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import structlog

from common.errors import ConfigError
from drivers.base import ClosesOnExit, GripResult
from drivers.gripper.axis import JawGripper, RegisterAxis
from drivers.gripper.config import (
    LINE_KEYS,
    AxisConfig,
    SerialLineConfig,
    axis_from_mapping,
    line_from_mapping,
)
from drivers.gripper.modbus_rtu import ModbusRtuClient
from drivers.gripper.registers import RegisterMap
from drivers.gripper.units import PAPER_001_FINRAY, FinRayCalibration

_log = structlog.get_logger()


@dataclass(frozen=True)
class FinRayGripperConfig:
    """Serial line, slave axis and fingertip calibration of one Fin Ray gripper."""

    line: SerialLineConfig
    axis: AxisConfig = field(default_factory=AxisConfig)
    calibration: FinRayCalibration = PAPER_001_FINRAY
    name: str = "finray"

    @property
    def port(self) -> str:
        """Serial device path."""
        return self.line.port

    @property
    def slave_id(self) -> int:
        """Modbus slave id."""
        return self.axis.slave_id

    @property
    def registers(self) -> RegisterMap:
        """Register map."""
        return self.axis.registers

    @property
    def stroke_m(self) -> tuple[float, float]:
        """Smallest and largest opening (m)."""
        return self.axis.scale.width_min_m, self.axis.scale.width_max_m

    @property
    def force_max_n(self) -> float:
        """Largest fingertip force that may be asked for (N)."""
        return self.axis.scale.force_max_n


def finray_config_from_mapping(
    data: Mapping[str, Any], file: str, key: str = "gripper"
) -> FinRayGripperConfig:
    """``FinRayGripperConfig`` from a TOML table (see ``drivers.gripper.config``)."""
    name = data.get("name", "finray")
    if not isinstance(name, str):
        raise ConfigError(file, f"{key}.name", "a string")
    line = line_from_mapping(data, file, key)
    axis = axis_from_mapping(data, file, key, AxisConfig(), ignore=LINE_KEYS | {"name"})
    return FinRayGripperConfig(line=line, axis=axis, name=name)


class FinRayGripper(JawGripper, ClosesOnExit):
    """Fin Ray gripper over Modbus RTU; implements ``drivers.base.Gripper``."""

    def __init__(self, config: FinRayGripperConfig) -> None:
        self.fin_ray_config = config
        self.client = ModbusRtuClient(config.line, device=config.name)
        super().__init__(config.name, RegisterAxis(self.client, config.axis, config.name))

    def connect(self, timeout_s: float) -> None:
        """Open the serial line and activate (home) the gripper unless already activated."""
        self.client.open()
        state = self.axis.activate(timeout_s)
        _log.info(
            "gripper_connected",
            device=self.name,
            port=self.client.line.port,
            slave_id=self.config.slave_id,
            width_m=self.config.scale.width_m(state.position),
        )

    def close(self) -> None:
        """Release the serial line (the jaws keep their state); safe to call twice."""
        self.client.close()

    def actuation_displacement_m(self, force_n: float) -> float:
        """Fingertip displacement past contact (m) the firmware adds for ``force_n``."""
        return self.fin_ray_config.calibration.displacement_m(force_n)

    def grip(
        self, width_m: float, force_n: float, speed_m_s: float, timeout_s: float
    ) -> GripResult:
        """Close toward ``width_m`` with fingertip force ``force_n``; block until contact/there."""
        calibration = self.fin_ray_config.calibration
        if not calibration.calibrated(force_n) and force_n > 0.0:
            lo, hi = calibration.force_range_n
            _log.warning(
                "finray_force_extrapolated",
                device=self.name,
                force_n=force_n,
                calibrated_min_n=lo,
                calibrated_max_n=hi,
                displacement_m=calibration.displacement_m(force_n),
            )
        return super().grip(width_m, force_n, speed_m_s, timeout_s)
