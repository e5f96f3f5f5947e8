"""``RsiConfig`` rejects every out-of-range field with a ConfigError naming the key."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from common.errors import ConfigError
from drivers.kuka_rsi import RsiConfig
from drivers.kuka_rsi.config import rsi_config_from_mapping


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
        ("digital_outputs", tuple(f"Out{i}" for i in range(9))),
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


def _table() -> dict[str, Any]:
    return {
        "name": "kuka_handling",
        "listen_host": "192.168.1.2",
        "robot_host": "192.168.1.10",
        "cycle_s": 0.004,
        "sentype": "ImFree",
        "axiscorr_min_deg": [-5.0, -5, -5, -5, -5, -5],
        "axiscorr_max_deg": [5.0, 5, 5, 5, 5, 5],
        "max_velocity_deg_s": [30.0] * 6,
        "max_acceleration_deg_s2": [100.0] * 6,
        "max_jerk_deg_s3": [1000.0] * 6,
        "digital_outputs": ["SpindleOn"],
    }


def test_from_mapping_builds_config_with_shipped_port() -> None:
    """A TOML-like table becomes an RsiConfig; a known robot gets its shipped port."""
    cfg = rsi_config_from_mapping(_table(), "config/robots.toml")
    assert cfg.listen_port == 49152
    assert cfg.axiscorr_min_deg == (-5.0, -5, -5, -5, -5, -5)
    assert cfg.digital_outputs == ("SpindleOn",)
    milling = rsi_config_from_mapping({**_table(), "name": "kuka_milling"}, "f.toml")
    assert milling.listen_port == 49153


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"spindle": 1}, "rsi.spindle"),
        ({"cycle_s": 0.001}, "rsi.cycle_s"),
        ({"axiscorr_max_deg": 5.0}, "rsi.axiscorr_max_deg"),
        ({"max_jerk_deg_s3": ["a"] * 6}, "rsi.max_jerk_deg_s3"),
    ],
)
def test_from_mapping_names_file_and_key(change: dict[str, Any], key: str) -> None:
    """A bad or unknown key raises ConfigError naming the file and the dotted key."""
    with pytest.raises(ConfigError) as info:
        rsi_config_from_mapping({**_table(), **change}, "config/robots.toml")
    assert info.value.file == "config/robots.toml"
    assert info.value.key == key


def test_from_mapping_reports_missing_keys() -> None:
    """A table without a required key raises ConfigError for the section."""
    table = _table()
    del table["sentype"]
    with pytest.raises(ConfigError, match="required"):
        rsi_config_from_mapping(table, "config/robots.toml")
