"""The rail-mounted dual gripper of paper 000: two jaws on a rail, their spacing L driven.

Layout chosen: **one Modbus slave id per axis on one RS-485 line**, each slave with the
same Robotiq-style register block. The spacing axis (default slave 1) moves the jaws
apart along the rail; its "width" is the jaw distance L (m), and it stops on contact
like a jaw would (something between the jaws blocks it). Jaw A (slave 2) and jaw B
(slave 3) are ``JawGripper``s (the ``Gripper`` Protocol). One slave per axis keeps the
register map identical for every axis, lets each axis be swapped or tested alone, and
matches how stepper drives are daisy-chained on a bus; the cost is three transactions
to read the whole gripper instead of one.

The position byte gives L a resolution of (L_max − L_min)/255 — 3.1 mm for the default
0.2…1.0 m rail; ``set_spacing_m`` returns the measured L, which the grasp planner uses.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import structlog

from common.errors import ConfigError, DriverError
from drivers.base import ClosesOnExit, GripperStatus
from drivers.gripper.axis import JawGripper, RegisterAxis
from drivers.gripper.config import (
    LINE_KEYS,
    AxisConfig,
    SerialLineConfig,
    axis_from_mapping,
    line_from_mapping,
)
from drivers.gripper.modbus_rtu import ModbusRtuClient
from drivers.gripper.registers import fault_name
from drivers.gripper.units import AxisScale

_log = structlog.get_logger()

# Defaults for a log gripper (paper 000: logs of about 10 cm diameter); set from the
# rail's datasheet in config.
RAIL_SPACING_SCALE = AxisScale(
    width_min_m=0.20, width_max_m=1.00, speed_min_m_s=0.01, speed_max_m_s=0.20, force_max_n=400.0
)
RAIL_JAW_SCALE = AxisScale(
    width_min_m=0.04, width_max_m=0.20, speed_min_m_s=0.005, speed_max_m_s=0.05, force_max_n=800.0
)


def _spacing_default() -> AxisConfig:
    return AxisConfig(slave_id=1, scale=RAIL_SPACING_SCALE, open_speed_m_s=0.1, open_force_n=100.0)


def _jaw_default(slave_id: int) -> AxisConfig:
    return AxisConfig(
        slave_id=slave_id, scale=RAIL_JAW_SCALE, open_speed_m_s=0.05, open_force_n=50.0
    )


@dataclass(frozen=True)
class RailDualGripperConfig:
    """The line and the three axes (spacing, jaw A, jaw B) of a rail dual gripper."""

    line: SerialLineConfig
    spacing: AxisConfig = field(default_factory=_spacing_default)
    jaw_a: AxisConfig = field(default_factory=lambda: _jaw_default(2))
    jaw_b: AxisConfig = field(default_factory=lambda: _jaw_default(3))
    spacing_speed_m_s: float = 0.1
    spacing_force_n: float = 100.0  # push limit of the spacing axis
    name: str = "rail"

    def __post_init__(self) -> None:
        ids = {self.spacing.slave_id, self.jaw_a.slave_id, self.jaw_b.slave_id}
        if len(ids) != 3:
            raise ValueError("spacing, jaw_a and jaw_b need three different slave ids")
        if not 0.0 < self.spacing_force_n <= self.spacing.scale.force_max_n:
            raise ValueError("spacing_force_n must be within (0, spacing force_max_n]")


def rail_config_from_mapping(
    data: Mapping[str, Any], file: str, key: str = "rail_gripper"
) -> RailDualGripperConfig:
    """``RailDualGripperConfig`` from a table with ``spacing``, ``jaw_a``, ``jaw_b`` sub-tables."""
    line = line_from_mapping(data, file, key)
    axes: dict[str, AxisConfig] = {}
    defaults = {"spacing": _spacing_default(), "jaw_a": _jaw_default(2), "jaw_b": _jaw_default(3)}
    for axis_key, default in defaults.items():
        table = data.get(axis_key, {})
        if not isinstance(table, Mapping):
            raise ConfigError(file, f"{key}.{axis_key}", "a table")
        axes[axis_key] = axis_from_mapping(table, file, f"{key}.{axis_key}", default)
    known = LINE_KEYS | set(defaults) | {"name", "spacing_speed_m_s", "spacing_force_n"}
    for name in data:
        if name not in known:
            raise ConfigError(file, f"{key}.{name}", "no such key")
    name = data.get("name", "rail")
    speed = data.get("spacing_speed_m_s", 0.1)
    force = data.get("spacing_force_n", 100.0)
    if not isinstance(name, str):
        raise ConfigError(file, f"{key}.name", "a string")
    for k, v in (("spacing_speed_m_s", speed), ("spacing_force_n", force)):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ConfigError(file, f"{key}.{k}", "a number")
    try:
        return RailDualGripperConfig(
            line=line,
            spacing=axes["spacing"],
            jaw_a=axes["jaw_a"],
            jaw_b=axes["jaw_b"],
            spacing_speed_m_s=float(speed),
            spacing_force_n=float(force),
            name=name,
        )
    except ValueError as exc:
        raise ConfigError(file, key, str(exc)) from exc


@dataclass(frozen=True)
class SpacingResult:
    """How a spacing move ended: the measured jaw distance and whether it got there."""

    spacing_m: float
    reached: bool
    blocked: bool = False
    stopped: bool = False


@dataclass(frozen=True)
class RailStatus:
    """Snapshot of the rail gripper: jaw distance and both jaws."""

    activated: bool
    spacing_m: float
    jaw_a: GripperStatus
    jaw_b: GripperStatus
    fault: str = ""


class RailJaw(JawGripper):
    """One jaw of the rail gripper; its line is opened by the ``RailDualGripper``."""

    def __init__(self, name: str, axis: RegisterAxis, owner: RailDualGripper) -> None:
        super().__init__(name, axis)
        self._owner = owner

    def connect(self, timeout_s: float) -> None:
        """Open the shared line if needed and activate this jaw."""
        self._owner.client.open()
        super().connect(timeout_s)


class RailDualGripper(ClosesOnExit):
    """Spacing axis plus two jaws, three slaves on one Modbus RTU line."""

    def __init__(self, config: RailDualGripperConfig) -> None:
        self.config = config
        self.name = config.name
        self.client = ModbusRtuClient(config.line, device=config.name)
        self.spacing_axis = RegisterAxis(self.client, config.spacing, f"{config.name}.spacing")
        self.jaw_a = RailJaw(
            f"{config.name}.jaw_a",
            RegisterAxis(self.client, config.jaw_a, f"{config.name}.jaw_a"),
            self,
        )
        self.jaw_b = RailJaw(
            f"{config.name}.jaw_b",
            RegisterAxis(self.client, config.jaw_b, f"{config.name}.jaw_b"),
            self,
        )
        self._stop = threading.Event()
        self._moving = threading.Lock()

    def connect(self, timeout_s: float) -> None:
        """Open the line and activate the spacing axis and both jaws within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        self.client.open()
        self.spacing_axis.activate(max(deadline - time.monotonic(), 0.0))
        self.jaw_a.connect(max(deadline - time.monotonic(), 0.0))
        self.jaw_b.connect(max(deadline - time.monotonic(), 0.0))
        _log.info("rail_gripper_connected", device=self.name, spacing_m=self.spacing_m())

    def close(self) -> None:
        """Release the line; safe to call twice."""
        self.client.close()

    def spacing_m(self) -> float:
        """Measured jaw distance L (m)."""
        return self.config.spacing.scale.width_m(self.spacing_axis.read().position)

    def set_spacing_m(self, spacing_m: float, timeout_s: float) -> SpacingResult:
        """Move the jaws to distance ``spacing_m``; block until there, blocked, or stopped.

        A distance off the rail is a broken contract (``DriverError``). ``reached`` allows
        one position count of difference.
        """
        scale = self.config.spacing.scale
        if not scale.width_min_m <= spacing_m <= scale.width_max_m:
            raise DriverError(
                f"spacing {spacing_m} m outside {scale.width_min_m}..{scale.width_max_m} m",
                self.name,
            )
        position = scale.position_byte(spacing_m)
        with self._moving:
            self._stop.clear()
            move = self.spacing_axis.move(
                position,
                scale.speed_byte(self.config.spacing_speed_m_s),
                scale.force_byte(self.config.spacing_force_n),
                timeout_s,
                self._stop,
            )
        reached_m = scale.width_m(move.registers.position)
        blocked = move.registers.object_status.contact and not move.stopped
        result = SpacingResult(
            spacing_m=reached_m,
            reached=not blocked
            and not move.stopped
            and abs(move.registers.position - position) <= 1,
            blocked=blocked,
            stopped=move.stopped,
        )
        _log.info(
            "rail_spacing_moved",
            device=self.name,
            target_m=spacing_m,
            spacing_m=reached_m,
            reached=result.reached,
            blocked=blocked,
        )
        return result

    def status(self) -> RailStatus:
        """Read all three axes."""
        spacing = self.spacing_axis.read()
        a, b = self.jaw_a.status(), self.jaw_b.status()
        faults = [f for f in (fault_name(spacing.fault), a.fault, b.fault) if f]
        return RailStatus(
            activated=spacing.ready and a.activated and b.activated,
            spacing_m=self.config.spacing.scale.width_m(spacing.position),
            jaw_a=a,
            jaw_b=b,
            fault="; ".join(faults),
        )

    def stop_now(self) -> None:
        """Stop all three axes; thread-safe, non-blocking."""
        self._stop.set()
        self.jaw_a.stop_now()
        self.jaw_b.stop_now()
        if not self._moving.locked():
            threading.Thread(
                target=self._halt_quietly, name=f"{self.name}-stop", daemon=True
            ).start()

    def _halt_quietly(self) -> None:
        if not self._moving.acquire(blocking=False):
            return  # a spacing move started meanwhile; it is a newer command
        try:
            self.spacing_axis.halt()
        except DriverError as exc:
            _log.warning("gripper_stop_failed", device=self.name, error=str(exc))
        finally:
            self._moving.release()
