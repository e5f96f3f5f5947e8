"""``AuboConfig``: the AUBO i5 driver's settings, SI units, checked on construction.

``AuboConfig.from_table`` reads the ``[robot]``-style TOML table of a cell config; every
error names the file, the key and the expected unit or range.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, Literal

from common.errors import ConfigError
from planning.robots import AUBO_I5_LIMITS

_DOF = 6
Joints = tuple[float, float, float, float, float, float]


_ACC_RAD_S2: Joints = (5.0,) * _DOF  # type: ignore[assignment]
# Joint torque per motor ampere (N m/A: the motor's torque constant times its gear) that
# ``getJointCurrents`` is read with. An assumption, not a vendor figure: the i5's three
# large joint modules and three small ones. A real cell calibrates them (a known mass
# lifted and set down at a few poses: ``planning.payload`` fits the change).
NOMINAL_TORQUE_PER_AMP_NM: Joints = (12.0, 12.0, 12.0, 4.0, 4.0, 4.0)
_JERK_RAD_S3: Joints = (50.0,) * _DOF  # type: ignore[assignment]


@dataclass(frozen=True)
class AuboConfig:
    """How to reach the ARCS controller and how to move the arm.

    Velocities, accelerations and jerks are per joint (rad/s, rad/s², rad/s³);
    ``moveJoint`` takes one speed and one acceleration for the leading joint, so the
    queued path uses the smallest of each. ``link`` picks the vendor SDK (``"sdk"``, for
    the real arm) or the in-house codec (``"codec"``, which releases the GIL; for an
    emulator in the same process). ``digital_outputs`` maps output names to standard
    digital output indices.
    """

    name: str = "aubo_i5"
    host: str = "192.168.1.10"
    port: int = 30004
    user: str = "aubo"
    password: str = "123456"
    timeout_s: float = 1.0  # per RPC request
    servo_period_s: float = 0.005
    max_velocity_rad_s: Joints = tuple(AUBO_I5_LIMITS.max_speed_rad_s)  # type: ignore[assignment]
    max_acceleration_rad_s2: Joints = _ACC_RAD_S2
    max_jerk_rad_s3: Joints = _JERK_RAD_S3
    use_servo: bool = False
    link: Literal["sdk", "codec"] = "sdk"
    lower_rad: Joints = tuple(AUBO_I5_LIMITS.lower_rad)  # type: ignore[assignment]
    upper_rad: Joints = tuple(AUBO_I5_LIMITS.upper_rad)  # type: ignore[assignment]
    poll_period_s: float = 0.01
    busy_retries: int = 50  # queue full or busy while the arm is idle
    stop_deceleration_rad_s2: float = 10.0
    goal_tolerance_rad: float = 2e-3
    settle_s: float = 0.5  # idle short of the goal this long: the motion ended early
    startup_on_connect: bool = False  # power on and release brakes if the arm is off
    servo_lookahead_s: float = 0.05
    servo_gain: float = 200.0
    # The controller's servo buffer full this long (it consumes no target): a fault.
    servo_full_timeout_s: float = 2.0
    digital_outputs: tuple[tuple[str, int], ...] = ()
    torque_per_amp_nm: Joints = NOMINAL_TORQUE_PER_AMP_NM

    def __post_init__(self) -> None:
        where = f"AuboConfig({self.name})"
        for key in (
            "timeout_s",
            "servo_period_s",
            "poll_period_s",
            "stop_deceleration_rad_s2",
            "goal_tolerance_rad",
            "settle_s",
            "servo_lookahead_s",
            "servo_gain",
            "servo_full_timeout_s",
        ):
            value = getattr(self, key)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ConfigError(where, key, "a positive number")
        if not 0 < self.port < 65536:
            raise ConfigError(where, "port", "a TCP port in 1..65535")
        for key in (
            "max_velocity_rad_s",
            "max_acceleration_rad_s2",
            "max_jerk_rad_s3",
            "lower_rad",
            "upper_rad",
            "torque_per_amp_nm",
        ):
            value = getattr(self, key)
            if len(value) != _DOF or not all(math.isfinite(x) for x in value):
                raise ConfigError(where, key, f"{_DOF} finite numbers")
        for key in (
            "max_velocity_rad_s",
            "max_acceleration_rad_s2",
            "max_jerk_rad_s3",
            "torque_per_amp_nm",
        ):
            if min(getattr(self, key)) <= 0.0:
                raise ConfigError(where, key, "positive limits")
        if any(lo >= hi for lo, hi in zip(self.lower_rad, self.upper_rad, strict=True)):
            raise ConfigError(where, "lower_rad", "below upper_rad on every joint")
        if self.link not in ("sdk", "codec"):
            raise ConfigError(where, "link", '"sdk" or "codec"')
        if self.busy_retries < 1:
            raise ConfigError(where, "busy_retries", "an integer >= 1")
        names = [n for n, _ in self.digital_outputs]
        if len(set(names)) != len(names) or any(i < 0 for _, i in self.digital_outputs):
            raise ConfigError(where, "digital_outputs", "unique names, indices >= 0")

    @classmethod
    def from_table(
        cls,
        table: Mapping[str, Any],
        file: str,
        ignore: frozenset[str] = frozenset({"kind", "role"}),
        prefix: str = "",
    ) -> AuboConfig:
        """Build from a TOML table (e.g. ``[devices.aubo]``, named by ``prefix`` in the
        errors); scalars are accepted for the per-joint limits; the device registry's own
        keys in ``ignore`` are skipped."""
        dotted = f"{prefix}." if prefix else ""
        known = {f.name for f in fields(cls)}
        table = {k: v for k, v in table.items() if k not in ignore}
        unknown = sorted(set(table) - known)
        if unknown:
            raise ConfigError(file, dotted + unknown[0], f"one of {sorted(known)}")
        kwargs: dict[str, Any] = {}
        for key, raw in table.items():
            value: Any = raw
            if key in (
                "max_velocity_rad_s",
                "max_acceleration_rad_s2",
                "max_jerk_rad_s3",
                "lower_rad",
                "upper_rad",
                "torque_per_amp_nm",
            ):
                if _is_number(value):
                    value = [value] * _DOF
                if not isinstance(value, list | tuple) or not all(map(_is_number, value)):
                    raise ConfigError(file, dotted + key, f"a number or {_DOF} numbers")
                value = tuple(float(x) for x in value)
            elif key == "digital_outputs":
                if not isinstance(value, Mapping) or not all(
                    isinstance(v, int) and not isinstance(v, bool) for v in value.values()
                ):
                    raise ConfigError(file, dotted + key, "a table of name = index")
                value = tuple((str(k), int(v)) for k, v in value.items())
            kwargs[key] = value
        try:
            return cls(**kwargs)
        except ConfigError as exc:
            raise ConfigError(file, dotted + exc.key, exc.expected) from exc
        except (TypeError, ValueError) as exc:
            raise ConfigError(file, prefix, f"valid AUBO settings: {exc}") from exc


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)
