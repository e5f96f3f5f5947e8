"""``CellDevices``: the estop path halts every arm, the controlled stop brakes them."""

from __future__ import annotations

from cells.devices import CellDevices


class _Recorder:
    """Stands in for a driver and records which stop it was asked for."""

    def __init__(self, calls: list[str], name: str) -> None:
        self.calls, self.name = calls, name

    def stop_now(self) -> None:
        self.calls.append(f"{self.name}.stop_now")

    def halt_now(self) -> None:
        self.calls.append(f"{self.name}.halt_now")

    def release_halt(self) -> None:
        self.calls.append(f"{self.name}.release_halt")


class _Broken(_Recorder):
    """A driver whose halt raises (a closed link): the others must still be halted."""

    def halt_now(self) -> None:
        raise RuntimeError("link closed")


def _devices(calls: list[str]) -> CellDevices:
    devices = CellDevices([])
    devices.arms = {"handling": _Broken(calls, "a0"), "milling": _Recorder(calls, "a1")}
    devices.grippers = {"rail": _Recorder(calls, "g")}
    return devices


def test_halt_all_now_halts_the_arms_first_and_stops_the_grippers() -> None:
    """halt_all_now asks every arm for halt_now (past one that raises), then stops the
    grippers; no arm gets the braking stop_now."""
    calls: list[str] = []
    _devices(calls).halt_all_now()
    assert calls == ["a1.halt_now", "g.stop_now"]


def test_stop_all_now_brakes_and_release_halt_all_lifts_every_latch() -> None:
    """stop_all_now is the controlled stop on every device; release_halt_all reaches every
    arm."""
    calls: list[str] = []
    devices = _devices(calls)
    devices.stop_all_now()
    assert calls == ["a0.stop_now", "a1.stop_now", "g.stop_now"]
    calls.clear()
    devices.release_halt_all()
    assert calls == ["a0.release_halt", "a1.release_halt"]
