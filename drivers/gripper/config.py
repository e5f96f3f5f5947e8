"""Config values of the gripper drivers, and their parsing from TOML tables.

Every key carries its unit. A missing key keeps the default shown here; a wrong one
raises ``ConfigError`` naming the file, the key and what was expected. Example::

    [gripper]
    name = "finray"
    port = "/dev/ttyUSB0"        # or the emulator's symlink
    baudrate = 115200
    slave_id = 9
    timeout_s = 0.2
    stroke_min_m = 0.010
    stroke_max_m = 0.120
    force_max_n = 15.47
    [gripper.registers]          # optional: defaults are Robotiq's
    output_address = 0x03E8
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from common.errors import ConfigError
from drivers.gripper.registers import ROBOTIQ_REGISTER_MAP, RegisterMap, register_map_from_mapping
from drivers.gripper.units import FINRAY_SCALE, AxisScale


@dataclass(frozen=True)
class SerialLineConfig:
    """One RS-485/USB serial line and how patiently to talk on it."""

    port: str
    baudrate: int = 115200
    parity: str = "N"
    stopbits: int = 1
    timeout_s: float = 0.2  # per transaction, request sent to last response byte
    retries: int = 1  # extra tries of a transaction that timed out
    reconnect_backoff_min_s: float = 0.05
    reconnect_backoff_max_s: float = 2.0

    def __post_init__(self) -> None:
        if not self.port:
            raise ValueError("port must name a serial device")
        if self.baudrate <= 0 or self.timeout_s <= 0.0 or self.retries < 0:
            raise ValueError("baudrate and timeout_s must be positive, retries >= 0")
        if self.parity not in ("N", "E", "O") or self.stopbits not in (1, 2):
            raise ValueError("parity must be N, E or O and stopbits 1 or 2")
        if not 0.0 < self.reconnect_backoff_min_s <= self.reconnect_backoff_max_s:
            raise ValueError("need 0 < reconnect_backoff_min_s <= reconnect_backoff_max_s")

    @property
    def silence_s(self) -> float:
        """Modbus RTU inter-frame silence t3.5 (fixed 1.75 ms above 19200 baud)."""
        if self.baudrate > 19200:
            return 1.75e-3
        return 3.5 * 11.0 / self.baudrate


@dataclass(frozen=True)
class AxisConfig:
    """One Modbus slave driving one axis: its id, register map, scales and motion defaults."""

    slave_id: int = 9
    registers: RegisterMap = ROBOTIQ_REGISTER_MAP
    scale: AxisScale = FINRAY_SCALE
    open_speed_m_s: float = 0.05
    open_force_n: float = 5.0
    poll_period_s: float = 0.01

    def __post_init__(self) -> None:
        if not 1 <= self.slave_id <= 247:
            raise ValueError("slave_id must be within 1..247")
        if self.poll_period_s <= 0.0 or self.open_speed_m_s <= 0.0:
            raise ValueError("poll_period_s and open_speed_m_s must be positive")
        if not 0.0 <= self.open_force_n <= self.scale.force_max_n:
            raise ValueError("open_force_n must be within 0..force_max_n")


@dataclass
class _Reader:
    """Typed access to one TOML table, raising ConfigError with file and key."""

    data: Mapping[str, Any]
    file: str
    prefix: str
    used: set[str] = field(default_factory=set)

    def _key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def number(self, name: str, default: float) -> float:
        self.used.add(name)
        value = self.data.get(name, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(self.file, self._key(name), "a number (unit in the key name)")
        return float(value)

    def integer(self, name: str, default: int) -> int:
        self.used.add(name)
        value = self.data.get(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(self.file, self._key(name), "an integer")
        return value

    def text(self, name: str, default: str | None = None) -> str:
        self.used.add(name)
        value = self.data.get(name, default)
        if not isinstance(value, str):
            raise ConfigError(self.file, self._key(name), "a string")
        return value

    def table(self, name: str) -> Mapping[str, Any]:
        self.used.add(name)
        value = self.data.get(name, {})
        if not isinstance(value, Mapping):
            raise ConfigError(self.file, self._key(name), "a table")
        return value

    def check_unknown(self, extra_known: frozenset[str] = frozenset()) -> None:
        for name in self.data:
            if name not in self.used and name not in extra_known:
                raise ConfigError(self.file, self._key(name), "no such key")


def line_from_mapping(data: Mapping[str, Any], file: str, prefix: str = "") -> SerialLineConfig:
    """``SerialLineConfig`` from the line keys of a table (other keys are left alone)."""
    r = _Reader(data, file, prefix)
    d = SerialLineConfig(port="-")
    try:
        return SerialLineConfig(
            port=r.text("port"),
            baudrate=r.integer("baudrate", d.baudrate),
            parity=r.text("parity", d.parity),
            stopbits=r.integer("stopbits", d.stopbits),
            timeout_s=r.number("timeout_s", d.timeout_s),
            retries=r.integer("retries", d.retries),
            reconnect_backoff_min_s=r.number("reconnect_backoff_min_s", d.reconnect_backoff_min_s),
            reconnect_backoff_max_s=r.number("reconnect_backoff_max_s", d.reconnect_backoff_max_s),
        )
    except ValueError as exc:
        raise ConfigError(file, prefix, str(exc)) from exc


LINE_KEYS = frozenset(
    {
        "port",
        "baudrate",
        "parity",
        "stopbits",
        "timeout_s",
        "retries",
        "reconnect_backoff_min_s",
        "reconnect_backoff_max_s",
    }
)


def axis_from_mapping(
    data: Mapping[str, Any],
    file: str,
    prefix: str,
    default: AxisConfig,
    ignore: frozenset[str] = frozenset(),
) -> AxisConfig:
    """``AxisConfig`` from a table with ``slave_id``, ``stroke_*_m``, ``speed_*_m_s`` keys."""
    r = _Reader(data, file, prefix)
    s = default.scale
    try:
        scale = AxisScale(
            width_min_m=r.number("stroke_min_m", s.width_min_m),
            width_max_m=r.number("stroke_max_m", s.width_max_m),
            speed_min_m_s=r.number("speed_min_m_s", s.speed_min_m_s),
            speed_max_m_s=r.number("speed_max_m_s", s.speed_max_m_s),
            force_max_n=r.number("force_max_n", s.force_max_n),
            current_a_per_count=r.number("current_a_per_count", s.current_a_per_count),
        )
        registers = default.registers
        if "registers" in data:
            registers = register_map_from_mapping(r.table("registers"), file, r._key("registers"))
        axis = AxisConfig(
            slave_id=r.integer("slave_id", default.slave_id),
            registers=registers,
            scale=scale,
            open_speed_m_s=r.number("open_speed_m_s", default.open_speed_m_s),
            open_force_n=r.number("open_force_n", default.open_force_n),
            poll_period_s=r.number("poll_period_s", default.poll_period_s),
        )
    except ValueError as exc:
        raise ConfigError(file, prefix, str(exc)) from exc
    r.check_unknown(ignore)
    return axis
