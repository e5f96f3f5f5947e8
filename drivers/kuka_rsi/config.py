"""``RsiConfig``: one RSI channel (one robot), validated when it is constructed.

Units follow the operator-facing convention: angles in degrees with ``_deg`` in the
name (RSI speaks degrees); the responder converts to radians once.
"""

from __future__ import annotations

import ipaddress
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from common.errors import ConfigError
from drivers.kuka_rsi.protocol import (
    DEFAULT_MAX_DATAGRAM_BYTES,
    RESERVED_SEN_ELEMENTS,
    is_xml_name,
)

CYCLES_S = (0.004, 0.012)
DEFAULT_PORT_HANDLING = 49152
DEFAULT_PORT_MILLING = 49153
START_METHODS = ("forkserver", "spawn")
MAX_OUTPUTS = 8  # output cells in the shared block

Deg6 = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class RsiConfig:
    """One RSI channel: where to listen, whom to trust, how fast and how far to move.

    ``axiscorr_*_deg`` are the AXISCORR limits of the robot's RSI context (absolute
    correction from the start pose, per axis); nothing outside them is ever sent. The
    start pose is wherever the robot stood when its program started RSI: home, or where
    a restart found it. ``joint_*_deg``, when given, is the robot's joint range: no
    waypoint outside it is sent either, whatever the start pose.
    ``silent_cycles_fault`` cycles without a valid packet make a driver fault.
    ``digital_outputs`` names extra ``<Sen>`` elements (0/1) the robot maps to outputs.
    ``waypoint_blend_deg``: an intermediate waypoint counts as passed once the setpoint is
    within this distance on every axis (0: come to rest on each waypoint).
    A motion is finished once the measured ``AIPos`` is within ``settle_tolerance_deg`` of
    the target on every axis; not within ``settle_timeout_s`` of the setpoint arriving
    there, it ends as a fault (``not_settled``).
    """

    name: str
    listen_host: str
    listen_port: int
    robot_host: str
    cycle_s: float
    sentype: str
    axiscorr_min_deg: Deg6
    axiscorr_max_deg: Deg6
    max_velocity_deg_s: Deg6
    max_acceleration_deg_s2: Deg6
    max_jerk_deg_s3: Deg6
    joint_min_deg: Deg6 | None = None
    joint_max_deg: Deg6 | None = None
    silent_cycles_fault: int = 25
    digital_outputs: tuple[str, ...] = ()
    send_stop: bool = True
    waypoint_blend_deg: float = 0.5
    settle_tolerance_deg: float = 0.01
    settle_timeout_s: float = 1.0
    max_datagram_bytes: int = DEFAULT_MAX_DATAGRAM_BYTES
    start_method: str = "forkserver"
    rt_priority: int = 20

    def __post_init__(self) -> None:
        """Check every field; raise ``ConfigError`` naming the key and the expected range."""
        where = f"RsiConfig[{self.name}]"

        def bad(key: str, expected: str) -> ConfigError:
            return ConfigError(where, key, expected)

        if not self.name:
            raise bad("name", "a non-empty robot name")
        for key in ("listen_host", "robot_host"):
            try:
                ipaddress.IPv4Address(getattr(self, key))
            except (ipaddress.AddressValueError, ValueError) as exc:
                raise bad(key, "an IPv4 address such as 192.168.1.10") from exc
        if not 0 <= self.listen_port <= 65535:
            raise bad("listen_port", "a UDP port 0..65535 (0: OS-assigned)")
        if not any(math.isclose(self.cycle_s, c) for c in CYCLES_S):
            raise bad("cycle_s", "0.004 (IPO_FAST) or 0.012 s")
        if not is_xml_name(self.sentype):
            raise bad("sentype", "a plain XML name (letters, digits, underscore)")
        vectors = {
            "axiscorr_min_deg": self.axiscorr_min_deg,
            "axiscorr_max_deg": self.axiscorr_max_deg,
            "max_velocity_deg_s": self.max_velocity_deg_s,
            "max_acceleration_deg_s2": self.max_acceleration_deg_s2,
            "max_jerk_deg_s3": self.max_jerk_deg_s3,
        }
        for key in ("joint_min_deg", "joint_max_deg"):
            if getattr(self, key) is not None:
                vectors[key] = getattr(self, key)
        for key, vec in vectors.items():
            if len(vec) != 6 or not all(math.isfinite(v) for v in vec):
                raise bad(key, "six finite numbers, one per axis A1..A6")
        if (self.joint_min_deg is None) != (self.joint_max_deg is None):
            raise bad("joint_min_deg/joint_max_deg", "both or neither")
        if (
            self.joint_min_deg is not None
            and self.joint_max_deg is not None
            and not all(
                lo < hi for lo, hi in zip(self.joint_min_deg, self.joint_max_deg, strict=True)
            )
        ):
            raise bad("joint_min_deg/joint_max_deg", "min < max on every axis")
        for i in range(6):
            lo, hi = self.axiscorr_min_deg[i], self.axiscorr_max_deg[i]
            if not lo <= 0.0 <= hi or lo == hi:
                raise bad(
                    f"axiscorr_min_deg/axiscorr_max_deg[A{i + 1}]", "min <= 0 <= max, min < max"
                )
        for key in ("max_velocity_deg_s", "max_acceleration_deg_s2", "max_jerk_deg_s3"):
            if not all(v > 0.0 for v in vectors[key]):
                raise bad(key, "positive limits (deg/s, deg/s², deg/s³)")
        if self.silent_cycles_fault < 1:
            raise bad("silent_cycles_fault", "at least 1 cycle")
        if len(self.digital_outputs) > MAX_OUTPUTS:
            raise bad("digital_outputs", f"at most {MAX_OUTPUTS} output elements")
        if len(set(self.digital_outputs)) != len(self.digital_outputs):
            raise bad("digital_outputs", "unique element names")
        for out in self.digital_outputs:
            if not is_xml_name(out) or out in RESERVED_SEN_ELEMENTS:
                raise bad("digital_outputs", f"plain XML names other than AK/Stop/IPOC ({out!r})")
        if not 0.0 <= self.waypoint_blend_deg <= 10.0:
            raise bad("waypoint_blend_deg", "0..10 deg")
        if not 0.0 < self.settle_tolerance_deg <= 5.0:
            raise bad("settle_tolerance_deg", "0 < tolerance <= 5 deg")
        if not 0.0 < self.settle_timeout_s <= 60.0:
            raise bad("settle_timeout_s", "0 < timeout <= 60 s")
        if not 256 <= self.max_datagram_bytes <= 65507:
            raise bad("max_datagram_bytes", "256..65507 bytes")
        if self.start_method not in START_METHODS:
            raise bad("start_method", " or ".join(START_METHODS))
        if not 0 <= self.rt_priority <= 99:
            raise bad("rt_priority", "SCHED_FIFO priority 0..99 (0: do not ask)")

    @property
    def cycle_ns(self) -> int:
        """Cycle time in integer nanoseconds."""
        return round(self.cycle_s * 1e9)


DEFAULT_PORTS = {"kuka_handling": DEFAULT_PORT_HANDLING, "kuka_milling": DEFAULT_PORT_MILLING}
_VECTOR_KEYS = (
    "axiscorr_min_deg",
    "axiscorr_max_deg",
    "max_velocity_deg_s",
    "max_acceleration_deg_s2",
    "max_jerk_deg_s3",
    "joint_min_deg",
    "joint_max_deg",
)


def rsi_config_from_mapping(data: Mapping[str, Any], file: str, section: str = "rsi") -> RsiConfig:
    """Build an ``RsiConfig`` from a parsed TOML table; errors name file, key and range.

    Lists become tuples; ``listen_port`` defaults to the shipped port of a known robot
    name (kuka_handling 49152, kuka_milling 49153); unknown keys are refused.
    """
    known = {f.name for f in fields(RsiConfig)}
    for key in data:
        if key not in known:
            raise ConfigError(file, f"{section}.{key}", "a known RsiConfig key")
    values: dict[str, Any] = dict(data)
    name = values.get("name")
    if "listen_port" not in values and isinstance(name, str) and name in DEFAULT_PORTS:
        values["listen_port"] = DEFAULT_PORTS[name]
    for key in (*_VECTOR_KEYS, "digital_outputs"):
        if key in values:
            if not isinstance(values[key], list | tuple):
                raise ConfigError(file, f"{section}.{key}", "a list")
            values[key] = tuple(values[key])
    for key in _VECTOR_KEYS:
        if key in values and not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in values[key]
        ):
            raise ConfigError(file, f"{section}.{key}", "six numbers")
    try:
        return RsiConfig(**values)
    except ConfigError as exc:
        raise ConfigError(file, f"{section}.{exc.key}", exc.expected) from exc
    except TypeError as exc:  # a required key is missing
        raise ConfigError(file, section, f"all required RsiConfig keys ({exc})") from exc
