"""Cameras: the RealSense D435i (``realsense``), behind ``drivers.base.Camera``.

- ``realsense``: ``RealSenseCamera`` over ``pyrealsense2``, depth aligned to colour,
  colour intrinsics; the simulated D435i is ``drivers.sim.camera``.
"""

from drivers.camera.realsense import RealSenseCamera, RealSenseConfig

__all__ = ["RealSenseCamera", "RealSenseConfig"]
