"""Write a RealSense recording from synthetic frames through librealsense's own software device
and recorder, so the driver under test reads a file exactly as a real camera would have made."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pyrealsense2 as rs


def record(
    path: Path, K: np.ndarray, frames: list[tuple[np.ndarray, np.ndarray]], serial: str = "000000000001"
) -> Path:
    """`frames`: (depth in metres (H, W), colour RGB (H, W, 3) uint8) pairs; 1 mm depth units."""
    H, W = frames[0][0].shape
    device = rs.software_device()
    device.register_info(rs.camera_info.serial_number, serial)
    device.register_info(rs.camera_info.name, "Intel RealSense D415 (software)")
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = W, H, K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5

    def stream(kind, uid: int, bpp: int, fmt):
        s = rs.video_stream()
        s.type, s.index, s.uid, s.width, s.height, s.fps, s.bpp, s.fmt, s.intrinsics = (
            kind,
            0,
            uid,
            W,
            H,
            30,
            bpp,
            fmt,
            intr,
        )
        return s

    depth_sensor, color_sensor = device.add_sensor("Stereo Module"), device.add_sensor("RGB Camera")
    depth_profile = depth_sensor.add_video_stream(stream(rs.stream.depth, 0, 2, rs.format.z16))
    color_profile = color_sensor.add_video_stream(stream(rs.stream.color, 1, 3, rs.format.rgb8))
    depth_sensor.add_read_only_option(rs.option.depth_units, 0.001)
    same_place = rs.extrinsics()
    same_place.rotation, same_place.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0]
    depth_profile.register_extrinsics_to(color_profile, same_place)
    recorder = rs.recorder(str(path), device)
    sink = rs.frame_queue(100)
    for sensor, profile in ((depth_sensor, depth_profile), (color_sensor, color_profile)):
        sensor.open(profile)
        sensor.start(sink)
    for i, (depth, color) in enumerate([frames[0], *frames]):  # the first pair primes the recorder
        for sensor, profile, pixels, bpp in (
            (depth_sensor, depth_profile, np.round(depth / 0.001).astype(np.uint16), 2),
            (color_sensor, color_profile, np.ascontiguousarray(color, np.uint8), 3),
        ):
            f = rs.software_video_frame()
            f.pixels, f.stride, f.bpp, f.timestamp = pixels, W * bpp, bpp, i * 1000.0 / 30
            f.domain, f.frame_number, f.profile = (
                rs.timestamp_domain.hardware_clock,
                i,
                profile.as_video_stream_profile(),
            )
            sensor.on_video_frame(f)
        time.sleep(0.04)
    for sensor in (depth_sensor, color_sensor):
        sensor.stop()
        sensor.close()
    del recorder
    return path
