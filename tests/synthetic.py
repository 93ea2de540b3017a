"""Synthetic camera data with known answers, shared by the perception and driver tests."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from core.geometry import transform_points
from core.perception.calibration import marker_corners_3d, marker_dictionary

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


def pose(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def marker_image(
    T_cam_marker: np.ndarray, length: float, marker_id: int = 7, K: np.ndarray = K, dictionary: str = "DICT_4X4_50"
) -> np.ndarray:
    """A grey table with the printed marker seen by pinhole camera K at T_cam_marker (exact
    homography), 640 x 480."""
    side = 600
    marker = cv2.aruco.generateImageMarker(marker_dictionary(dictionary), marker_id, side)
    corners = transform_points(T_cam_marker, marker_corners_3d(length))
    pixels = (corners @ K.T)[:, :2] / corners[:, 2:]
    src = np.array([[0, 0], [side, 0], [side, side], [0, side]], np.float32) - 0.5
    H = cv2.getPerspectiveTransform(src, pixels.astype(np.float32))
    image = np.full((480, 640), 140, np.uint8)
    warped = cv2.warpPerspective(marker, H, (640, 480), flags=cv2.INTER_AREA, borderValue=0)
    mask = cv2.warpPerspective(np.full_like(marker, 255), H, (640, 480), flags=cv2.INTER_AREA, borderValue=0)
    # a white border around the black square, as printed
    border = cv2.warpPerspective(
        np.full_like(marker, 255), H @ cv2.getPerspectiveTransform(src, src * 1.3 - 0.15 * side), (640, 480)
    )
    image[border > 0] = 255
    image[mask > 128] = warped[mask > 128]
    return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
