"""The RealSense D435i over ``pyrealsense2``: colour and depth aligned to colour.

``pyrealsense2`` is an optional extra (``pip install -e ".[realsense]"``): without it, or
without a device, ``connect`` raises ``DeviceUnavailable``; nothing touches the device
before ``connect``.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.errors import ConfigError, DeviceUnavailable, DriverTimeout
from drivers.base import CameraIntrinsics, RGBDFrame

# The D435i's colour and depth modes that both streams share (datasheet, table 4-3/4-5).
MODES_PX = ((424, 240), (480, 270), (640, 360), (640, 480), (848, 480), (1280, 720))
RATES_FPS = (6, 15, 30, 60, 90)
_REGISTRY_KEYS = frozenset({"kind", "role"})


@dataclass(frozen=True)
class RealSenseConfig:
    """``[devices.<name>]`` of ``kind = "realsense"``: the stream mode and, optionally,
    the serial number of the camera to open (the first one found otherwise)."""

    name: str = "camera"
    width_px: int = 640
    height_px: int = 480
    fps: int = 30
    serial: str = ""

    @classmethod
    def from_table(cls, table: Mapping[str, Any], file: str, key: str) -> RealSenseConfig:
        """Validate the table: unknown keys, wrong types and modes the D435i has not are
        ``ConfigError`` naming ``file``, the key and what is expected."""
        expected: dict[str, type] = {"name": str, "width_px": int, "height_px": int,
                                     "fps": int, "serial": str}  # fmt: skip
        for k, v in table.items():
            if k in _REGISTRY_KEYS:
                continue
            if k not in expected:
                allowed = ", ".join(sorted(expected))
                raise ConfigError(file, f"{key}.{k}", f"unknown key (allowed here: {allowed})")
            tp = expected[k]
            if isinstance(v, bool) or not isinstance(v, tp):
                kind = "an integer" if tp is int else "a string"
                raise ConfigError(file, f"{key}.{k}", f"expected {kind}, got {v!r}")
        cfg = cls(**{k: v for k, v in table.items() if k in expected})
        if (cfg.width_px, cfg.height_px) not in MODES_PX:
            modes = ", ".join(f"{w}x{h}" for w, h in MODES_PX)
            raise ConfigError(
                file, f"{key}.width_px",
                f"a D435i mode (one of {modes}), got {cfg.width_px}x{cfg.height_px}",
            )  # fmt: skip
        if cfg.fps not in RATES_FPS:
            raise ConfigError(file, f"{key}.fps", f"one of {RATES_FPS}, got {cfg.fps}")
        return cfg


class RealSenseCamera:
    """A D435i over pyrealsense2: colour and depth aligned to colour."""

    def __init__(self, config: RealSenseConfig) -> None:
        self.config = config
        self.name = config.name
        self._size = (config.width_px, config.height_px)
        self._fps = config.fps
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
        if self.config.serial:
            cfg.enable_device(self.config.serial)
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
