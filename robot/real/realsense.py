"""Intel RealSense D415/D455 through pyrealsense2: depth aligned to colour, metres, intrinsics.

A camera is chosen by serial number, or replays a recorded file for offline runs; the frames go
through the same perception pipeline as the simulated cameras (robot/perception.py).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from core.config import RealSenseConfig
from robot.base import CameraFault, CameraFrame, Device, DeviceError, requires_connection


def _rs():  # imported on use: the simulator and the tests of other drivers do not need librealsense
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise DeviceError("pyrealsense2 is not installed: pip install 'densepack[hardware]'") from None
    return rs


def connected_serials() -> list[str]:
    rs = _rs()
    return [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]


class RealSenseCamera(Device):
    """Implements robot.base.Camera on a RealSense (live by serial, or a recording)."""

    def __init__(self, config: RealSenseConfig) -> None:
        super().__init__()
        self.config = config
        self.name = config.name
        self._pipeline = None
        self._align = None
        self.depth_scale = 0.001
        self.K = np.eye(3)
        self.serial: str | None = None

    def connect(self) -> None:
        rs, c = _rs(), self.config
        cfg = rs.config()
        if c.playback:
            cfg.enable_device_from_file(c.playback, repeat_playback=True)
        elif c.serial:
            found = connected_serials()
            if c.serial not in found:
                raise DeviceError(
                    f"RealSense {c.name!r}: serial {c.serial} is not connected (found: {', '.join(found) or 'none'})"
                )
            cfg.enable_device(c.serial)
            cfg.enable_stream(rs.stream.depth, c.width, c.height, rs.format.z16, c.fps)
            cfg.enable_stream(rs.stream.color, c.width, c.height, rs.format.rgb8, c.fps)
        else:
            raise DeviceError(f"RealSense {c.name!r}: set its serial or a playback file in the config")
        pipeline = rs.pipeline()
        try:
            profile = pipeline.start(cfg)
        except RuntimeError as err:
            raise DeviceError(f"RealSense {c.name!r} did not start: {err}") from None
        device = profile.get_device()
        if c.playback:
            device.as_playback().set_real_time(False)  # every recorded frame, in order
        self.serial = device.get_info(rs.camera_info.serial_number)
        depth_sensor = device.first_depth_sensor()
        if depth_sensor.supports(rs.option.depth_units):
            self.depth_scale = float(depth_sensor.get_option(rs.option.depth_units))
        color = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.K = np.array([[color.fx, 0.0, color.ppx], [0.0, color.fy, color.ppy], [0.0, 0.0, 1.0]])
        self._pipeline, self._align = pipeline, rs.align(rs.stream.color)
        super().connect()

    def disconnect(self) -> None:
        if self._pipeline is not None:
            self._pipeline.stop()
        self._pipeline = None
        super().disconnect()

    @requires_connection
    def capture(self, *, color: bool = True, depth: bool = True) -> CameraFrame:
        assert self._pipeline is not None and self._align is not None
        try:
            frames = self._pipeline.wait_for_frames(int(self.config.timeout * 1000))
        except RuntimeError as err:
            wait = f"{self.config.timeout:.1f} s"
            raise CameraFault(f"camera {self.name!r} gave no frame within {wait} ({err})") from None
        frames = self._align.process(frames)
        rgb = z = None
        if color:
            c = frames.get_color_frame()
            if not c:
                raise CameraFault(f"camera {self.name!r} returned no colour image")
            rgb = np.asanyarray(c.get_data()).copy()
        if depth:
            d = frames.get_depth_frame()
            if not d:
                raise CameraFault(f"camera {self.name!r} returned no depth")
            z = np.asanyarray(d.get_data()).astype(np.float32) * np.float32(self.depth_scale)
        return CameraFrame(rgb, z, self.K.copy(), frames.get_timestamp() / 1000.0)

    def captures(self, count: int, *, color: bool = True, depth: bool = True) -> Iterator[CameraFrame]:
        for _ in range(count):
            yield self.capture(color=color, depth=depth)
