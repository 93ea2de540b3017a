"""Perception in the loop: rendered RGB-D cameras through the real pipeline, against ground truth."""

from __future__ import annotations

import re
from collections.abc import Iterator

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from core.catalog import Catalog
from core.config import DensepackConfig
from core.geometry import transform_points
from core.perception import tracking
from core.perception.clouds import (
    chamfer,
    clusters,
    crop_box,
    depth_to_points,
    merge_views,
    other_objects,
    voxel_down,
)
from core.perception.errors import (
    CalibrationError,
    CameraMoved,
    NoObjectFound,
    ObjectNotLocated,
    ObjectsTouching,
    StagingCrowded,
)
from robot import perception as robot_perception
from robot.base import Camera, CameraFault
from robot.episode import PhysicsEpisode, stage_object
from robot.loop import StationFault
from robot.perception import CameraPerception
from robot.sim.rig import sim_cameras, sim_perception
from robot.sim.world import SimWorld, rotation_angle
from server.headless import run_order, run_physics_episode

# the rig's world and cameras carry their noise generators from test to test: one worker runs
# the module, in its order, as a run without workers does
pytestmark = pytest.mark.xdist_group("sim perception rig")


@pytest.fixture(scope="module")
def rig(printed: Catalog, sim_config: DensepackConfig) -> Iterator[tuple[SimWorld, list, CameraPerception]]:
    world = SimWorld(sim_config, seed=0)
    cameras = sim_cameras(world, sim_config, seed=0)
    perception = CameraPerception(cameras, printed, sim_config, world.T_base_ws)
    perception.calibrate()
    yield world, cameras, perception
    world.close()


def _with(config: DensepackConfig, **sections) -> DensepackConfig:
    return config.model_copy(update=sections)


def test_sim_cameras_implement_the_protocol_and_render_metric_depth_on_the_pinhole_model(rig):
    world, cameras, _ = rig
    for cam in cameras:
        assert isinstance(cam, Camera)
        frame = cam.capture()
        assert frame.color is not None and frame.color.shape == (cam.spec.height, cam.spec.width, 3)
        # the marker centre lies on the table top: its pixel's true depth is its camera-frame z
        p = transform_points(np.linalg.inv(cam.T_base_cam), np.array([world.config.perception.marker.position]))[0]
        u, v = (cam.K @ p)[:2] / p[2]
        assert cam.true_depth()[round(v), round(u)] == pytest.approx(p[2], abs=0.002)
        # the noise grows with the square of depth, as stereo does: a few mm at about 1 m
        residual = (frame.depth - cam.true_depth())[frame.depth > 0]
        assert 0.0003 < np.std(residual) < 0.004
        in_range = (cam.true_depth() > cam.spec.min_depth) & (cam.true_depth() < cam.spec.max_depth)
        assert 0.9 < np.mean(frame.depth[in_range] > 0) < 0.999  # holes at edges and dropouts, not blank


def test_both_cameras_calibrate_on_the_marker_within_3_mm_and_half_a_degree(rig):
    _, cameras, perception = rig
    for cam in cameras:
        T = perception.extrinsics[cam.name]
        assert np.linalg.norm(T[:3, 3] - cam.T_base_cam[:3, 3]) < 0.003
        assert np.degrees(rotation_angle(T[:3, :3], cam.T_base_cam[:3, :3])) < 0.5
        # levelled on the table: base z as the camera believes it within 0.1 deg of the truth (the
        # marker alone left the d415 0.15 deg off)
        z = (T[:3, :3] @ cam.T_base_cam[:3, :3].T)[:, 2]
        assert np.degrees(np.arccos(min(z[2], 1.0))) < 0.1


def _duck_in_the_container_and_l_1_staged(world: SimWorld, printed: Catalog) -> None:
    """duck_1 upright at ws (70, 150) mm as "c:duck", l_1 staged as "s:l_1" (seed 5), settled."""
    duck = printed["duck_1"]
    T_ws = np.eye(4)
    T_ws[:3, 3] = [0.07, 0.15, -duck.mesh.vertices[:, 2].min() + 0.001]
    world.add_object("c:duck", duck, world.T_base_ws @ T_ws)
    stage_object(world, "s:l_1", printed["l_1"], np.random.default_rng(5))
    world.step(120)


def test_perceive_identifies_the_staged_object_and_sees_the_container(rig, printed):
    world, _, perception = rig
    with pytest.raises(NoObjectFound, match="no object found in the staging area"):
        perception.perceive()
    _duck_in_the_container_and_l_1_staged(world, printed)
    try:
        percept = perception.perceive()
        target = percept.target
        assert target.object_id == "l_1" and target.same_shape == ("l_1", "l_2")
        truth = world.object_pose("s:l_1")
        assert np.linalg.norm(target.T_base_obj[:3, 3] - truth[:3, 3]) < 0.005
        assert np.degrees(rotation_angle(target.T_base_obj[:3, :3], truth[:3, :3])) < 5.0
        # C_k: the duck's visible surface, in ws, close to where the duck truly is
        surface = transform_points(
            np.linalg.inv(world.T_base_ws) @ world.object_pose("c:duck"), printed["duck_1"].cloud
        )
        near, _ = chamfer(percept.observed, surface)
        assert len(percept.observed) > 300 and near < 0.003
        # the sides nobody sees are filled in below what was seen, never above it
        assert len(percept.container_cloud) > len(percept.observed)
        assert percept.container_cloud[:, 2].max() <= percept.observed[:, 2].max() + 1e-9
        assert set(percept.timings) == {"capture", "table", "crop_cluster", "placed", "identify"}
    finally:
        world.remove_object("c:duck")
        world.remove_object("s:l_1")


def test_flying_pixels_across_edges_are_settled_before_they_reach_the_container_cloud(printed, sim_config):
    # both cameras return a depth mixed across half the pixels next to an edge, as a real D4xx
    # does: points in mid-air behind the duck and the walls, which the planner would steer round
    cameras = tuple(c.model_copy(update={"flying_pixel_rate": 0.5}) for c in sim_config.sim.cameras)
    unfiltered = _with(sim_config, sim=sim_config.sim.model_copy(update={"cameras": cameras}))
    config = _with(unfiltered, perception=unfiltered.perception.model_copy(update={"flying_pixel_step": 0.01}))
    world = SimWorld(config, seed=0)
    try:
        cams = sim_cameras(world, config, seed=0)
        _duck_in_the_container_and_l_1_staged(world, printed)
        lo, hi = robot_perception.container_box(config)
        seen = merge_views([(c.T_base_cam, depth_to_points(c.true_depth(), c.K)) for c in cams])
        truth = cKDTree(crop_box(transform_points(np.linalg.inv(world.T_base_ws), seen), lo, hi))
        stray = {}
        for name, cfg in (("filtered", config), ("unfiltered", unfiltered)):
            perception = CameraPerception(cams, printed, cfg, world.T_base_ws)
            perception.calibrate()
            percept = perception.perceive()
            assert percept.target.object_id in ("l_1", "l_2")
            off, _ = truth.query(percept.observed)
            stray[name] = float(np.mean(off > 0.005))
        assert stray["unfiltered"] > 0.2 and stray["filtered"] < 0.06, stray  # 30.6 % and 4.3 %
    finally:
        world.close()


def _put(world: SimWorld, key: str, obj, xy) -> None:
    """`obj` upright with its footprint centre at base (x, y), settled."""
    T = np.eye(4)
    T[:2, 3] = np.asarray(xy) - obj.mesh.bounds.mean(axis=0)[:2]
    T[2, 3] = -float(obj.mesh.vertices[:, 2].min()) + 0.002
    world.add_object(key, obj, T)
    world.step(600)


def test_two_objects_in_the_staging_area_are_refused_with_their_count_sizes_and_places(rig, printed):
    # the largest was identified and the other ignored: a part left after a failed pick beside
    # the next one failed the rest of the order on the real station
    world, _, perception = rig
    c = np.asarray(world.config.layout.staging_center)
    _put(world, "s:vase", printed["vase_1"], c + [-0.06, -0.06])
    _put(world, "s:duck", printed["duck_1"], c + [0.07, 0.07])
    try:
        with pytest.raises(StagingCrowded) as crowded:
            perception.perceive()
        assert re.fullmatch(
            r"2 objects in the staging area \(\d+ points at base x 40\d, y 31\d mm; \d+ points at base x 52\d, "
            r"y 44\d mm\): leave one object in the staging area",
            str(crowded.value),
        ), str(crowded.value)
        assert len(crowded.value.sizes) == 2 and min(crowded.value.sizes) > 1500
        world.remove_object("s:duck")  # the operator takes one away
        assert perception.perceive().target.object_id == "vase_1"
    finally:
        for key in ("s:vase", "s:duck"):
            if key in world.objects:
                world.remove_object(key)


def test_two_objects_pressed_together_are_objects_touching_not_an_unrecognised_one(rig, printed):
    # DBSCAN cannot part them: the two L-shapes side by side were one cluster, "unrecognised object:
    # best match 'support' at Chamfer 11.0 mm", a failed placement recorded for the part of the order
    world, _, perception = rig
    c = np.asarray(world.config.layout.staging_center)
    width = float(printed["l_1"].mesh.extents[0])
    _put(world, "s:l_1", printed["l_1"], c - [width / 2, 0])
    _put(world, "s:l_2", printed["l_2"], c + [width / 2, 0])
    try:
        with pytest.raises(ObjectsTouching) as touching:
            perception.perceive()
        assert re.fullmatch(
            r"the object in the staging area at base x 4\d\d, y 37\d mm matches no catalog object and spans 1[89]\d "
            r"mm, more than its best match 'support' does \(170 mm, perception\.touching_margin\): two objects "
            r"touching, or one not in the catalog; set them apart or take away what is not in the catalog, and "
            r"leave one object in the staging area",
            str(touching.value),
        ), str(touching.value)
        assert isinstance(touching.value, StagingCrowded)  # the stations hold on it, recording nothing
        world.remove_object("s:l_2")  # the operator takes one away
        assert perception.perceive().target.object_id in ("l_1", "l_2")
    finally:
        for key in ("s:l_1", "s:l_2"):
            if key in world.objects:
                world.remove_object(key)


def test_a_mug_whose_handle_one_camera_sees_apart_is_one_object(ycb, sim_config):
    # one camera (the d415): its view of this mug's handle is cut off the body by the body's own
    # shadow, 366 points off 2377, a second object-sized cluster; it is the mug's, not another object
    # (staged as rng 7 put it, the handle came apart only under the plain mean of the captures)
    config = _with(sim_config, sim=sim_config.sim.model_copy(update={"cameras": sim_config.sim.cameras[:1]}))
    world = SimWorld(config, seed=0)
    try:
        perception = CameraPerception(sim_cameras(world, config, 0), ycb, config, world.T_base_ws, seed=0)
        perception.calibrate()
        stage_object(world, "s:mug", ycb["mug"], np.random.default_rng(0))
        p = config.perception
        above = perception._table(merge_views(perception._views()))[2]
        lo, hi = robot_perception.staging_box(config)
        staged = voxel_down(crop_box(above, np.r_[lo, -np.inf], np.r_[hi, np.inf]), p.voxel)
        found = [c for c in clusters(staged, p.dbscan_eps, p.dbscan_min_points) if len(c) >= p.min_cluster_points]
        assert len(found) == 2 and 0.1 < len(found[1]) / len(found[0]) < 0.2
        assert other_objects(found, p.crowded_fraction, p.crowded_gap) == []
        target = perception.perceive().target
        assert target.object_id == "mug"
        # registered with its handle: on the body alone the model's handle lay 27 mm off the one seen
        truth = world.object_pose("s:mug")
        assert np.degrees(rotation_angle(target.T_base_obj[:3, :3], truth[:3, :3])) < 3.0
    finally:
        world.close()


def test_an_object_cut_off_by_the_only_cameras_image_edge_is_out_of_view_not_another_shape(printed, sim_config):
    # one camera aimed so the staging area lies at the top of its image: vase_2, cut off there,
    # matched duck_1 at 2.9 mm (under the 4 mm threshold) and was recorded as misidentified,
    # which on the real station told the operator to take the "duck" away
    d415 = sim_config.sim.cameras[0].model_copy(update={"target": (0.60, -0.18, 0.0)})
    config = _with(sim_config, sim=sim_config.sim.model_copy(update={"cameras": (d415,)}))
    with PhysicsEpisode(printed, config, seed=0) as episode:
        episode.begin(["vase_2", "l_2"])
        assert episode.perceive(0) == "object out of view"
        assert episode._attempt.detail.startswith(
            "the staged object reaches the edge of the image of camera 'd415': part of it is out of view"
        )
        assert episode.perceive(1) is None  # l_2 lies 17 px inside the image: seen whole, identified
        assert "l_2" in episode._attempt.percept.target.same_shape


def test_staging_crowded_is_a_recorded_failure_in_the_simulated_episode(printed, sim_config):
    with PhysicsEpisode(printed, sim_config, seed=4) as episode:
        episode.begin(["l_1"])
        c = np.asarray(sim_config.layout.staging_center)
        _put(episode.world, "left:duck", printed["duck_1"], c + [0.09, 0.09])  # left behind
        assert episode.perceive(0) == "staging crowded"
        assert episode._attempt.detail.startswith("2 objects in the staging area (")
        assert "0:l_1" not in episode.world.objects


def test_no_simulated_cameras_is_refused_naming_sim_cameras(printed, sim_config):
    # it was "cameras  see no table around the container ...: is a camera knocked off its mount"
    config = _with(sim_config, sim=sim_config.sim.model_copy(update={"cameras": ()}))
    world = SimWorld(config)
    try:
        with pytest.raises(StationFault, match=r"^no cameras configured \(sim\.cameras\)"):
            sim_perception(world, printed, config)
    finally:
        world.close()
    result = run_physics_episode(printed, ["l_1"], config)
    assert result.summary["station_fault"].startswith("no cameras configured (sim.cameras)")


def test_a_camera_without_depth_is_a_named_camera_fault(rig, printed):
    world, cameras, perception = rig
    stage_object(world, "s:duck", printed["duck_1"], np.random.default_rng(1))
    cameras[1].fault = "no depth"
    try:
        with pytest.raises(CameraFault, match=r"camera 'd455' returned no depth \(0% of its pixels\)"):
            perception.perceive()
    finally:
        cameras[1].fault = None
        world.remove_object("s:duck")


def _knocked(T: np.ndarray, pitch_degrees: float = 0.0, drop: float = 0.0) -> np.ndarray:
    """T turned about its own x axis (the camera nodding on its mount) and lowered along base z."""
    out = T.copy()
    out[:3, :3] = T[:3, :3] @ Rotation.from_rotvec([np.radians(pitch_degrees), 0.0, 0.0]).as_matrix()
    out[2, 3] -= drop
    return out


def test_a_camera_knocked_after_calibration_is_named_until_it_is_calibrated_again(rig):
    # the knocked camera's cloud used to be put where nothing is, and the plan made on it
    _, cameras, perception = rig
    d415 = cameras[0]
    T_true = d415.T_base_cam.copy()
    try:
        d415.move(_knocked(T_true, pitch_degrees=0.1))  # under perception.moved_tilt: not a move
        with pytest.raises(NoObjectFound):
            perception.perceive()
        d415.move(_knocked(T_true, pitch_degrees=0.5))
        with pytest.raises(
            CameraMoved,
            match=r"camera 'd415' has moved since it was calibrated: the table its depth shows is tilted 0\.[45]\d deg",
        ):
            perception.perceive()
        d415.move(_knocked(T_true, drop=0.004))
        with pytest.raises(CameraMoved, match=r"'d415' .* shifted [34]\.\d mm .* calibrate it again$"):
            perception.perceive()  # clean depth: nothing said of noise
        perception.calibrate()  # on the marker, where the camera now is
        with pytest.raises(NoObjectFound):
            perception.perceive()
    finally:
        d415.move(T_true)
        perception.calibrate()


def test_a_still_camera_with_noisy_depth_that_reads_as_moved_says_its_depth_is_noisy(printed, sim_config):
    # ten times the depth noise tilts the fitted table 0.4 degrees with the camera still: the
    # fault said only "has moved ... calibrate it again", which cannot cure it
    noisy = [c.model_copy(update={"subpixel": c.subpixel * 10}) for c in sim_config.sim.cameras]
    config = sim_config.model_copy(update={"sim": sim_config.sim.model_copy(update={"cameras": noisy})})
    world = SimWorld(config, seed=0)
    try:
        perception = CameraPerception(sim_cameras(world, config, seed=0), printed, config, world.T_base_ws)
        perception.calibrate()
        assert perception.table_scatter["d415"] > 0.002  # 0.2 mm at the default noise
        with pytest.raises(
            CameraMoved,
            match=r"camera 'd415' has moved .* calibrate it again; but its depth is noisy: the table's points lie "
            r"[3-5]\.\d mm from its plane \(median; [3-5]\.\d mm at calibration, 0\.2 mm for a clean camera\)",
        ):
            perception.perceive()
    finally:
        world.close()


def test_in_the_simulated_episode_a_knocked_camera_is_a_fault_and_resume_calibrates_again(printed, sim_config):
    with PhysicsEpisode(printed, sim_config, seed=4) as episode:
        episode.begin(["l_1"])
        perception = episode.perception  # the cameras calibrated on first use
        assert isinstance(perception, CameraPerception)
        d455 = perception.cameras[1]
        d455.move(_knocked(d455.T_base_cam, pitch_degrees=-0.8))
        with pytest.raises(StationFault, match=r"camera 'd455' has moved since it was calibrated"):
            episode.perceive(0)
        assert episode.perceive(0) is None  # resumed: calibrated again where the camera now is
        assert episode._attempt.percept.target.object_id == "l_1"


def test_views_with_nothing_in_the_box_around_the_cell_are_a_camera_fault(rig):
    _, _, perception = rig
    # what two cameras knocked off their mounts see: depth, but none of it near the cell
    far = np.random.default_rng(0).uniform([2.0, 2.0, 0.3], [3.0, 3.0, 0.6], (5000, 3))
    with pytest.raises(CameraFault, match=r"cameras 'd415', 'd455' see no table around the container"):
        perception._table(far)


def test_a_camera_that_cannot_see_the_marker_fails_calibration_by_name(printed, sim_config):
    away = sim_config.sim.cameras[1].model_copy(update={"target": (0.47, 2.5, 0.6)})
    config = _with(sim_config, sim=sim_config.sim.model_copy(update={"cameras": (sim_config.sim.cameras[0], away)}))
    world = SimWorld(config)
    try:
        perception = CameraPerception(sim_cameras(world, config), printed, config, world.T_base_ws)
        with pytest.raises(CalibrationError, match=r"camera 'd455' failed: marker DICT_4X4_50 #7 not visible"):
            perception.calibrate()
        # the same fault in an episode is a recorded station fault, not a crash
        result = run_physics_episode(printed, ["l_1"], config)
        assert result.placements == [] and "d455" in result.summary["station_fault"]
        assert not result.summary["end_to_end_success"]
    finally:
        world.close()


def test_an_unrecognised_object_is_a_recorded_failure_and_the_episode_goes_on(printed, sim_config):
    strict = _with(sim_config, perception=sim_config.perception.model_copy(update={"unrecognised_chamfer": 0.0002}))
    with PhysicsEpisode(printed, strict, seed=4) as episode:
        result = run_order(episode, ["l_1", "duck_1"])
    assert [p.failure for p in result.placements] == ["unrecognised object", "unrecognised object"]
    assert "best match 'l_1' at Chamfer" in result.placements[0].detail
    assert result.summary["objects_packed"] == 0 and result.summary["station_fault"] is None
    assert all(key not in episode.placed for key in ("0:l_1", "1:duck_1"))


#: T_base_obj where the banana settled in the staging area in `pack --order mug,tomato_soup_can,banana
#: --seed 1` on the YCB-like set, on one of its rests (tilted 12 deg from the mesh's upright)
BANANA_AT_REST = np.array(
    [
        [-0.46263, -0.863528, -0.20073, 0.531932],
        [0.884477, -0.465042, -0.037905, 0.269481],
        [-0.060615, -0.195077, 0.978913, 0.010711],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


def test_a_banana_that_fits_as_well_upside_down_is_seen_the_way_it_rests(ycb, sim_config):
    # from these cameras (seed 2) the banana turned upside down explains the visible side as well as
    # the banana does (Chamfer 1.41 against 1.42 mm): the upside-down registration won, and its
    # top-down grasp pointed up, so the pick was unreachable. A staged object lies on a rest.
    world = SimWorld(sim_config, seed=0)
    try:
        perception = CameraPerception(sim_cameras(world, sim_config, seed=2), ycb, sim_config, world.T_base_ws, seed=2)
        perception.calibrate()
        world.add_object("s:banana", ycb["banana"], BANANA_AT_REST)
        world.step(60)
        target = perception.perceive().target
        truth = world.object_pose("s:banana")
        assert target.object_id == "banana" and target.chamfer < 0.002
        assert np.degrees(rotation_angle(target.T_base_obj[:3, :3], truth[:3, :3])) < 5.0
        assert np.linalg.norm(target.T_base_obj[:3, 3] - truth[:3, 3]) < 0.005
    finally:
        world.close()


#: T_base_obj where the banana ended in the container in that episode: along the ws x = 152 mm
#: wall, the wall both cameras look over, with its top 39 mm above the floor
BANANA_BY_THE_NEAR_WALL = np.array(
    [
        [0.50806, -0.84375, 0.17311, 0.43162],
        [0.85685, 0.47465, -0.20126, -0.05358],
        [0.08765, 0.25058, 0.96412, -0.00405],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


def _columns_missed(surface: np.ndarray, cloud: np.ndarray, cell: float = 0.005) -> tuple[int, int]:
    """(columns of `surface`, those where `cloud` tops out more than a cell below it): what the
    heightmap would get wrong."""

    def tops(points: np.ndarray) -> dict[tuple[int, int], float]:
        top: dict[tuple[int, int], float] = {}
        for i, j, z in zip(*np.floor(points[:, :2] / cell).astype(int).T, points[:, 2], strict=True):
            top[(i, j)] = max(top.get((i, j), 0.0), z)
        return top

    want, have = tops(surface), tops(cloud)
    return len(want), sum(have.get(c, 0.0) < z - cell for c, z in want.items())


def test_what_no_camera_sees_of_a_placed_object_is_filled_in_from_its_model_and_nothing_else(ycb, sim_config):
    # both cameras stand beyond the ws x = 152 mm wall: the half of the banana right behind it is
    # in both shadows, and without the banana's model those columns read as empty floor
    world = SimWorld(sim_config, seed=0)
    try:
        world.add_object("0:banana", ycb["banana"], BANANA_BY_THE_NEAR_WALL)
        stage_object(world, "s:can", ycb["tomato_soup_can"], np.random.default_rng(0))
        world.step(60)
        truth = world.object_pose_ws("0:banana")
        surface = transform_points(truth, ycb["banana"].cloud)
        blind = CameraPerception(sim_cameras(world, sim_config, seed=2), ycb, sim_config, world.T_base_ws, seed=2)
        blind.calibrate()
        columns, missed = _columns_missed(surface, blind.perceive().container_cloud)
        assert missed > 0.3 * columns

        # remembered 4 mm and 3 deg off, as a placement's belief can be: re-located on the view
        off = np.eye(4)
        off[:3, :3] = [[np.cos(0.05), -np.sin(0.05), 0], [np.sin(0.05), np.cos(0.05), 0], [0, 0, 1]]
        off[:3, 3] = [0.004, -0.002, 0.0]
        ghost_can = np.eye(4)  # its footprint centred on open floor that both cameras see; no can lies there
        ghost_can[:2, 3] = np.array([0.036, 0.075]) - ycb["tomato_soup_can"].mesh.bounds.mean(axis=0)[:2]
        perception = CameraPerception(sim_cameras(world, sim_config, seed=2), ycb, sim_config, world.T_base_ws, seed=2)
        perception.calibrate()
        perception.remember(ycb["banana"], world.T_base_ws @ truth @ off)
        perception.remember(ycb["tomato_soup_can"], world.T_base_ws @ ghost_can)
        percept = perception.perceive()
        assert _columns_missed(surface, percept.container_cloud) == (columns, 0)
        assert percept.untracked == ("tomato_soup_can",)  # said, for the record: not found again
        (_, located), _ = perception.placed  # from half a banana: within a few mm
        assert np.linalg.norm(located[:3, 3] - truth[:3, 3]) < 0.003
        assert np.degrees(rotation_angle(located[:3, :3], truth[:3, :3])) < 2.0
        perception.perceive()  # a pose the view agrees with is not slid off by a later re-fit
        (_, kept), _ = perception.placed
        assert np.linalg.norm(kept[:3, 3] - truth[:3, 3]) < 0.003
        assert np.degrees(rotation_angle(kept[:3, :3], truth[:3, :3])) < 2.0
        # a released object is located by the same rule; where nothing agrees, that is an error the
        # stations record (they keep the guess): a part that bounced out was recorded placed "as seen"
        T_base = perception.locate(ycb["banana"], world.T_base_ws @ truth @ off)
        assert np.linalg.norm(T_base[:3, 3] - world.object_pose("0:banana")[:3, 3]) < 0.003
        let_go = r"'tomato_soup_can' near where it was let go \(ws 36, 76, 52 mm\)"
        with pytest.raises(ObjectNotLocated, match=let_go):
            perception.locate(ycb["tomato_soup_can"], world.T_base_ws @ ghost_can)
        # a remembered object that the cameras see is not there stays out of C_k: every column empty
        ghost = transform_points(ghost_can, ycb["tomato_soup_can"].cloud)
        footprint = {tuple(c) for c in np.floor(ghost[:, :2] / 0.005)}
        assert not any(tuple(c) in footprint for c in np.floor(percept.container_cloud[:, :2] / 0.005))
    finally:
        world.close()


#: ws poses a YCB episode (seed 0) left behind: the can beside the banana, which the push along y
#: rolled 8 deg where it was believed to slide 37 mm; half of it lies in both cameras' wall shadow
MUG_IN_THE_CORNER = np.array(
    [[0.0, -1.0, 0.0, 0.0192], [1.0, 0.0, 0.0, 0.0463], [0.0, 0.0, 1.0, -0.003], [0.0, 0.0, 0.0, 1.0]]
)
CAN_BESIDE = np.array(
    [[-0.6888, -0.725, 0.0, 0.0507], [0.725, -0.6888, 0.0, 0.1464], [0.0, 0.0, 1.0, 0.0], [0, 0, 0, 1.0]]
)
BANANA_ROLLED = np.array(
    [
        [-0.8639, -0.4811, -0.1494, 0.2202],
        [0.5001, -0.8547, -0.1393, 0.1218],
        [-0.0606, -0.1951, 0.9789, 0.0107],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
BANANA_BELIEVED_PUSHED = np.array(
    [
        [-0.7823, -0.5995, -0.169, 0.2025],
        [0.6198, -0.7761, -0.1165, 0.0926],
        [-0.0613, -0.1959, 0.9787, 0.0112],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


def test_a_placed_object_that_slides_onto_its_neighbour_is_found_on_what_the_neighbour_leaves(
    ycb, sim_config, monkeypatch
):
    # believed 15 mm and 8 deg off, ICP from the belief takes the can's side for the banana's
    # visible half; without the can's points it registers, and its shadowed half is in C_k
    second_looks: list[bool] = []  # each second look (the first found nothing): did it find the banana

    def recorded(look):
        def wrapper(*args, **kwargs):
            T = look(*args, **kwargs)
            second_looks.append(T is not None)
            return T

        return wrapper

    monkeypatch.setattr(robot_perception, "second_look", recorded(robot_perception.second_look))
    monkeypatch.setattr(tracking, "second_look", recorded(tracking.second_look))
    world = SimWorld(sim_config, seed=0)
    try:
        for key, T in [("0:mug", MUG_IN_THE_CORNER), ("1:tomato_soup_can", CAN_BESIDE), ("2:banana", BANANA_ROLLED)]:
            world.add_object(key, ycb[key.split(":")[1]], world.T_base_ws @ T)
        stage_object(world, "s:potted_meat_can", ycb["potted_meat_can"], np.random.default_rng(0))
        world.step(60)
        truth = world.object_pose_ws("2:banana")
        perception = CameraPerception(sim_cameras(world, sim_config, seed=2), ycb, sim_config, world.T_base_ws, seed=2)
        perception.calibrate()
        for key in ("0:mug", "1:tomato_soup_can"):
            perception.remember(ycb[key.split(":")[1]], world.object_pose(key))
        # just released (the banana not yet remembered): located by the same second look
        T_base = perception.locate(ycb["banana"], world.T_base_ws @ BANANA_BELIEVED_PUSHED)
        assert np.linalg.norm(T_base[:3, 3] - world.object_pose("2:banana")[:3, 3]) < 0.003
        assert second_looks == [True]
        perception.remember(ycb["banana"], world.T_base_ws @ BANANA_BELIEVED_PUSHED)
        percept = perception.perceive()
        _, _, (_, located) = perception.placed
        centroid = ycb["banana"].cloud.mean(axis=0)[None]
        assert np.linalg.norm(transform_points(located, centroid) - transform_points(truth, centroid)) < 0.003
        assert np.degrees(rotation_angle(located[:3, :3], truth[:3, :3])) < 2.0
        columns, missed = _columns_missed(transform_points(truth, ycb["banana"].cloud), percept.container_cloud)
        assert missed <= 0.02 * columns
        assert second_looks == [True, True]  # the mug and the can registered at the first
    finally:
        world.close()


def _staged_and_perceived(catalog, object_id, T_base_obj, sim_config, seed):
    """(identification among all of `catalog`, true pose) of one object staged alone at
    `T_base_obj` and left to settle, seen by freshly calibrated sim cameras."""
    world = SimWorld(sim_config, seed=seed)
    try:
        cameras = sim_cameras(world, sim_config, seed=seed)
        perception = CameraPerception(cameras, catalog, sim_config, world.T_base_ws, seed=seed)
        perception.calibrate()
        world.add_object(f"s:{object_id}", catalog[object_id], T_base_obj)
        world.step(60)
        return perception.perceive().target, world.object_pose(f"s:{object_id}")
    finally:
        world.close()


def test_a_side_the_cameras_see_edge_on_does_not_count_against_the_match(ycb, sim_config):
    # staged at this pose (from a perception run), 67 of the 239 cm2 of the can that face a camera
    # face none of them by less than 76 deg of incidence: a camera has few pixels there, and half
    # of those are lost at the depth step, so they cannot match every model point on that surface.
    # Every one counted as seen, and the best match scored 4.3 mm: unrecognised (threshold 4 mm)
    T = np.eye(4)
    T[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [0.45783, 0.37516, 0.0]
    target, truth = _staged_and_perceived(ycb, "potted_meat_can", T, sim_config, seed=1)
    assert target.object_id == "potted_meat_can" and target.chamfer < 0.002
    # the centroid: the can's half turn is the same can, with its scan-like mesh origin elsewhere
    centroid = ycb["potted_meat_can"].mesh.centroid
    seen, true = (transform_points(T, centroid[None])[0] for T in (target.T_base_obj, truth))
    assert np.linalg.norm(seen - true) < 0.002


@pytest.mark.parametrize("yaw", [0.0, 3.6])
def test_a_thin_walled_mug_is_not_registered_one_wall_off(ycb, sim_config, yaw):
    # the cameras stand on one side: the mug's outside near wall fits its inside near wall, and its
    # inside far wall its outside far wall, one 4 mm wall off toward the cameras. Point-to-plane ICP
    # settled there (3.9 mm off and 3 deg, Chamfer 3.3 mm, 0.7 mm under the unrecognised threshold).
    # Yaws with the handle in view: turned away, the thin handle is lost at the depth
    # edges and the registration that hides it scores best (36-90 deg off at 120-150 deg)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[:3, 3] = [0.45, 0.38, -float(ycb["mug"].mesh.vertices[:, 2].min())]
    target, truth = _staged_and_perceived(ycb, "mug", T, sim_config, seed=0)
    assert target.object_id == "mug" and target.chamfer < 0.002
    centroid = ycb["mug"].mesh.centroid
    seen, true = (transform_points(T, centroid[None])[0] for T in (target.T_base_obj, truth))
    assert np.linalg.norm(seen - true) < 0.001
    assert np.degrees(rotation_angle(target.T_base_obj[:3, :3], truth[:3, :3])) < 1.0


class _DepthInMillimetres:
    """A user's camera driver that hands on a raw 16-bit depth image (millimetres) as metres."""

    def __init__(self, camera) -> None:
        self.camera, self.name = camera, camera.name

    @property
    def is_connected(self) -> bool:
        return True

    def capture(self, *, color: bool = True, depth: bool = True):
        f = self.camera.capture(color=color, depth=depth)
        return type(f)(f.color, None if f.depth is None else f.depth * 1000, f.K, f.t)

    def captures(self, count: int, *, color: bool = True, depth: bool = True):
        for _ in range(count):
            yield self.capture(color=color, depth=depth)


def test_depth_in_millimetres_fails_calibration_naming_the_units(rig, printed):
    world, cameras, _ = rig
    perception = CameraPerception([cameras[0], _DepthInMillimetres(cameras[1])], printed, world.config, world.T_base_ws)
    with pytest.raises(
        CalibrationError,
        match=r"camera 'd455' failed: its depth at the marker reads \d+(\.\d+)? m, but the marker's image puts it "
        r"0\.\d+ m away \((99\d(\.\d)?|100\d) times\): depth frames must be in metres",
    ):
        perception.calibrate()


def test_a_table_below_the_robot_base_is_kept_in_the_perceive_crop(rig, printed):
    world, _, _ = rig
    # a Panda on an 80 mm pedestal: table, marker and container all 80 mm below the base
    config = world.config
    lay = config.layout.model_copy(update={"ws_origin": tuple(np.add(config.layout.ws_origin, (0, 0, -0.08)))})
    marker = config.perception.marker.model_copy(
        update={"position": tuple(np.add(config.perception.marker.position, (0, 0, -0.08)))}
    )
    low = _with(config, layout=lay, perception=config.perception.model_copy(update={"marker": marker}))
    T_base_ws = world.T_base_ws.copy()
    T_base_ws[2, 3] -= 0.08
    perception = CameraPerception([], printed, low, T_base_ws)
    rng = np.random.default_rng(0)
    (cx, cy), (hx, hy) = lay.staging_center, lay.staging_half_size
    table = np.c_[
        rng.uniform(cx - 0.25, cx + 0.25, 40000), rng.uniform(cy - 0.4, cy + 0.4, 40000), np.full(40000, -0.08)
    ]
    part = np.c_[
        rng.uniform(cx - hx / 2, cx + hx / 2, 3000), rng.uniform(cy - hy / 2, cy + hy / 2, 3000), np.full(3000, -0.03)
    ]
    _, plane, above = perception._table(np.r_[table, part])
    assert -plane[3] / plane[2] == pytest.approx(-0.08, abs=0.002)  # the table, not the part's top
    assert len(above) == pytest.approx(3000, abs=30)
