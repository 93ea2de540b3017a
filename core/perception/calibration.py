"""Camera extrinsics from one ArUco marker of known pose: detect, solve (SQPnP), average in SE(3);
then levelled on the table the camera sees in depth."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from core.geometry import transform_points
from core.perception.clouds import fit_plane
from core.perception.errors import CalibrationError


def marker_dictionary(name: str) -> cv2.aruco.Dictionary:
    try:
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    except AttributeError:
        raise ValueError(f"unknown ArUco dictionary {name!r} (e.g. DICT_4X4_50)") from None


def detect_marker(color: np.ndarray, dictionary: str, marker_id: int) -> np.ndarray | None:
    """(4, 2) corner pixels of marker `marker_id` (top-left, top-right, bottom-right, bottom-left
    as printed), sub-pixel refined; None when it is not in the image."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(marker_dictionary(dictionary), params)
    gray = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY) if color.ndim == 3 else color
    corners, ids, _ = detector.detectMarkers(gray)
    if ids is None:
        return None
    for c, i in zip(corners, ids.ravel(), strict=True):
        if int(i) == marker_id:
            return np.asarray(c, np.float64).reshape(4, 2)
    return None


def marker_frame(position: Sequence[float], yaw: float) -> np.ndarray:
    """T_base_marker of a marker lying flat at `position` (its centre), turned by `yaw` about z:
    x right and y up as printed, z out of the table."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = position
    return T


def marker_corners_3d(length: float) -> np.ndarray:
    """The marker's corners in its own frame (x right, y up as printed, z out of the surface)."""
    h = length / 2
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def marker_pose(corners: np.ndarray, K: np.ndarray, length: float, dist: np.ndarray | None = None) -> np.ndarray:
    """T_cam_marker from the four corner pixels (SQPnP)."""
    ok, rvec, tvec = cv2.solvePnP(
        marker_corners_3d(length), corners, K, np.zeros(5) if dist is None else dist, flags=cv2.SOLVEPNP_SQPNP
    )
    if not ok:
        raise ValueError("SQPnP found no solution")
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return T


def mean_pose(poses: Iterable[np.ndarray]) -> np.ndarray:
    """Average of rigid transforms: the chordal L2 mean of the rotations, the mean translation."""
    Ts = np.asarray(list(poses))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_matrix(Ts[:, :3, :3]).mean().as_matrix()
    T[:3, 3] = Ts[:, :3, 3].mean(axis=0)
    return T


def camera_extrinsics(
    camera: str,
    colors: Iterable[np.ndarray],
    K: np.ndarray,
    T_base_marker: np.ndarray,
    *,
    dictionary: str,
    marker_id: int,
    length: float,
    dist: np.ndarray | None = None,
) -> np.ndarray:
    """T_base_cam of `camera` from repeated colour captures of the marker at T_base_marker.

    Every capture that shows the marker gives T_cam_marker; their SE(3) mean is inverted. Raises
    CalibrationError naming the camera when no capture shows it."""
    estimates, seen = [], 0
    for seen, color in enumerate(colors, start=1):  # noqa: B007 - counts the captures
        corners = detect_marker(color, dictionary, marker_id)
        if corners is not None:
            estimates.append(marker_pose(corners, K, length, dist))
    if not estimates:
        raise CalibrationError(camera, f"marker {dictionary} #{marker_id} not visible in any of {seen} captures")
    return T_base_marker @ np.linalg.inv(mean_pose(estimates))


def level_on_table(
    T_base_cam: np.ndarray,
    points_cam: np.ndarray,
    pivot: np.ndarray,
    *,
    band: float,
    distance: float,
    iterations: int,
    table_z: float | None = None,
    seed: int = 0,
) -> np.ndarray:
    """T_base_cam turned about the table point under `pivot` (base; the marker centre) so the
    table plane its depth shows is level, as the marker frame already assumes (z out of the table).

    Four corners of one marker leave the camera's tilt uncertain by tenths of a degree, which
    tilts a 30 cm container floor by a millimetre or more; the table plane is fitted on thousands
    of depth points. Turning about the marker keeps what the marker fixes best: where it is, and
    the camera's heading. `band`: only points this close to z = 0
    (as first calibrated) are the table's candidates. `table_z`: where the table is known to be;
    the camera is then also moved along base z until its depth puts the table there."""
    P = transform_points(T_base_cam, points_cam)
    near = P[np.abs(P[:, 2]) < band]
    try:
        plane = fit_plane(near, distance, iterations, seed=seed)
    except ValueError:  # too few table points, or none that span a plane: the marker pose stands
        return T_base_cam
    n = plane[:3]
    axis = np.cross(n, [0.0, 0.0, 1.0])
    s = float(np.linalg.norm(axis))
    R = Rotation.from_rotvec(axis / s * np.arcsin(min(s, 1.0))).as_matrix() if s > 1e-12 else np.eye(3)
    under = pivot - n * (pivot @ n + plane[3])  # the table under the pivot: turning about it keeps it
    C = np.eye(4)
    C[:3, :3] = R
    C[:3, 3] = under - R @ under
    if table_z is not None:
        C[2, 3] += table_z - under[2]
    return C @ T_base_cam
