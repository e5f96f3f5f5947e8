"""KUKA RSI (Ethernet RSI, XML over UDP) driver for the KR 270 R2700.

- ``protocol``: the ``<Rob>``/``<Sen>`` codec shared by the driver and the emulator.
- ``config``: ``RsiConfig``, one channel per robot, validated on construction;
  ``rsi_config_from_mapping`` reads it from a TOML table.
- ``udp``: kernel arrival stamps (``SO_TIMESTAMPNS``) and truncation-aware receive.
- ``shared``: the lock-free shared-memory layout between driver and responder.
- ``responder``: the real-time process answering each ``<Rob>`` within the cycle
  (ruckig step, AXISCORR clamp, IPOC echo, drop rules, silence fault, latency record).
- ``driver``: ``KukaRsiDriver``, the ``Arm``/``DigitalOut`` seen by the controller.
- ``bench``: ``run_rsi_bench`` / ``format_rsi_bench``, driver against the emulator.
"""

from drivers.kuka_rsi.config import RsiConfig, rsi_config_from_mapping
from drivers.kuka_rsi.driver import KukaRsiDriver, RsiStats

__all__ = ["KukaRsiDriver", "RsiConfig", "RsiStats", "rsi_config_from_mapping"]
