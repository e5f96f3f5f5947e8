"""``RsiConfig`` rejects every out-of-range field with a ConfigError naming the key."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from common.errors import ConfigError
from drivers.kuka_rsi import RsiConfig


def _base(**kw: Any) -> RsiConfig:
    fields: dict[str, Any] = {
        "name": "kuka_milling",
        "listen_host": "127.0.0.1",
        "listen_port": 49153,
        "robot_host": "192.168.1.20",
        "cycle_s": 0.004,
        "sentype": "ImFree",
        "axiscorr_min_deg": (-5.0,) * 6,
        "axiscorr_max_deg": (5.0,) * 6,
        "max_velocity_deg_s": (30.0,) * 6,
        "max_acceleration_deg_s2": (100.0,) * 6,
        "max_jerk_deg_s3": (1000.0,) * 6,
        "digital_outputs": ("SpindleOn", "Feed"),
    }
    fields.update(kw)
    return RsiConfig(**fields)


def test_valid_config_is_frozen() -> None:
    """A valid config constructs, reports its cycle in ns and cannot be changed."""
    cfg = _base(cycle_s=0.012)
    assert cfg.cycle_ns == 12_000_000
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.listen_port = 1  # type: ignore[misc]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("name", ""),
        ("listen_host", "localhost:1"),
        ("robot_host", "999.1.1.1"),
        ("listen_port", 70000),
        ("cycle_s", 0.005),
        ("sentype", "Im Free"),
        ("axiscorr_min_deg", (1.0,) * 6),
        ("axiscorr_max_deg", (5.0,) * 5),
        ("axiscorr_max_deg", (float("inf"),) * 6),
        ("max_velocity_deg_s", (0.0,) * 6),
        ("max_jerk_deg_s3", (-1.0,) * 6),
        ("silent_cycles_fault", 0),
        ("digital_outputs", ("Stop",)),
        ("digital_outputs", ("a", "a")),
        ("digital_outputs", ("<x>",)),
        ("waypoint_blend_deg", -1.0),
        ("settle_tolerance_deg", 0.0),
        ("settle_timeout_s", -1.0),
        ("max_datagram_bytes", 100),
        ("start_method", "fork"),
        ("rt_priority", 100),
    ],
)
def test_invalid_field_raises_config_error(field: str, value: Any) -> None:
    """Each invalid value raises ConfigError whose key names the field."""
    with pytest.raises(ConfigError) as info:
        _base(**{field: value})
    assert field in info.value.key
