"""Tests of AuboConfig: defaults from the AUBO i5 limits, validation, TOML tables."""

from __future__ import annotations

import math

import pytest

from common.errors import ConfigError
from drivers.aubo.config import AuboConfig
from planning.robots import AUBO_I5_LIMITS


def test_defaults_follow_the_i5_datasheet() -> None:
    """Default speed and position limits are AUBO_I5_LIMITS, the port is 30004, SDK link."""
    cfg = AuboConfig()
    assert cfg.port == 30004
    assert cfg.link == "sdk"
    assert cfg.max_velocity_rad_s == pytest.approx(AUBO_I5_LIMITS.max_speed_rad_s)
    assert cfg.max_velocity_rad_s[0] == pytest.approx(math.radians(150.0))
    assert cfg.upper_rad == AUBO_I5_LIMITS.upper_rad


def test_from_table_accepts_scalars_and_output_tables() -> None:
    """A TOML-style table with scalar limits and an output table builds a config."""
    cfg = AuboConfig.from_table(
        {
            "host": "10.0.0.5",
            "max_acceleration_rad_s2": 4.0,
            "use_servo": True,
            "digital_outputs": {"valve": 2, "light": 7},
        },
        "cell.toml",
    )
    assert cfg.max_acceleration_rad_s2 == (4.0,) * 6
    assert cfg.use_servo
    assert dict(cfg.digital_outputs) == {"valve": 2, "light": 7}


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"timeout_s": 0.0}, "timeout_s"),
        ({"port": 70000}, "port"),
        ({"max_velocity_rad_s": [1.0, 2.0]}, "max_velocity_rad_s"),
        ({"max_jerk_rad_s3": -1.0}, "max_jerk_rad_s3"),
        ({"link": "telnet"}, "link"),
        ({"lower_rad": 4.0}, "lower_rad"),
        ({"servo_perod_s": 0.004}, "servo_perod_s"),
        ({"max_velocity_rad_s": [[1.0]] * 6}, "max_velocity_rad_s"),  # found by fuzzing
        ({"max_velocity_rad_s": True}, "max_velocity_rad_s"),
        ({"digital_outputs": {"gripper": "one"}}, "digital_outputs"),
        ({"torque_per_amp_nm": 0.0}, "torque_per_amp_nm"),
        ({"torque_per_amp_nm": [12.0, 12.0, 12.0]}, "torque_per_amp_nm"),
    ],
)
def test_bad_values_name_file_and_key(table: dict[str, object], key: str) -> None:
    """Each bad setting raises ConfigError naming the file and the key."""
    with pytest.raises(ConfigError) as info:
        AuboConfig.from_table(table, "cell.toml")
    assert info.value.file == "cell.toml"
    assert info.value.key == key


def test_from_table_reads_the_cell_device_table() -> None:
    """The [devices.aubo] table of config/tool_sorting.toml (kind, role skipped) parses."""
    cfg = AuboConfig.from_table(
        {"kind": "aubo", "role": "picker", "host": "127.0.0.1", "port": 30004, "name": "aubo"},
        "config/tool_sorting.toml",
    )
    assert (cfg.name, cfg.host, cfg.port) == ("aubo", "127.0.0.1", 30004)
