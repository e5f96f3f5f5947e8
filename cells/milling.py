"""The milling service behind ``states.services.Milling``."""

from __future__ import annotations

from collections.abc import Callable


class HostMilling:
    """``states.services.Milling``: the clamp deflection the simulator saw during the cut."""

    def __init__(self, read_error_m: Callable[[], float]) -> None:
        self._read = read_error_m

    def joint_error_m(self, joint_id: str) -> float:
        """Largest deflection of the held log during the last spindle-on period (m)."""
        return float(self._read())
