"""The RealSense D435i over ``pyrealsense2``: colour and depth aligned to colour.

``pyrealsense2`` is an optional extra (``pip install -e ".[realsense]"``): without it, or
without a device, ``connect`` raises ``DeviceUnavailable``; nothing touches the device
before ``connect``.
"""

from __future__ import annotations

import contextlib
import time
from typing import Any

import numpy as np

from common.errors import DeviceUnavailable, DriverTimeout
from drivers.base import CameraIntrinsics, RGBDFrame


class RealSenseCamera:
    """A D435i over pyrealsense2: colour and depth aligned to colour."""

    def __init__(self, name: str, width_px: int = 640, height_px: int = 480, fps: int = 30) -> None:
        self.name = name
        self._size = (width_px, height_px)
        self._fps = fps
        self._pipe: Any = None
        self._align: Any = None
        self._K: CameraIntrinsics | None = None
        self._scale = 0.001
        self._n = 0

    def connect(self, timeout_s: float) -> None:
        """Start the streams; ``DeviceUnavailable`` without pyrealsense2 or a device."""
        try:
            import pyrealsense2 as rs
        except ImportError:
            raise DeviceUnavailable(
                "no RealSense: pyrealsense2 is not installed", self.name
            ) from None
        if len(rs.context().query_devices()) == 0:
            raise DeviceUnavailable("no RealSense device attached", self.name)
        w, h = self._size
        cfg = rs.config()
        cfg.enable_stream(rs.stream.color, w, h, rs.format.rgb8, self._fps)
        cfg.enable_stream(rs.stream.depth, w, h, rs.format.z16, self._fps)
        pipe = rs.pipeline()
        profile = pipe.start(cfg)
        self._scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        vp = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self._K = CameraIntrinsics(vp.width, vp.height, vp.fx, vp.fy, vp.ppx, vp.ppy,
                                   tuple(float(c) for c in vp.coeffs))  # fmt: skip
        self._align = rs.align(rs.stream.color)
        self._pipe = pipe

    def close(self) -> None:
        """Stop the streams."""
        if self._pipe is not None:
            with contextlib.suppress(Exception):
                self._pipe.stop()
            self._pipe = None

    def intrinsics(self) -> CameraIntrinsics:
        """Colour intrinsics."""
        if self._K is None:
            raise DeviceUnavailable("camera not connected", self.name)
        return self._K

    def capture(self, timeout_s: float) -> RGBDFrame:
        """Next aligned frame."""
        if self._pipe is None or self._K is None:
            raise DeviceUnavailable("camera not connected", self.name)
        try:
            frames = self._pipe.wait_for_frames(int(timeout_s * 1000))
        except RuntimeError as exc:
            raise DriverTimeout(str(exc), self.name, timeout_s) from exc
        frames = self._align.process(frames)
        rgb = np.asanyarray(frames.get_color_frame().get_data()).copy()
        depth = np.asanyarray(frames.get_depth_frame().get_data()).astype(np.float32) * self._scale
        self._n += 1
        return RGBDFrame(rgb, depth, self._K, time.time(), self._n)
