"""RSI's ``robot_host`` is a required key: no silent loopback default; the shipped log
cell names it for both KUKAs."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import REPO

from cells.devices import parse_entries, rsi_config
from common.errors import ConfigError
from controller.config import load_config


def _log_cell() -> tuple[dict[str, object], dict[str, object], str]:
    cfg = load_config(REPO / "config" / "log_milling.toml")
    dev, robots = cfg.section("devices"), cfg.section("robots")
    assert dev is not None
    assert robots is not None
    return dict(dev.data), dict(robots.data), dev.file


def test_shipped_log_cell_names_robot_host_for_each_kuka() -> None:
    """Both RSI channels of config/log_milling.toml say which robot they answer."""
    devices, robots, file = _log_cell()
    rsi = [e for e in parse_entries(devices, file) if e.kind == "kuka_rsi"]
    assert [e.name for e in rsi] == ["kuka_handling", "kuka_milling"]
    for e in rsi:
        assert "robot_host" in e.table
        assert rsi_config(e, robots, {}).robot_host == e.table["robot_host"]


def test_missing_robot_host_is_a_config_error_naming_the_key(tmp_path: Path) -> None:
    """A kuka_rsi table without robot_host fails with file and key, not 127.0.0.1."""
    devices, robots, file = _log_cell()
    table = dict(devices["kuka_handling"])  # type: ignore[call-overload]
    del table["robot_host"]
    entry = next(e for e in parse_entries({"kuka_handling": table}, file))
    with pytest.raises(ConfigError, match=r"devices\.kuka_handling\.robot_host"):
        rsi_config(entry, robots, {})
