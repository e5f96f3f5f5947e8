"""How to add a driver (copy this file into ``drivers/<device>/``; add a contract test).

When is ``__init__`` called? When the cell is built, maybe offline: configure only, touch
no hardware. ``connect(timeout_s)`` opens the device and raises ``DeviceUnavailable`` (not
there) or ``DriverTimeout`` (no answer in time); ``close()`` releases it and may be
called twice. Every blocking call takes ``timeout_s``; malformed bytes from the device are
a ``DriverProtocolError`` carrying them. A real-time loop lives in the driver's own
thread or process, never in a state. Units at the wire are converted once, here.

The new class must satisfy its Protocol in ``drivers.base`` (``Arm``, ``Gripper``,
``Camera``, ``DigitalOut``): add it to the parametrised contract tests in
``tests/drivers/test_contract.py`` and give the device an emulator under ``drivers/sim``
that speaks its wire protocol, so ``--sim`` runs the real driver.
"""

from __future__ import annotations

from common.errors import DeviceUnavailable
from drivers.base import ClosesOnExit


class ExampleOutputs(ClosesOnExit):
    """One sentence: what device this drives and over which protocol (``DigitalOut``)."""

    def __init__(self, name: str, port: str) -> None:
        self.name = name
        self._port = port  # configuration only: no hardware here
        self._values: dict[str, bool] | None = None

    def connect(self, timeout_s: float) -> None:
        """Open the device; ``DeviceUnavailable`` when it is not there."""
        if not self._port:
            raise DeviceUnavailable("no port configured", self.name)
        self._values = {}

    def close(self) -> None:
        """Release the device (idempotent)."""
        self._values = None

    def set_output(self, name: str, value: bool) -> None:
        """Set one output."""
        if self._values is None:
            raise DeviceUnavailable("not connected", self.name)
        self._values[name] = value

    def outputs(self) -> dict[str, bool]:
        """Current values of all configured outputs."""
        return dict(self._values or {})
