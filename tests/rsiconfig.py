"""An ``RsiConfig`` for a driver on loopback against the RSI emulator (tests only)."""

from __future__ import annotations

from typing import Any

from drivers.kuka_rsi import RsiConfig


def loopback_rsi_config(name: str, limit_deg: float, /, **kw: Any) -> RsiConfig:
    """A 4 ms RSI driver on an OS-assigned loopback port, corrections within ±limit_deg
    (``kw`` overrides any field, ``name`` included)."""
    fields: dict[str, Any] = {
        "name": name,
        "listen_host": "127.0.0.1",
        "listen_port": 0,
        "robot_host": "127.0.0.1",
        "cycle_s": 0.004,
        "sentype": "ImFree",
        "axiscorr_min_deg": (-limit_deg,) * 6,
        "axiscorr_max_deg": (limit_deg,) * 6,
        "max_velocity_deg_s": (90.0,) * 6,
        "max_acceleration_deg_s2": (600.0,) * 6,
        "max_jerk_deg_s3": (6000.0,) * 6,
        "silent_cycles_fault": 100,
    }
    fields.update(kw)
    return RsiConfig(**fields)
