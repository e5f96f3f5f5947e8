"""A Fin Ray gripper driver on a Modbus emulator over a pty, with a kinematic jaw (tests)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from drivers.gripper import FinRayGripper, FinRayGripperConfig
from drivers.gripper.config import AxisConfig
from drivers.gripper.units import AxisScale
from drivers.sim.gripper_emulator import EmulatedAxis, GripperEmulator
from drivers.sim.plants import KinematicJawPlant

Rig = tuple[GripperEmulator, KinematicJawPlant, FinRayGripper]


@contextmanager
def finray_rig(scale: AxisScale, line_timeout_s: float, connect: bool) -> Iterator[Rig]:
    """Emulator (slave 9) and driver; the driver connected when ``connect``; both stopped
    on exit."""
    plant = KinematicJawPlant(0.119, 0.010, 0.120)
    emu = GripperEmulator([EmulatedAxis(9, plant, scale=scale)])
    emu.start()
    axis = AxisConfig(scale=scale, poll_period_s=0.005, open_speed_m_s=1.0)
    line = emu.line_config(timeout_s=line_timeout_s, retries=1)
    gripper = FinRayGripper(FinRayGripperConfig(line=line, axis=axis))
    try:
        if connect:
            gripper.connect(timeout_s=5.0)
        yield emu, plant, gripper
    finally:
        gripper.close()
        emu.stop()
