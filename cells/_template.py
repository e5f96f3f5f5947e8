"""How to add a cell service (copy this file; wire it in ``controller/wiring.py`` and, for
the emulated cell, ``controller/simwiring.py``).

A service implements one Protocol of ``states.services`` (``Perception``, ``Planner``,
``Milling``, ``Devices``) from ``perception``, ``planning``, ``drivers`` and ``common``;
it never imports ``controller`` (import-linter). Its config is a frozen dataclass the
wiring fills from TOML. Expected outcomes are values (``CellPlan(ok=False, cause, ...)``),
broken contracts are exceptions of ``common.errors``. Test it in ``tests/cells/`` and
against the emulated cell in ``tests/controller/test_simwiring.py``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class ExampleMillingConfig:
    """What the wiring reads from ``[milling]`` (units in the names)."""

    offset_m: float = 0.0


class ExampleMilling:
    """``states.services.Milling`` over a probe: the measured error of the last cut."""

    def __init__(self, config: ExampleMillingConfig, read_probe_m: Callable[[], float]) -> None:
        self.config = config
        self._read = read_probe_m

    def joint_error_m(self, joint_id: str) -> float:
        """Deviation of the last milled joint from its design (m)."""
        return float(self._read()) - self.config.offset_m
