"""The perception pipeline's pure functions on synthetic arrays with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

from core.geometry import tilt_between, transform_points
from core.perception.calibration import (
    LevellingError,
    _depth_near,
    camera_extrinsics,
    check_depth_scale,
    detect_marker,
    level_on_table,
    marker_frame,
    mean_pose,
)
from core.perception.clouds import (
    above_plane,
    clusters,
    depth_over_captures,
    depth_to_points,
    edge_distance,
    fit_plane,
    limit_threads,
    other_objects,
    register_depth,
    settle_flying_pixels,
    span,
    stray_pieces,
)
from core.perception.errors import CalibrationError, ObjectsTouching, UnrecognisedObject
from core.perception.identify import (
    _rest_tilt,
    _turned_towards_a_rest,
    identify,
    match_model,
    model_library,
    near_a_rest,
    refine_pose,
    visible_points,
)
from core.perception.metrics import Symmetry, pose_error, symmetries, tilt_up_to_symmetry
from core.perception.tracking import TRACK_DISTANCE, View, track, track_placed
from tests.synthetic import K, marker_image, pose


@pytest.fixture(autouse=True)
def _one_open3d_thread():
    # as CameraPerception runs open3d (perception.threads = 1): on more threads its RANSAC and
    # ICP vary from call to call (a levelled tilt read 0.015 deg or 0.033 deg on two threads),
    # and each test here would pass or fail by what ran before it
    limit_threads(1)


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(Ra.T @ Rb).magnitude()))


def test_mean_pose_recovers_the_pose_that_noisy_estimates_scatter_around():
    rng = np.random.default_rng(0)
    truth = pose([0.3, -0.2, 1.0], [0.4, 0.1, 0.6])
    noisy = [truth @ pose(rng.normal(0, 0.01, 3), rng.normal(0, 0.002, 3)) for _ in range(200)]
    mean = mean_pose(noisy)
    assert np.linalg.norm(mean[:3, 3] - truth[:3, 3]) < 0.0005
    assert _angle_deg(mean[:3, :3], truth[:3, :3]) < 0.15
    assert np.allclose(mean[:3, :3] @ mean[:3, :3].T, np.eye(3), atol=1e-9)


def test_extrinsics_from_a_marker_image_match_the_camerapose():
    T_base_marker = marker_frame((0.7, 0.1, 0.0), 0.4)
    T_cam_marker = pose([2.4, 0.3, 0.2], [0.02, -0.03, 0.75])
    image = marker_image(T_cam_marker, 0.16)
    corners = detect_marker(image, "DICT_4X4_50", 7)
    assert corners is not None
    T = camera_extrinsics("cam", [image] * 3, K, T_base_marker, dictionary="DICT_4X4_50", marker_id=7, length=0.16)
    truth = T_base_marker @ np.linalg.inv(T_cam_marker)
    assert np.linalg.norm(T[:3, 3] - truth[:3, 3]) < 0.003
    assert _angle_deg(T[:3, :3], truth[:3, :3]) < 0.3


def test_a_marker_that_no_capture_shows_is_a_calibration_error_naming_the_camera():
    blank = np.full((480, 640, 3), 140, np.uint8)
    other = marker_image(pose([2.4, 0.3, 0.2], [0.0, 0.0, 0.75]), 0.16, marker_id=3)
    with pytest.raises(CalibrationError, match=r"camera 'left'.*DICT_4X4_50 #7 not visible in any of 2 captures"):
        camera_extrinsics("left", [blank, other], K, np.eye(4), dictionary="DICT_4X4_50", marker_id=7, length=0.16)


def test_a_marker_of_another_id_or_dictionary_in_view_is_named_with_the_setting_to_check():
    # "not visible" with the marker plainly in view, printed as #3 or from the 5x5 dictionary
    T = pose([2.4, 0.3, 0.2], [0.0, 0.0, 0.75])
    blank = np.full((480, 640, 3), 140, np.uint8)
    for image, said in [
        (marker_image(T, 0.16, marker_id=3), "; it sees DICT_4X4_50 #3: is perception.marker.id right?"),
        (
            marker_image(T, 0.16, dictionary="DICT_5X5_50"),
            "; it sees DICT_5X5_50 #7: is perception.marker.dictionary right?",
        ),
        (blank, ""),
    ]:
        with pytest.raises(CalibrationError) as err:
            camera_extrinsics("left", [image], K, np.eye(4), dictionary="DICT_4X4_50", marker_id=7, length=0.16)
        assert str(err.value).endswith(f"#7 not visible in any of 1 captures{said}")


def test_a_camera_tilted_off_by_the_marker_is_levelled_on_the_table_and_keeps_its_heading():
    # a camera a metre from the marker, its marker calibration 0.4 deg off in tilt and 0.1 deg in
    # heading: one side of a 30 cm container floor reads 2 mm high. The table it sees in depth
    # (noisy, with a box standing on it) levels it; the heading, which the table cannot tell, stays.
    rng = np.random.default_rng(3)
    pivot = np.array([0.66, 0.0, 0.0])
    truth = pose([-2.3, 0.0, 0.0], [0.48, -0.65, 0.65])  # looking down at the table from one side
    off = pose([np.radians(0.3), np.radians(-0.25), np.radians(0.1)], [0.0, 0.0, 0.0])
    believed = np.eye(4)
    believed[:3, :3] = off[:3, :3]
    believed[:3, 3] = pivot - off[:3, :3] @ pivot  # the error turns about the marker
    believed = believed @ truth
    table = np.c_[rng.uniform(0.2, 0.9, 20000), rng.uniform(-0.5, 0.5, 20000), rng.normal(0.0, 0.0007, 20000)]
    box = np.c_[rng.uniform(0.3, 0.4, 3000), rng.uniform(0.2, 0.3, 3000), rng.uniform(0.0, 0.015, 3000)]
    points_cam = transform_points(np.linalg.inv(truth), np.r_[table, box])
    levelled = level_on_table(believed, points_cam, pivot, band=0.02, distance=0.003, iterations=300)

    def tilt_deg(T: np.ndarray) -> float:  # the angle between where it believes base z and where it is
        z = (T[:3, :3] @ truth[:3, :3].T)[:, 2]
        return float(np.degrees(np.arccos(np.clip(z[2], -1.0, 1.0))))

    assert tilt_deg(believed) > 0.35 and tilt_deg(levelled) < 0.03
    heading = Rotation.from_matrix(levelled[:3, :3] @ truth[:3, :3].T).as_rotvec()[2]
    assert np.degrees(heading) == pytest.approx(0.1, abs=0.02)
    assert np.allclose(transform_points(levelled @ np.linalg.inv(believed), pivot[None])[0], pivot, atol=1e-6)
    assert np.linalg.norm(levelled[:3, 3] - truth[:3, 3]) < 0.35 * np.linalg.norm(believed[:3, 3] - truth[:3, 3])
    # believed 1.5 mm high as well: where the table is known to be, the depth puts it there
    high = believed.copy()
    high[2, 3] += 0.0015
    lowered = level_on_table(high, points_cam, pivot, band=0.02, distance=0.003, iterations=300, table_z=0.0)
    assert tilt_deg(lowered) < 0.03 and abs(lowered[2, 3] - truth[2, 3]) < 0.0002
    kept = level_on_table(high, points_cam, pivot, band=0.02, distance=0.003, iterations=300)
    assert kept[2, 3] - truth[2, 3] > 0.001  # without it, the height stays the marker's


def test_the_depth_over_captures_keeps_steady_pixels_and_drops_those_mostly_lost():
    frames = np.full((10, 2, 2), 0.5, np.float32)
    frames[:, 0, 0] += np.linspace(-0.01, 0.01, 10)  # noisy but always there
    frames[:3, 0, 1] = 0.0  # lost in 3 of 10: kept, from the 7 returns
    frames[:6, 1, 0] = 0.0  # lost in 6 of 10: dropped
    avg = depth_over_captures(frames, 0.5)
    assert avg[0, 0] == pytest.approx(0.5, abs=1e-6)
    assert avg[0, 1] == pytest.approx(0.5) and avg[1, 0] == 0.0 and avg[1, 1] == pytest.approx(0.5)


def test_a_pixel_flipping_between_two_surfaces_takes_one_of_them_never_their_mean():
    # a silhouette pixel of a real D4xx returns the part in some captures and the floor behind it
    # in others: their mean (0.64 m here) is a point in mid-air, which the planner steers round
    frames = np.full((10, 1, 3), 0.6, np.float32)
    frames[6:, 0, 0] = 0.7  # the part 6 times, the floor 4
    frames[5:, 0, 1] = 0.7  # an even split: the nearer, which reads no column lower than it is
    frames[:, 0, 2] += np.linspace(-0.004, 0.004, 10, dtype=np.float32)  # noise on one surface
    depth = depth_over_captures(frames, 0.5)
    assert depth[0, 0] == pytest.approx(0.6) and depth[0, 1] == pytest.approx(0.6)
    assert depth[0, 2] == pytest.approx(0.6, abs=1e-6)


def test_the_depth_over_captures_takes_nan_and_inf_as_no_return():
    # a ROS 32FC1 image marks its holes NaN: a pixel that lost some captures keeps the others
    frames = np.full((10, 2, 2), 0.5, np.float32)
    frames[:3, 0, 0] = np.nan
    frames[:2, 0, 1] = np.inf
    frames[:6, 1, 0] = np.nan  # lost in 6 of 10: dropped
    avg = depth_over_captures(frames, 0.5)
    assert np.isfinite(avg).all()
    assert avg[0, 0] == pytest.approx(0.5) and avg[0, 1] == pytest.approx(0.5)
    assert avg[1, 0] == 0.0 and avg[1, 1] == pytest.approx(0.5)


def _camera_over_a_table(table_z: float, rng: np.random.Generator):
    """A camera's true pose, the marker calibration of it 0.3 deg off in tilt (turned about the
    marker, `pivot`), and what its depth sees: a table at `table_z` with a 12 cm cabinet on it."""
    pivot = np.array([0.66, 0.0, table_z])
    truth = pose([-2.3, 0.0, 0.0], [0.48, -0.65, 0.65 + table_z])
    off = pose([np.radians(0.3), np.radians(-0.25), 0.0], [0.0, 0.0, 0.0])
    believed = np.eye(4)
    believed[:3, :3] = off[:3, :3]
    believed[:3, 3] = pivot - off[:3, :3] @ pivot
    believed = believed @ truth
    table = np.c_[rng.uniform(0.2, 0.9, 20000), rng.uniform(-0.5, 0.5, 20000), rng.normal(table_z, 0.0007, 20000)]
    side = np.c_[np.full(4000, 0.85), rng.uniform(0.2, 0.4, 4000), table_z + rng.uniform(0.0, 0.12, 4000)]
    return truth, believed, pivot, transform_points(np.linalg.inv(truth), np.r_[table, side])


def _tilt_deg(T: np.ndarray, truth: np.ndarray) -> float:
    z = (T[:3, :3] @ truth[:3, :3].T)[:, 2]
    return float(np.degrees(np.arccos(np.clip(z[2], -1.0, 1.0))))


def test_a_table_below_the_robot_base_is_levelled_at_its_own_height():
    # a Panda on a 30 mm plate: the table (and the marker) at base z = -0.03; the band around
    # z = 0 held only the cabinet's side, and levelling turned the camera onto it
    truth, believed, pivot, points_cam = _camera_over_a_table(-0.03, np.random.default_rng(6))
    levelled = level_on_table(believed, points_cam, pivot, band=0.02, distance=0.003, iterations=300, table_z=-0.03)
    assert _tilt_deg(believed, truth) > 0.3 and _tilt_deg(levelled, truth) < 0.03
    assert abs(levelled[2, 3] - truth[2, 3]) < 0.0005


def test_a_plane_that_is_not_the_table_is_refused_not_levelled_on():
    truth, believed, pivot, points_cam = _camera_over_a_table(0.0, np.random.default_rng(7))
    P = transform_points(truth, points_cam)
    wall_only = points_cam[np.abs(P[:, 0] - 0.85) < 1e-9]  # the cabinet side, the table out of view
    with pytest.raises(
        LevellingError, match=r"plane its depth shows at the table's height is tilted (89|90)\.\d degrees"
    ):
        level_on_table(believed, wall_only, pivot, band=0.02, distance=0.003, iterations=300, table_z=0.0)
    with pytest.raises(LevellingError, match=r"no table plane within 20 mm of the table's height z = -0\.080 m"):
        level_on_table(believed, points_cam, pivot, band=0.02, distance=0.003, iterations=300, table_z=-0.08)


def test_depth_that_disagrees_with_the_marker_distance_names_the_units():
    T_base_cam = pose([-2.3, 0.0, 0.0], [0.48, -0.65, 0.65])
    marker = np.array([0.66, 0.0, 0.0])
    distance = transform_points(np.linalg.inv(T_base_cam), marker[None])[0, 2]
    depth = np.full((480, 640), distance, np.float32)
    check_depth_scale("d415", depth, K, T_base_cam, marker)  # metres: agrees
    with pytest.raises(
        CalibrationError,
        match=rf"camera 'd415' failed: its depth at the marker reads {distance * 1000:.4g} m, but the marker's "
        rf"image puts it {distance:.3f} m away \(1000 times\): depth frames must be in metres \(a raw z16",
    ):
        check_depth_scale("d415", depth * 1000, K, T_base_cam, marker)


def test_depth_in_millimetres_is_caught_on_the_table_where_a_glossy_marker_returns_no_depth():
    # the check returned unseen where the marker had no depth, and levelling then blamed the
    # marker's z ("no table plane within 20 mm ... is the marker's z right")
    T_base_cam = pose([-2.3, 0.0, 0.0], [0.48, -0.65, 0.65])
    marker = np.array([0.66, 0.0, 0.0])
    T_cam_base = np.linalg.inv(T_base_cam)
    v, u = np.mgrid[0:480, 0:640]
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    origin, normal = T_cam_base[:3, 3], T_cam_base[:3, 2]  # the table z = 0 in the camera frame
    z = ((normal @ origin) / (normal @ rays)).reshape(480, 640)  # each pixel's depth on the table
    depth = z.astype(np.float32)
    centre = K @ transform_points(T_cam_base, marker[None])[0]
    cu, cv = centre[:2] / centre[2]
    depth[(np.abs(u - cu) < 40) & (np.abs(v - cv) < 40)] = 0.0  # the marker's print: no return
    check_depth_scale("d415", depth, K, T_base_cam, marker, 0.16)  # metres: agrees
    # a ring sample off the image reads nothing (a negative slice end read the image's far side)
    assert _depth_near(depth, K, np.array([-1.0, 0.0, 1.0])) is None  # u = -280
    assert _depth_near(depth, K, np.array([0.0, 0.0, 1.0])) == pytest.approx(depth[240, 320], rel=0.01)
    check_depth_scale("d415", depth * 1000, K, T_base_cam, marker)  # without its length: unseen, as before
    with pytest.raises(
        CalibrationError, match=r"its depth on the table beside the marker reads 917\.\d m, .*\(99\d\.\d times\)"
    ):
        check_depth_scale("d415", depth * 1000, K, T_base_cam, marker, 0.16)


def test_back_projection_inverts_the_pinhole_projection():
    rng = np.random.default_rng(1)
    depth = np.zeros((480, 640), np.float32)
    uv = rng.integers([0, 0], [640, 480], (50, 2))
    depth[uv[:, 1], uv[:, 0]] = rng.uniform(0.4, 1.5, 50)
    points = depth_to_points(depth, K)
    projected = (points @ K.T)[:, :2] / points[:, 2:]
    assert len(points) == len(np.unique(uv, axis=0))
    assert np.allclose(np.sort(projected[:, 0]), np.sort(np.unique(uv, axis=0)[:, 0]), atol=1e-4)


def _pinhole_rays(K: np.ndarray, size: tuple[int, int], offset: float) -> np.ndarray:
    v, u = np.mgrid[0 : size[1], 0 : size[0]] + offset
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], axis=-1)


def _plane_depth(K: np.ndarray, size: tuple[int, int], normal: np.ndarray, d: float) -> np.ndarray:
    """The z a pinhole camera sees of the plane normal . p = d, at every pixel centre."""
    return d / (_pinhole_rays(K, size, 0.0) @ normal)


def test_registered_depth_is_the_plane_the_other_camera_sees_and_a_finer_image_has_no_holes():
    # a 320 x 240 depth camera 59 mm beside a 640 x 480 colour camera, turned 2 degrees
    K_depth = np.array([[190.0, 0.0, 160.0], [0.0, 190.0, 120.0], [0.0, 0.0, 1.0]])
    T_color_depth = pose([0.0, 0.035, 0.0], [0.059, 0.0, 0.0])
    normal, d = np.array([0.2, -0.1, 1.0]), 0.8  # in the depth camera's frame
    depth = _plane_depth(K_depth, (320, 240), normal, d)
    corners = np.stack([_pinhole_rays(K_depth, (320, 240), o) for o in (-0.5, 0.5)])
    seen = register_depth(depth, corners, T_color_depth, K, (640, 480))
    # the same plane in the colour camera's frame
    R, t = T_color_depth[:3, :3], T_color_depth[:3, 3]
    truth = _plane_depth(K, (640, 480), R @ normal, d + (R @ normal) @ t)
    inside = np.zeros((480, 640), bool)
    inside[20:-20, 40:-40] = True  # away from where the depth camera's view ends
    assert seen.shape == (480, 640) and np.all(seen[inside] > 0)  # each depth pixel covers 2 x 2
    assert np.percentile(np.abs(seen - truth)[inside], 99) < 0.002
    # without the extrinsics, the same depth lands 59 mm off
    assert np.median(np.abs(register_depth(depth, corners, np.eye(4), K, (640, 480)) - truth)[inside]) > 0.005


def test_where_two_surfaces_land_on_one_pixel_registration_keeps_the_nearer():
    rays = np.stack([_pinhole_rays(K, (640, 480), o) for o in (-0.5, 0.5)])
    depth = np.full((480, 640), 1.0)
    depth[200:280, 280:360] = 0.5  # a box in front of a wall
    depth[:10] = 0.0  # no return
    # seen from 10 cm to the right, the box moves 600 * 0.1 / 0.5 = 120 px left, the wall 60 px
    seen = register_depth(depth, rays, pose([0, 0, 0], [-0.1, 0.0, 0.0]), K, (640, 480))
    assert np.all(seen[:10] == 0)
    assert np.all(seen[205:275, 165:235] == 0.5)  # the box over the wall pixels that land there
    assert np.all(seen[205:275, 100:155] == 1.0)
    assert np.all(seen[205:275, 245:295] == 0)  # wall the box hid from the depth camera: not made up


def test_the_table_plane_is_found_and_only_what_stands_on_it_remains():
    rng = np.random.default_rng(2)
    table = np.column_stack([rng.uniform(0, 0.6, 6000), rng.uniform(-0.3, 0.3, 6000), rng.normal(0.01, 0.0008, 6000)])
    box = rng.uniform([0.2, 0.0, 0.02], [0.26, 0.05, 0.08], (800, 3))
    plane = fit_plane(np.vstack([table, box]), 0.003, 200)
    assert plane[2] > 0.999 and -plane[3] / plane[2] == pytest.approx(0.01, abs=0.001)
    kept = above_plane(np.vstack([table, box]), plane, 0.004)
    assert len(kept) == pytest.approx(800, abs=10) and kept[:, 2].min() > 0.013


def test_a_seed_beyond_a_c_int_fits_the_plane_of_its_32_bit_fold():
    rng = np.random.default_rng(4)
    table = np.column_stack([rng.uniform(0, 0.6, 3000), rng.uniform(-0.3, 0.3, 3000), rng.normal(0.01, 0.0008, 3000)])
    # open3d's seed is a C int; an episode's perception seed is its own seed + 7, which may be larger
    assert np.array_equal(fit_plane(table, 0.003, 50, seed=2**40 + 5), fit_plane(table, 0.003, 50, seed=5))


def test_points_on_one_line_span_no_plane():
    with pytest.raises(ValueError, match="the 3 points span no plane"):
        fit_plane(np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]), 0.003, 50)


def test_dbscan_separates_two_objects_largest_first():
    rng = np.random.default_rng(3)
    a = rng.uniform([0, 0, 0], [0.05, 0.05, 0.05], (900, 3))
    b = rng.uniform([0.2, 0, 0], [0.23, 0.03, 0.03], (300, 3))
    found = clusters(np.vstack([b, a]), 0.01, 10)
    assert [len(c) for c in found] == [900, 300]


def _surface_patch(lo, hi, n, rng) -> np.ndarray:
    """(n, 3) points on the face y = lo[1] of the box lo..hi (metres, 1 mm thick): a cluster of
    surface as a camera on the -y side sees it."""
    return rng.uniform(lo, [hi[0], lo[1] + 0.001, hi[2]], (n, 3))


def test_a_second_object_in_the_staging_area_is_told_from_a_piece_of_the_first():
    rng = np.random.default_rng(4)
    body = _surface_patch([0.0, 0.0, 0.0], [0.08, 0.08, 0.09], 2400, rng)
    # a second object 30 mm beside it, with 70 % of its points (a duck beside a vase: 2045 of 2291)
    beside = _surface_patch([0.11, 0.0, 0.0], [0.17, 0.06, 0.05], 1700, rng)
    found = clusters(np.vstack([body, beside]), 0.008, 10)
    assert [len(c) for c in found] == [2400, 1700]
    others = other_objects(found, fraction=0.25, gap=0.03)
    assert len(others) == 1 and len(others[0]) == 1700
    # a mug's handle the depth holes cut off its body (one camera: 382 points beside 2436, 8 mm
    # off): DBSCAN keeps it apart, and it is object-sized (over min_cluster_points 150), yet a
    # piece of the one object, not a second one
    handle = _surface_patch([0.089, 0.0, 0.02], [0.10, 0.02, 0.07], 380, rng)
    found = clusters(np.vstack([body, handle]), 0.008, 10)
    assert [len(c) for c in found] == [2400, 380]
    assert other_objects(found, fraction=0.25, gap=0.03) == []
    # as small, but 40 mm away: no piece of it, another (small) object
    apart = _surface_patch([0.12, 0.0, 0.0], [0.131, 0.02, 0.05], 380, rng)
    assert len(other_objects(clusters(np.vstack([body, apart]), 0.008, 10), fraction=0.25, gap=0.03)) == 1
    assert other_objects([body], fraction=0.25, gap=0.03) == []


def test_a_piece_that_does_not_lie_on_the_identified_shape_is_another_object_beside_it():
    # a 20 mm item 20 mm beside the part passed as a piece of it (400 of 2800 points, under the
    # gap), and the fingers may meet it; a piece of the part lies on its model, the item does not
    rng = np.random.default_rng(5)
    part = _surface_patch([0.0, 0.0, 0.0], [0.15, 0.076, 0.028], 2800, rng)
    lug = _surface_patch([0.16, 0.0, 0.0], [0.17, 0.02, 0.028], 300, rng)  # the part's, seen apart
    model = np.r_[part, lug]
    lug = lug[::2] + [0, 0.0015, 0]  # as seen: fewer points, a little off
    nut = _surface_patch([0.162, 0.0, 0.05], [0.182, 0.02, 0.07], 400, rng)
    for piece, n in ((lug, 2), (nut, 2), (np.r_[lug, nut], 3)):
        found = clusters(np.vstack([part, piece]), 0.008, 10)
        assert len(found) == n and other_objects(found, fraction=0.25, gap=0.03) == []
    assert stray_pieces([lug], model, 0.008) == []
    (stray,) = stray_pieces([lug, nut], model, 0.008)
    assert stray is nut
    assert stray_pieces([], model, 0.008) == []


def _box(extents, centre=(0, 0, 0)) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents)
    mesh.apply_translation(np.asarray(centre) + [0, 0, extents[2] / 2])
    return mesh


@pytest.fixture(scope="module")
def library():
    shapes = [
        ("box", _box((0.09, 0.05, 0.04))),
        ("cylinder", trimesh.creation.cylinder(0.03, 0.08).apply_translation([0, 0, 0.04])),
        ("flat", _box((0.12, 0.08, 0.02))),
        ("twin", _box((0.09, 0.05, 0.04))),  # same mesh as "box": one model, two ids
    ]
    return model_library(shapes, 0.002)


def _observe(model, T_base_obj, viewpoints, rng, noise=0.0007) -> np.ndarray:
    """A synthetic view: noisy samples of every model point that faces a viewpoint at any angle,
    with nothing of the model in between, and stands above the table (a kinder camera than
    identification assumes, see SEEN_COS)."""
    seen = visible_points(model, T_base_obj, viewpoints, 0.0, min_cos=0.0)
    return seen[rng.choice(len(seen), min(1200, len(seen)), replace=False)] + rng.normal(
        0, noise, (min(1200, len(seen)), 3)
    )


#: where the two cameras stand, base
VIEWPOINTS = np.array([[0.9, -0.3, 0.6], [0.9, 0.6, 0.6]])


def _identify(cluster, library):
    """The station's identification settings (config/default.yaml)."""
    return identify(
        cluster,
        library,
        table_z=0.0,
        viewpoints=VIEWPOINTS,
        yaws=12,
        max_distance=0.015,
        iterations=40,
        unrecognised=0.004,
        touching_margin=0.01,
    )


def test_a_side_seen_at_a_grazing_angle_is_not_counted_as_seen(library):
    # the box's +x side (normal along x) seen from a camera 76 deg off that normal is left out;
    # from 74 deg it counts, as do the top's points, seen from 14-16 deg off vertical
    box = library[0]
    side = np.abs(box.points[:, 0] - box.points[:, 0].max()) < 1e-6
    top = np.abs(box.points[:, 2] - box.points[:, 2].max()) < 1e-6
    for degrees, counted in ((76.0, False), (74.0, True)):
        a = np.radians(degrees)
        eye = np.array([[10 * np.cos(a), 0.0, 10 * np.sin(a)]])  # far: one direction for every point
        seen = {tuple(p) for p in np.round(visible_points(box, np.eye(4), eye, -1.0), 9)}
        assert all((tuple(p) in seen) == counted for p in np.round(box.points[side], 9))
        assert all(tuple(p) in seen for p in np.round(box.points[top], 9))


def test_a_point_the_object_hides_behind_itself_is_not_seen():
    # a step: a 40 mm block with a 20 mm block on its +x half, seen from +x just above the tread.
    # The tread (the lower block's top, behind the upper block) faces the camera but is hidden by
    # the riser; the +x faces of both blocks are seen
    step = _box((0.04, 0.04, 0.02)).union(_box((0.02, 0.04, 0.02)).apply_translation([0.01, 0, 0.02]))
    model = model_library([("step", step)], 0.002)[0]
    eye = np.array([[1.0, 0.0, 0.0305]])  # level with the middle of the upper block, on +x
    seen = {tuple(p) for p in np.round(visible_points(model, np.eye(4), eye, -1.0, min_cos=0.0), 9)}
    tread = np.abs(model.points[:, 2] - 0.02) < 1e-6  # the lower block's top, x in [-0.02, 0.0]
    assert tread.sum() > 20
    assert not any(tuple(p) in seen for p in np.round(model.points[tread], 9))  # behind the riser
    riser = np.abs(model.points[:, 0] - 0.02) < 1e-6  # the +x faces of both blocks
    assert all(tuple(p) in seen for p in np.round(model.points[riser], 9))


def test_identification_finds_the_shape_and_its_pose_from_a_partial_noisy_view(library):
    rng = np.random.default_rng(4)
    assert [m.ids for m in library] == [("box", "twin"), ("cylinder",), ("flat",)]
    for model, yaw in [(library[0], 0.7), (library[2], -2.0)]:
        truth = pose([0, 0, yaw], [0.45, 0.38, 0.0])
        got = _identify(_observe(model, truth, VIEWPOINTS, rng), library)
        assert got.object_id == model.ids[0] and got.same_shape == model.ids
        assert got.chamfer < 0.0015 < min(v for k, v in got.scores.items() if k != got.object_id)
        centroid, angle, _ = pose_error(got.T_base_obj, truth, model.points, symmetries(model.points, 0.0003))
        assert centroid < 0.002 and np.degrees(angle) < 2.0


def test_icp_on_one_thread_gives_the_same_pose_bit_for_bit_every_time(library):
    # on more threads open3d's TBB reductions sum in a varying order: the last bits of the pose
    # change from call to call, and planning on it turns that into another episode
    rng = np.random.default_rng(6)
    truth = pose([0, 0, 0.4], [0.45, 0.38, 0.0])
    seen = _observe(library[0], truth, VIEWPOINTS, rng)
    guess = pose([0, 0, 0.43], [0.452, 0.377, 0.001])
    poses = {refine_pose(seen, library[0], guess, max_distance=0.008, iterations=40)[0].tobytes() for _ in range(12)}
    assert len(poses) == 1
    got = np.frombuffer(poses.pop()).reshape(4, 4)
    centroid, angle, _ = pose_error(got, truth, library[0].points, symmetries(library[0].points, 0.0003))
    assert centroid < 0.002 and np.degrees(angle) < 1.0


def test_a_shape_unlike_every_model_is_unrecognised_with_its_score(library):
    rng = np.random.default_rng(5)
    sphere = model_library([("ball", trimesh.creation.icosphere(4, 0.05).apply_translation([0, 0, 0.05]))], 0.002)[0]
    cluster = _observe(sphere, pose([0, 0, 0], [0.45, 0.38, 0.0]), VIEWPOINTS, rng)
    with pytest.raises(
        UnrecognisedObject,
        match=r"best match '\w+' at Chamfer \d+\.\d mm \(threshold 4\.0 mm, perception\.unrecognised_chamfer\)",
    ) as err:
        _identify(cluster, library)
    assert err.value.chamfer > 0.004


def test_flying_pixels_across_an_edge_take_the_nearer_surface_or_go_and_both_surfaces_stay():
    # a part's top 100 mm nearer than the floor behind it, and two columns mixed across the edge:
    # a curtain, each pixel as deep as its neighbours along the edge, 30-40 mm off either side
    depth = np.full((40, 60), 0.60, np.float32)
    depth[:, :20] = 0.50
    depth[:, 20], depth[:, 21] = 0.53, 0.57
    depth[5, 40] = 0.45  # a lone spike off the floor, towards the camera
    depth[29, 45] = depth[31, 45] = 0.0  # holes above and below a floor pixel, its floor either side
    depth[10, 22] = 0.595  # a floor pixel 5 mm off the rest (noise): within the step
    settled = settle_flying_pixels(depth, 0.01)
    # the column beside the part is the part's, a pixel wider (never lower than it); the one
    # beside the floor has no nearer surface beside it, and goes with the spike
    assert np.all(settled[:, 20] == np.float32(0.50)) and not settled[:, 21].any() and settled[5, 40] == 0.0
    # every other pixel is as it was: both edges, the image's border rows and corners, the floor between holes
    rest = np.ones(depth.shape, bool)
    rest[:, 20:22] = rest[5, 40] = False
    assert np.array_equal(settled[rest], depth[rest]) and settled[30, 45] == np.float32(0.60)
    # a surface seen at a slant steps 8 mm a pixel and stays whole; at 12 mm a pixel it reads as
    # flying: the pixel beside the (border) surface joins it, the rest go
    ramp = np.tile(np.arange(30, dtype=np.float32) * 0.008 + 0.5, (10, 1))
    assert np.array_equal(settle_flying_pixels(ramp, 0.01), ramp)
    steep = settle_flying_pixels(ramp * 1.5, 0.01)
    assert np.all(steep[:, 1] == steep[:, 0]) and not steep[:, 2:-2].any()


def test_span_is_the_largest_distance_between_two_points():
    box = _box((0.09, 0.05, 0.04))
    assert span(np.asarray(box.vertices)) == pytest.approx(np.sqrt(0.09**2 + 0.05**2 + 0.04**2))
    flat = np.c_[np.random.default_rng(0).uniform(0, 0.1, (200, 2)), np.zeros(200)]  # no volume: a joggled hull
    assert span(flat) == pytest.approx(pdist(flat).max())
    assert span(np.array([[0.0, 0.0, 0.0], [0.03, 0.04, 0.0]])) == pytest.approx(0.05)
    assert span(np.zeros((1, 3))) == 0.0


def test_two_boxes_end_to_end_are_objects_touching_not_one_larger_shape(library):
    # 1 mm apart, one cluster for DBSCAN: 192 mm corner to corner, more than any model spans (the flat box 146)
    rng = np.random.default_rng(8)
    box = library[0]
    first = _observe(box, pose([0, 0, 0], [0.40, 0.38, 0.0]), VIEWPOINTS, rng)
    second = _observe(box, pose([0, 0, 0], [0.491, 0.38, 0.0]), VIEWPOINTS, rng)
    with pytest.raises(
        ObjectsTouching,
        match=r"^the object in the staging area at base x 4[45]\d, y 38\d mm matches no catalog object and spans "
        r"19\d mm, more than its best match 'flat' does \(146 mm, perception\.touching_margin\): two objects "
        r"touching, or one not in the catalog; set them apart or take away what is not in the catalog, and "
        r"leave one object in the staging area$",
    ) as err:
        _identify(np.concatenate([first, second]), library)
    assert err.value.extent > err.value.best_extent + 0.01 and err.value.sizes == [2400]
    alone = _identify(first, library)  # each box alone spans no more than the box
    assert alone.object_id == "box" and span(first) < box.span + 0.003
    # stray points 25 mm past both ends (a real camera's flying pixels) stretch the span, not the match
    stray = np.array([[0.40 - 0.045 - 0.025, 0.38, 0.02], [0.40 + 0.045 + 0.025, 0.38, 0.02]])
    stretched = np.concatenate([first, stray])
    assert span(stretched) > box.span + 0.025
    assert _identify(stretched, library).object_id == "box"


def test_a_pose_is_near_a_rest_at_any_yaw_up_to_45_degrees_of_tilt_and_never_upside_down(library):
    box = library[0]
    assert [np.round(R[2], 6).tolist() for R in box.rests] == [[0.0, 0.0, 1.0]]  # a box rests flat as modelled
    for yaw in (0.0, 1.3, -2.9):
        turned = pose([0, 0, yaw], [0.4, 0.3, 0.0])
        assert near_a_rest(box, turned)
        assert near_a_rest(box, turned @ pose([np.radians(44), 0, 0], [0, 0, 0]))
        assert not near_a_rest(box, turned @ pose([0, np.radians(46), 0], [0, 0, 0]))
        assert not near_a_rest(box, turned @ pose([np.pi, 0, 0], [0, 0, 0]))


def test_a_lying_capsule_registered_rolled_about_its_axis_is_turned_back_to_its_rest_and_a_tilted_box_is_not():
    # any roll of a lying capsule fits its view as well; the grasp is set in the object frame, so
    # a registration rolled 32 deg was grasped 32 deg off vertical and a finger landed on the table
    capsule = trimesh.creation.capsule(height=0.06, radius=0.02).apply_transform(pose([0, np.pi / 2, 0], [0, 0, 0]))
    capsule.apply_translation([0, 0, 0.02])  # lying along x on z = 0, as modelled
    model = model_library([("capsule", capsule)], 0.002)[0]
    rng = np.random.default_rng(5)
    truth = pose([0, 0, 0.4], [0.45, 0.35, 0.0])
    centre = np.eye(4)
    centre[:3, 3] = model.points.mean(axis=0)
    rolled = truth @ centre @ pose([np.radians(32), 0, 0], [0, 0, 0]) @ np.linalg.inv(centre)
    assert np.degrees(_rest_tilt(model, rolled)) == pytest.approx(32, abs=0.5)
    [back] = [T for T in _turned_towards_a_rest(model, rolled) if np.degrees(_rest_tilt(model, T)) < 1.5]
    turned_back = np.degrees(Rotation.from_matrix(truth[:3, :3].T @ back[:3, :3]).magnitude())
    assert turned_back < 1.5 and np.allclose(
        transform_points(back, centre[None, :3, 3]), transform_points(truth, centre[None, :3, 3])
    )
    # end to end, a view of it registers within 2 deg of its rest, as well as before
    cluster = _observe(model, truth, VIEWPOINTS, rng)
    chamfer, found = match_model(
        cluster, model, table_z=0.0, viewpoints=VIEWPOINTS, yaws=12, max_distance=0.015, iterations=40
    )
    assert np.degrees(_rest_tilt(model, found)) < 2.0 and chamfer < 0.0015
    # a box the view shows leaning 20 deg (on a neighbour, say) keeps its lean: upright fits it worse
    box = model_library([("box", _box((0.09, 0.05, 0.04)))], 0.002)[0]
    leaning = pose([0, 0, 0.4], [0.45, 0.35, 0.01]) @ pose([np.radians(20), 0, 0], [0, 0, 0])
    chamfer, found = match_model(
        _observe(box, leaning, VIEWPOINTS, rng),
        box,
        table_z=0.0,
        viewpoints=VIEWPOINTS,
        yaws=12,
        max_distance=0.015,
        iterations=40,
    )
    assert np.degrees(pose_error(found, leaning, box.points, symmetries(box.points, 0.0003))[1]) < 2.0


def test_symmetries_of_a_box_a_cylinder_a_sphere_and_an_l():
    def samples(mesh):
        return trimesh.sample.sample_surface(mesh, 6000, seed=0)[0]

    box = symmetries(samples(_box((0.09, 0.05, 0.04))), 0.0003)
    assert box.kind == "discrete" and len(box.turns) == 1 and np.allclose(box.turns[0][:2, :2], -np.eye(2), atol=1e-9)
    assert symmetries(samples(trimesh.creation.cylinder(0.03, 0.08)), 0.0003).kind == "revolution"
    assert symmetries(samples(trimesh.creation.icosphere(4, 0.04)), 0.0003).kind == "sphere"
    ell = trimesh.util.concatenate([_box((0.09, 0.02, 0.04)), _box((0.02, 0.06, 0.04), (-0.035, 0.02, 0))])
    assert symmetries(samples(ell), 0.0003).kind == "none"


def test_turning_over_is_judged_up_to_the_shape_s_symmetries():
    from scipy.spatial.transform import Rotation

    def rot(axis, degrees):
        return Rotation.from_euler(axis, degrees, degrees=True).as_matrix()

    box = symmetries(trimesh.sample.sample_surface(_box((0.09, 0.05, 0.04)), 6000, seed=0)[0], 0.0003)
    lying = rot("x", 90)  # the box on its side: its mesh z horizontal
    flipped = lying @ rot("z", 180)  # turned over onto the same face: the same shape
    assert np.degrees(tilt_between(lying, flipped)) == pytest.approx(180.0)
    assert tilt_up_to_symmetry(lying, flipped, box) == pytest.approx(0.0, abs=1e-6)
    assert np.degrees(tilt_up_to_symmetry(lying, rot("y", 25) @ lying, box)) == pytest.approx(25.0)
    can, ball = Symmetry("revolution"), Symmetry("sphere")
    assert tilt_up_to_symmetry(lying, lying @ rot("z", 70), can) == pytest.approx(0.0, abs=1e-6)  # rolled
    assert np.degrees(tilt_up_to_symmetry(np.eye(3), lying, can)) == pytest.approx(90.0)  # stood, now lying
    assert tilt_up_to_symmetry(np.eye(3), rot("x", 120) @ rot("y", 40), ball) == 0.0


def test_pose_error_forgives_a_symmetric_turn_but_not_a_real_one():
    points = trimesh.sample.sample_surface(_box((0.09, 0.05, 0.04)), 6000, seed=0)[0]
    sym = symmetries(points, 0.0003)
    truth = pose([0, 0, 0.3], [0.4, 0.3, 0.0])
    centre = np.eye(4)
    centre[:3, 3] = points.mean(axis=0)
    half_turn = truth @ centre @ pose([0, 0, np.pi], [0, 0, 0]) @ np.linalg.inv(centre)
    c, a, add_s = pose_error(half_turn, truth, points, sym)
    assert c < 1e-9 and a < 1e-6 and add_s < 0.002
    c, a, _ = pose_error(truth @ pose([0, 0, np.radians(10)], [0.003, 0, 0]), truth, points, sym)
    assert np.degrees(a) == pytest.approx(10.0, abs=1e-6) and c > 0.002


def test_unseen_sides_are_filled_down_to_the_lower_neighbour():
    from core.perception.clouds import extrude_to_floor

    g = np.arange(0.0, 0.04, 0.002)
    x, y = np.meshgrid(g, g)
    top = np.column_stack([x.ravel() + 0.05, y.ravel() + 0.05, np.full(x.size, 0.03)])  # a box's lid only
    filled = extrude_to_floor(top, 0.004)
    walls = filled[len(top) :]
    assert len(walls) > 0 and walls[:, 2].min() > 0.0 and walls[:, 2].max() < 0.03
    # the walls stand on the box's rim, none inside it (the lid's inner columns have the lid around them)
    inner = np.all((walls[:, :2] > 0.055) & (walls[:, :2] < 0.085), axis=1)
    assert not inner.any()
    rim_x = np.isclose(walls[:, 0], 0.05 + 0.002, atol=0.0025) | np.isclose(walls[:, 0], 0.09 - 0.002, atol=0.0025)
    rim_y = np.isclose(walls[:, 1], 0.05 + 0.002, atol=0.0025) | np.isclose(walls[:, 1], 0.09 - 0.002, atol=0.0025)
    assert np.all(rim_x | rim_y)


def _scene(library, rng, poses) -> View:
    """A container view (ws, 0.3 m square) of models at poses, seen from VIEWPOINTS: their
    camera-facing points, and the floor wherever no model stands on it."""
    observed = np.concatenate([_observe(model, T, VIEWPOINTS, rng) for model, T in poses])
    g = np.arange(0.001, 0.3, 0.002)
    floor = np.column_stack([np.repeat(g, len(g)), np.tile(g, len(g)), np.zeros(len(g) ** 2)])
    under = np.zeros(len(floor), bool)
    for model, T in poses:
        local = transform_points(np.linalg.inv(T), floor)
        lo, hi = model.points.min(axis=0), model.points.max(axis=0)
        under |= np.all((local[:, :2] >= lo[:2] - 0.002) & (local[:, :2] <= hi[:2] + 0.002), axis=1)
    return View.of(observed, np.concatenate([observed, floor[~under]]), (0.3, 0.3), 0.004)


def test_a_placed_object_believed_far_off_is_found_and_one_that_is_gone_is_not(library):
    box, flat = library[0], library[2]
    truth = pose([0, 0, 0.4], [0.12, 0.10, 0.0])
    view = _scene(library, np.random.default_rng(5), [(box, truth), (flat, pose([0, 0, 0], [0.12, 0.21, 0.0]))])
    off = pose([0, 0, 0.4 + np.radians(35)], [0.14, 0.125, 0.0])  # ICP from here alone slides off
    slid, _ = refine_pose(view.observed, box, off, max_distance=TRACK_DISTANCE, iterations=40)
    assert not view.trusts(transform_points(slid, box.points))
    found = track(view, box, off, iterations=40)
    assert found is not None
    centroid, angle, _ = pose_error(found, truth, box.points, symmetries(box.points, 0.0003))
    assert centroid < 0.003 and np.degrees(angle) < 2.0
    # nothing but floor where it was believed: no registration agrees, so nothing is filled in
    assert track(view, box, pose([0, 0, 0.4], [0.22, 0.06, 0.0]), iterations=40) is None
    # and a model put where the cameras see the floor is seen through
    through, explained = view.agreement(transform_points(pose([0, 0, 0], [0.22, 0.06, 0.0]), box.points))
    assert through > 0.3 and explained == 0.0


def test_an_object_that_slides_onto_its_neighbour_is_found_on_what_the_neighbour_leaves(library):
    # the box stands against a can, its +x side behind the wall (as the banana beside the YCB can);
    # believed 8 mm toward the can and turned 15 deg, ICP takes the can's side for its own
    box, can = library[0], library[1]
    truth = pose([0, 0, np.pi / 2], [0.12, 0.10, 0.0])
    beside = pose([0, 0, 0], [0.12, 0.176, 0.0])
    wall_x = 0.14
    rng = np.random.default_rng(0)
    observed = np.concatenate([_observe(m, T, VIEWPOINTS, rng) for m, T in [(box, truth), (can, beside)]])
    observed = observed[observed[:, 0] < wall_x]
    g = np.arange(0.001, 0.3, 0.002)
    floor = np.column_stack([np.repeat(g, len(g)), np.tile(g, len(g)), np.zeros(len(g) ** 2)])
    hidden = floor[:, 0] >= wall_x
    for model, T in [(box, truth), (can, beside)]:
        local = transform_points(np.linalg.inv(T), floor)
        lo, hi = model.points.min(axis=0), model.points.max(axis=0)
        hidden |= np.all((local[:, :2] >= lo[:2] - 0.002) & (local[:, :2] <= hi[:2] + 0.002), axis=1)
    view = View.of(observed, np.concatenate([observed, floor[~hidden]]), (0.3, 0.3), 0.004)
    centre = transform_points(truth, box.points.mean(axis=0)[None])[0]
    believed = pose([0, 0, 0], centre) @ pose([0, 0, np.radians(15)], [0, 0.008, 0]) @ pose([0, 0, 0], -centre) @ truth
    assert track(view, box, believed, iterations=40) is None
    assert track_placed(view, [(box, believed)], iterations=40) == [None]  # no neighbour to take away
    found, can_found = track_placed(view, [(box, believed), (can, beside)], iterations=40)
    assert found is not None and can_found is not None
    error, angle, _ = pose_error(found, truth, box.points, symmetries(box.points, 0.0003))
    assert error < 0.002 and np.degrees(angle) < 2.0
    # the second look invents nothing: a box believed beside the can, where the floor shows, stays lost
    gone = pose([0, 0, 0], [0.05, 0.17, 0.0])
    assert view.agreement(transform_points(gone, box.points))[0] > 0.5  # seen through
    assert track_placed(view, [(box, gone), (can, beside)], iterations=40)[0] is None


def test_an_object_planned_leaning_that_fell_flat_is_found_lower_than_it_was_believed(library):
    # the belief of a placement is its plan: tilted 25 deg on a neighbour's edge, 50 mm up; it fell flat
    box, flat = library[0], library[2]
    truth = pose([0, 0, 0.4], [0.12, 0.10, 0.0])
    view = _scene(library, np.random.default_rng(6), [(box, truth), (flat, pose([0, 0, 0], [0.12, 0.21, 0.0]))])
    centroid = transform_points(truth, box.points).mean(axis=0)
    lean = pose([np.radians(25), 0, 0], [0.0, 0.0, 0.0])
    to_centroid, back = pose([0, 0, 0], centroid), pose([0, 0, 0], -centroid + [0.0, 0.0, 0.050])
    believed = to_centroid @ lean @ back @ truth
    fit, _ = refine_pose(view.observed, box, believed, max_distance=TRACK_DISTANCE, iterations=40)
    assert not view.trusts(transform_points(fit, box.points))  # too far up for ICP from the belief
    found = track(view, box, believed, iterations=40)
    assert found is not None
    error, angle, _ = pose_error(found, truth, box.points, symmetries(box.points, 0.0003))
    assert error < 0.003 and np.degrees(angle) < 2.0


def test_edge_distance_is_the_pixels_from_the_images_edge_to_the_nearest_point():
    T_base_cam = np.eye(4)  # the camera at the origin looking along +z; K's centre (320, 240), f 600
    at = lambda u, v, z=1.0: [(u - 320.0) * z / 600.0, (v - 240.0) * z / 600.0, z]  # noqa: E731
    inside = np.array([at(100, 200), at(500, 100, 2.0)])
    assert edge_distance(inside, T_base_cam, K, (480, 640)) == pytest.approx(100.0)  # v = 100 from the top
    assert edge_distance(np.array([at(0, 200), *inside]), T_base_cam, K, (480, 640)) == pytest.approx(0.0)
    assert edge_distance(np.array([at(700, 200), *inside]), T_base_cam, K, (480, 640)) < 0  # off the image
    assert edge_distance(np.array([[0.0, 0.0, -0.5]]), T_base_cam, K, (480, 640)) < 0  # behind the camera
