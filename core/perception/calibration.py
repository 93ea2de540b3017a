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
    """OpenCV's predefined ArUco dictionary `name`; ValueError naming it when OpenCV has none."""
    value = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(value, int):
        raise ValueError(f"unknown ArUco dictionary {name!r} (e.g. DICT_4X4_50)")
    return cv2.aruco.getPredefinedDictionary(value)


#: the dictionaries a marker not found is looked for in, to say which one it is (printed from
#: another dictionary than the config names, it reads as "not visible" with the marker in view)
OTHER_DICTIONARIES = ("DICT_4X4_50", "DICT_5X5_50", "DICT_6X6_50", "DICT_7X7_50", "DICT_ARUCO_ORIGINAL")


def _markers(color: np.ndarray, dictionary: str) -> list[tuple[int, np.ndarray]]:
    """(id, (4, 2) corner pixels) of each marker of `dictionary` in the image, sub-pixel refined."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(marker_dictionary(dictionary), params)
    gray = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY) if color.ndim == 3 else color
    corners, ids, _ = detector.detectMarkers(gray)
    if ids is None:
        return []
    return [(int(i), np.asarray(c, np.float64).reshape(4, 2)) for c, i in zip(corners, ids.ravel(), strict=True)]


def detect_marker(color: np.ndarray, dictionary: str, marker_id: int) -> np.ndarray | None:
    """(4, 2) corner pixels of marker `marker_id` (top-left, top-right, bottom-right, bottom-left
    as printed), sub-pixel refined; None when it is not in the image."""
    return next((c for i, c in _markers(color, dictionary) if i == marker_id), None)


def markers_in_view(color: np.ndarray, dictionary: str) -> str:
    """What markers the image shows instead, in words (for a marker not found): others of the
    dictionary, else those of another dictionary; "" when it shows none."""
    for other in (dictionary, *(d for d in OTHER_DICTIONARIES if d != dictionary)):
        ids = sorted({i for i, _ in _markers(color, other)})
        if ids:
            setting = "id" if other == dictionary else "dictionary"
            return f"it sees {other} {', '.join(f'#{i}' for i in ids)}: is perception.marker.{setting} right?"
    return ""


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
    estimates, seen, last = [], 0, None
    for seen, color in enumerate(colors, start=1):  # noqa: B007 - counts the captures
        corners = detect_marker(color, dictionary, marker_id)
        if corners is not None:
            estimates.append(marker_pose(corners, K, length, dist))
        last = color
    if not estimates:
        instead = markers_in_view(last, dictionary) if last is not None else ""
        raise CalibrationError(
            camera,
            f"marker {dictionary} #{marker_id} not visible in any of {seen} captures"
            + (f"; {instead}" if instead else ""),
        )
    return T_base_marker @ np.linalg.inv(mean_pose(estimates))


#: the most a table plane may turn a marker calibration to level it: the marker's four corners
#: leave tenths of a degree; more means the plane found is not the table (a box side, a wall)
MAX_LEVEL_TILT = np.radians(3.0)

#: the depth at the marker must agree with the distance its image gives within this factor
DEPTH_SCALE_TOLERANCE = 1.25


class LevellingError(ValueError):
    """The table a camera's depth shows cannot level its marker calibration."""


#: directions around the marker the table's depth is read in when the marker returns none
RING_SAMPLES = 16


def _depth_near(depth: np.ndarray, K: np.ndarray, p: np.ndarray) -> float | None:
    """The median depth (0: none) of the 7 x 7 pixels about camera point p's image; None where
    it has none, or p is behind the camera."""
    if p[2] <= 0:
        return None
    u, v = np.round((K @ p)[:2] / p[2]).astype(int)
    h, w = depth.shape
    if not (0 <= u < w and 0 <= v < h):  # off the image (a negative slice end reads its far side)
        return None
    window = depth[max(v - 3, 0) : min(v + 4, h), max(u - 3, 0) : min(u + 4, w)]
    seen = window[window > 0]
    return float(np.median(seen)) if seen.size else None


def check_depth_scale(
    camera: str, depth: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray, marker: np.ndarray, length: float = 0.0
) -> None:
    """CalibrationError when the depth image (metres) at the marker centre (base) disagrees with
    the distance the marker's image gives (T_base_cam): depth in millimetres, or a wrong depth
    scale, would otherwise calibrate and then see no table, or a container a thousand times away.
    Where the marker returns no depth (a glossy or laminated print), the table around it is read
    instead, `length` (the marker's side) from its centre: beyond its white border."""
    T_cam_base = np.linalg.inv(T_base_cam)
    centre = np.asarray(marker, float)
    p = transform_points(T_cam_base, centre[None])[0]
    if p[2] <= 0:
        return  # behind the camera: the marker solve already failed, or the pose is wrong in a way this cannot tell
    where, reads, expected = "at the marker", _depth_near(depth, K, p), float(p[2])
    ratio = None if reads is None else reads / expected
    if reads is None and length > 0:
        angles = np.arange(RING_SAMPLES) * (2 * np.pi / RING_SAMPLES)
        ring = centre + length * np.c_[np.cos(angles), np.sin(angles), np.zeros(RING_SAMPLES)]
        pairs = [(r, q[2]) for q in transform_points(T_cam_base, ring) if (r := _depth_near(depth, K, q)) is not None]
        if pairs:
            where = "on the table beside the marker"
            reads, expected = float(np.median([r for r, _ in pairs])), float(np.median([e for _, e in pairs]))
            ratio = float(np.median([r / e for r, e in pairs]))
    if reads is None or ratio is None:
        return  # no depth on the marker or around it: levelling judges the depth
    if not 1 / DEPTH_SCALE_TOLERANCE < ratio < DEPTH_SCALE_TOLERANCE:
        raise CalibrationError(
            camera,
            f"its depth {where} reads {reads:.4g} m, but the marker's image puts it {expected:.3f} m "
            f"away ({ratio:.4g} times): depth frames must be in metres (a raw z16 or 16UC1 image is in "
            "millimetres; or the depth scale is wrong)",
        )


def table_plane(
    T_base_cam: np.ndarray,
    points_cam: np.ndarray,
    table_z: float,
    *,
    band: float,
    distance: float,
    iterations: int,
    seed: int = 0,
) -> tuple[np.ndarray, float]:
    """((4,) base, m): the plane (unit normal facing +z) of the camera's points within `band` of
    the table's height, and the median distance of those points from it (the depth's noise on
    the table); LevellingError when they hold none."""
    P = transform_points(T_base_cam, points_cam)
    near = P[np.abs(P[:, 2] - table_z) < band]
    try:
        plane = fit_plane(near, distance, iterations, seed=seed)
    except ValueError as err:
        raise LevellingError(
            f"its depth shows no table plane within {band * 1000:.0f} mm of the table's height z = {table_z:.3f} m "
            f"({err}): is the marker's z right, does the camera see the table beside the container?"
        ) from None
    return plane, float(np.median(np.abs(near @ plane[:3] + plane[3])))


def plane_change(before: np.ndarray, after: np.ndarray, at: np.ndarray) -> tuple[float, float]:
    """(tilt rad, shift m): the angle between two planes' normals, and how far the plane moved
    along its normal under `at`."""
    tilt = float(np.arccos(np.clip(before[:3] @ after[:3], -1.0, 1.0)))
    shift = abs(float(at @ after[:3] + after[3]) - float(at @ before[:3] + before[3]))
    return tilt, shift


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
    max_tilt: float = MAX_LEVEL_TILT,
) -> np.ndarray:
    """T_base_cam turned about the table point under `pivot` (base; the marker centre) so the
    table plane its depth shows is level, as the marker frame already assumes (z out of the table).

    Four corners of one marker leave the camera's tilt uncertain by tenths of a degree, which
    tilts a 30 cm container floor by a millimetre or more; the table plane is fitted on thousands
    of depth points. Turning about the marker keeps what the marker fixes best: where it is, and
    the camera's heading. `band`: only points this close to the table's height (`table_z`, else
    z = 0, as first calibrated) are its candidates. `table_z`: where the table is known to be;
    the camera is then also moved along base z until its depth puts the table there.
    LevellingError when the depth shows no table plane there, or one tilted past `max_tilt`."""
    plane, _ = table_plane(
        T_base_cam,
        points_cam,
        0.0 if table_z is None else table_z,
        band=band,
        distance=distance,
        iterations=iterations,
        seed=seed,
    )
    n = plane[:3]  # unit, facing +z
    axis = np.cross(n, [0.0, 0.0, 1.0])
    s = float(np.linalg.norm(axis))
    tilt = float(np.arcsin(min(s, 1.0)))  # the plane's tilt from the marker's table, the turn that levels it
    if tilt > max_tilt:
        raise LevellingError(
            f"the plane its depth shows at the table's height is tilted {np.degrees(tilt):.1f} degrees from the "
            f"marker's table (at most {np.degrees(max_tilt):.1f}): a box side or a wall, not the table?"
        )
    R = Rotation.from_rotvec(axis / s * tilt).as_matrix() if s > 1e-12 else np.eye(3)
    under = pivot - n * (pivot @ n + plane[3])  # the table under the pivot: turning about it keeps it
    C = np.eye(4)
    C[:3, :3] = R
    C[:3, 3] = under - R @ under
    if table_z is not None:
        C[2, 3] += table_z - under[2]
    return C @ T_base_cam
