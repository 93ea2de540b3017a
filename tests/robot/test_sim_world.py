"""The simulated world's objects: collision geometry true to the mesh, resting objects at rest."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from robot.sim.world import SimWorld


def _parts(path: str) -> list[np.ndarray]:
    """Vertices of each convex part ("o ...") of a cached collision OBJ."""
    parts: list[list[list[float]]] = []
    for line in Path(path).read_text().splitlines():
        if line.startswith("o "):
            parts.append([])
        elif line.startswith("v "):
            parts[-1].append([float(v) for v in line.split()[1:4]])
    return [np.asarray(p) for p in parts]


def test_the_simulated_duck_is_no_fatter_than_its_mesh(printed, sim_config):
    # V-HACD's two hulls bridged the duck's concavities, up to 8 mm outside the mesh the planner
    # packs; fingers planned clear of the duck then touched it
    world = SimWorld(sim_config)
    try:
        duck = printed["duck_1"]
        parts = _parts(world._collision_file(duck))
    finally:
        world.close()
    assert len(parts) >= 4
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.t.geometry.TriangleMesh(
            o3d.core.Tensor(np.asarray(duck.mesh.vertices, np.float32)),
            o3d.core.Tensor(np.asarray(duck.mesh.faces, np.int32)),
        )
    )
    surface = np.concatenate([trimesh.convex.convex_hull(p).sample(3000, seed=i) for i, p in enumerate(parts)])
    outside = scene.compute_signed_distance(o3d.core.Tensor(surface.astype(np.float32))).numpy()
    assert np.percentile(outside, 95) < 0.002 and outside.max() < 0.003  # metres


def _with_sleep(sim_config, threshold: float):
    return sim_config.model_copy(update={"sim": sim_config.sim.model_copy(update={"sleep_threshold": threshold})})


def _place(world: SimWorld, obj, x: float, y: float, z: float, yaw: float = 0.0) -> str:
    """Add `obj` with its lowest point at z (ws, metres, yaw in degrees); returns its key."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw, degrees=True).as_matrix()
    T[:3, 3] = (x, y, z - obj.bounds[0][2])
    world.add_object(obj.id, obj, world.T_base_ws @ T)
    return obj.id


def test_a_duck_resting_on_the_support_in_the_corner_stays_put(printed, sim_config):
    # the pose of an episode where, without friction anchors, the stack crept 7.5 mm and 5 deg
    # in 6 s with nothing touching it (the next object then met the duck where it no longer was);
    # with sleeping off, which would freeze a creep this slow and hide it
    world = SimWorld(_with_sleep(sim_config, 0.0))
    try:
        for key, x, y, z, yaw in (
            ("support", 0.0465, 0.0789, 0.0005, -83.1),
            ("duck_1", 0.0437, 0.1903, 0.0005, 43.1),
            ("duck_2", 0.0602, 0.1125, 0.029, -80.6),
        ):
            _place(world, printed[key], x, y, z, yaw)
            world.step(480)
        before = {k: world.object_pose(k) for k in world.objects}
        world.step(int(6.0 / world.dt))
        for key, T0 in before.items():
            T1 = world.object_pose(key)
            assert np.linalg.norm(T1[:3, 3] - T0[:3, 3]) < 0.0005, key
            assert Rotation.from_matrix(T0[:3, :3].T @ T1[:3, :3]).magnitude() < np.radians(0.3), key
    finally:
        world.close()


@pytest.mark.parametrize("sleeping", [True, False])
def test_a_sleeping_part_still_falls_when_moved_and_is_pushed_when_hit(printed, sim_config, sleeping):
    """With sim.sleep_threshold, parts at rest sleep until touched or moved; asleep, Bullet moves a
    part to a reset pose but leaves it hanging there and ignores a velocity, so a part lifted by
    set_object_pose would hang in the air; and one hit by a sliding part must still be pushed.
    Both worlds must behave alike."""
    world = SimWorld(_with_sleep(sim_config, 0.005 if sleeping else 0.0))
    try:
        support = _place(world, printed["support"], 0.076, 0.15, 0.0005, 90.0)
        body = world.objects[support].body
        world.step(int(3.0 / world.dt))  # > Bullet's 2 s: asleep if sleeping is on
        rest = world.object_pose(support)
        # asleep, a raw velocity does nothing (this is what set_object_velocity is for); awake it slides
        world.p.resetBaseVelocity(body, list(world.T_base_ws[:3, :3] @ [0.0, 0.0, 0.5]), [0.0, 0.0, 0.0])
        world.step(12)
        rose = world.object_pose(support)[2, 3] - rest[2, 3]
        assert (rose < 1e-4) if sleeping else (rose > 0.002), f"rose {rose * 1000:.1f} mm"
        world.step(int(3.0 / world.dt))
        rest = world.object_pose(support)
        lifted = rest.copy()
        lifted[2, 3] += 0.03
        world.set_object_pose(support, lifted)
        world.step(12)  # 50 ms: falling, not yet down
        assert world.object_pose(support)[2, 3] - rest[2, 3] > 0.015
        world.step(int(1.0 / world.dt))
        assert world.object_pose(support)[2, 3] == pytest.approx(rest[2, 3], abs=0.001)  # fell back

        world.step(int(3.0 / world.dt))
        before = world.object_pose(support)
        world.set_object_velocity(support, list(world.T_base_ws[:3, :3] @ [0.0, 0.0, 0.5]), [0.0, 0.0, 0.0])
        world.step(12)
        assert world.object_pose(support)[2, 3] - before[2, 3] > 0.002  # woken, it moves
        world.step(int(3.0 / world.dt))
        before = world.object_pose(support)
        vase = _place(world, printed["vase_1"], 0.076, 0.26, 0.0005)  # beyond the support's +y side
        world.set_object_velocity(vase, list(world.T_base_ws[:3, :3] @ [0.0, -0.6, 0.0]), [0.0, 0.0, 0.0])
        world.step(int(1.0 / world.dt))
        moved = np.linalg.norm(world.object_pose(support)[:2, 3] - before[:2, 3])
        assert moved > 0.002, f"the support moved {moved * 1000:.1f} mm when the vase hit it"
    finally:
        world.close()


def test_pose_conversion_and_cross_product_match_scipy_and_numpy_exactly():
    # the fast paths of the sensor and IK loops: same bits as the library calls they replace
    from robot.sim.world import cross, matrix_to_pose

    rng = np.random.default_rng(3)
    for R in Rotation.random(200, random_state=4).as_matrix():
        for M in (R, R + rng.normal(0, 1e-6, (3, 3))):  # a proper rotation, and one scipy re-orthogonalises
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = M, rng.normal(size=3)
            assert matrix_to_pose(T)[1] == list(Rotation.from_matrix(M).as_quat())
    a, b = rng.normal(size=(7, 3)), rng.normal(size=3)
    assert np.array_equal(cross(a, b), np.cross(a, b))
    with pytest.raises(ValueError, match="determinant"):  # a reflection is no rotation
        matrix_to_pose(np.diag([1.0, 1.0, -1.0, 1.0]))


def test_closed_fingers_landing_on_the_table_are_felt_by_the_wrist(printed, oracle_config):
    # the table touched both fingers, so it counted as "held" and its push on them went unread:
    # the guarded move pressed 16 mm into the table at 2 kN
    from robot.episode import PhysicsEpisode
    from robot.skills import baseline, force_guard, shifted

    with PhysicsEpisode(printed, oracle_config, seed=3) as ep:
        ex = oracle_config.execution
        ep.gripper.open(0.0)  # closed, as for a push
        start = np.eye(4)
        start[:3, :3] = np.diag([1.0, -1.0, -1.0])
        start[:3, 3] = [0.30, 0.0, 0.10]  # over the bare table, clear of the container
        ep.arm.move_to(start, ex.joint_speed)
        reference = baseline(ep.ft, ex.baseline_samples)
        guard = force_guard(ep.ft, reference, ex.descent_force_threshold, (0, 1, 2))
        result = ep.arm.move_linear(shifted(start, dz=-0.12), ex.approach_speed, guard)  # 38 mm into the table
        assert result.stopped_by_guard and not ep.world.held_bodies()
        tips = ep.world.tcp_pose()[2, 3] - oracle_config.gripper.pad_offset
        assert tips > -0.002  # stopped on the table top (z 0), not through it


def test_the_oracle_places_an_object_by_its_surface_not_its_frame_origin(ycb, oracle_config):
    # the banana's frame origin lies 144 mm off its footprint: lying inside the container with its
    # origin outside, it was left out of C_k and the next plan went into it
    from core.geometry import transform_points
    from core.metrics import inside_container
    from robot.episode import PhysicsEpisode

    banana = ycb["banana"]
    with PhysicsEpisode(ycb, oracle_config, seed=0) as ep:
        lo, hi = banana.bounds
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("z", -np.pi / 2).as_matrix()  # long axis along ws y
        c = T[:3, :3] @ ((lo + hi) / 2)
        T[:3, 3] = [0.076 - c[0], 0.20 - c[1], -lo[2] + 0.0005]
        ep.world.add_object("0:banana", banana, ep.world.T_base_ws @ T)
        ep.world.step(120)
        T_ws = ep.world.object_pose_ws("0:banana")
        assert inside_container(transform_points(T_ws, banana.cloud), oracle_config.container)
        assert T_ws[1, 3] > oracle_config.container.inner[1]  # its origin is not
        assert ep.perception._where() == (["0:banana"], [])
        ep.stage("1:orange", ycb["orange"])
        percept = ep.perception.perceive()
        assert percept.target.object_id == "orange" and len(percept.container_cloud) > 500


def test_the_parts_cache_keeps_a_hull_and_a_decomposition_apart(printed, sim_config, tmp_path):
    # the file name held only the mesh and CoACD's threshold: whichever convex_ratio ran first
    # decided the vase's physics for every later config
    vase = printed["vase_1"]
    ratio = vase.volume / vase.mesh.convex_hull.volume  # 0.90
    counts = []
    for convex_ratio in (ratio + 0.03, ratio - 0.03, ratio + 0.03):
        sim = sim_config.sim.model_copy(update={"cache_dir": str(tmp_path), "convex_ratio": convex_ratio})
        world = SimWorld(sim_config.model_copy(update={"sim": sim}))
        try:
            counts.append(len(_parts(world._collision_file(vase))))
        finally:
            world.close()
    assert counts[0] > 1 and counts[1] == 1 and counts[2] == counts[0]


def test_the_wrist_feels_the_object_closed_fingers_push(ycb, oracle_config):
    # a can touching both closed fingers counted as "held", as if carried: the sensor read its
    # weight instead of the finger's push, 0.04-0.26 N while the finger pushed with 0.16-1.37 N
    from core.geometry import transform_points
    from robot.episode import PhysicsEpisode
    from robot.skills import FLIP, PUSH_ROTATION, at_height, baseline, yaw_offset

    from .conftest import place_in_container

    with PhysicsEpisode(ycb, oracle_config, seed=3) as ep:
        ex, grip, w = oracle_config.execution, oracle_config.gripper, ep.world
        can = ycb["tomato_soup_can"]
        place_in_container(ep, "can", can, (0.075, 0.15))
        ep.gripper.open(0.0)  # closed, as for a push
        points = transform_points(ep.world.object_pose_ws("can"), can.cloud)
        lo, hi = points.min(axis=0), points.max(axis=0)
        start_ws = np.eye(4)
        start_ws[:3, :3], start_ws[:3, 3] = PUSH_ROTATION[0], (lo + hi) / 2
        start_ws[0, 3] = hi[0] + ex.push_standoff + grip.finger_width / 2
        start_ws[2, 3] = lo[2] + ex.push_height_fraction * (hi[2] - lo[2]) + grip.pad_offset
        start = w.T_base_ws @ start_ws
        if yaw_offset(start, ex.neutral_yaw) > np.pi / 2:
            start = start @ FLIP
        ep.arm.move_to(at_height(start, 0.25, start[:3, :3]), ex.joint_speed, then=(start,))
        ep.arm.move_linear(start, ex.approach_speed)
        reference = baseline(ep.ft, ex.baseline_samples)
        goal = start.copy()
        goal[0, 3] -= 0.035
        body = w.objects["can"].body
        read, true = [], []

        def watch() -> bool:  # a guard that never trips: samples the sensor and the true finger force
            finger = np.zeros(3)
            for c in w.p.getContactPoints(bodyA=w.robot, bodyB=body):
                finger += c[9] * np.asarray(c[7]) + c[10] * np.asarray(c[11]) + c[12] * np.asarray(c[13])
            if np.linalg.norm(finger[:2]) > 0.05:
                read.append(np.linalg.norm((ep.ft.read().force - reference.force)[:2]))
                true.append(np.linalg.norm(finger[:2]))
            return False

        ep.arm.move_linear(goal, ex.push_speed, watch)
        moved = points.min(axis=0)[0] - transform_points(ep.world.object_pose_ws("can"), can.cloud).min(axis=0)[0]
    assert moved > 0.02  # metres: the finger did push it
    assert len(read) > 20
    # the sensor reads the push (noise 0.05 N a sample): medians within 25 %
    assert np.median(read) == pytest.approx(np.median(true), rel=0.25)
    assert np.median(read) > 0.1  # N
