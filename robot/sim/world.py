"""The pybullet world: table, container with real walls, staging area, catalog objects, the Panda.

Frames: pybullet's world is `base` (the Panda stands at its origin on the table top, z = 0).
The workspace `ws` is the container's inner floor corner, axes parallel to base.
Object poses are always T_base_obj of the catalog mesh frame; pybullet reports and resets a body by its
centre-of-mass frame (but creates it by its link frame); the conversion lives here only.
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import coacd
import numpy as np
import pybullet as pb
import trimesh
from pybullet_utils.bullet_client import BulletClient
from scipy.spatial.transform import Rotation

from core.catalog import CatalogObject
from core.config import DensepackConfig
from robot.base import Wrench
from robot.sim.cache import cache_root, write_atomic
from robot.sim.urdf import CONVEX_MARGIN, build_panda_urdf

#: a Panda configuration with the hand pointing down above the table
HOME_Q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, np.pi / 4])
TABLE_FRICTION = 0.5
#: the flange (sensor) sits this far along link 7's z from the link-7 frame (panda_joint8)
FLANGE_OFFSET = 0.107
CONTAINER_FRICTION = 0.5
#: CoACD's limit on the vertices of one convex part
MAX_PART_VERTICES = 64


def pose_to_matrix(pos: tuple[float, ...], quat: tuple[float, ...]) -> np.ndarray:
    # pybullet's own conversion: scipy's Rotation costs ~50 us a call, this runs every tick
    T = np.eye(4)
    T[:3, :3] = np.reshape(pb.getMatrixFromQuaternion(quat), (3, 3))
    T[:3, 3] = pos
    return T


def matrix_to_pose(T: np.ndarray) -> tuple[list[float], list[float]]:
    R = np.asarray(T[:3, :3], dtype=np.float64)  # scipy tests in float64 too
    # scipy's own test of a proper rotation (det > 0, R R^T isclose to I, atol 1e-12), here in
    # plain numpy: scipy's array-API version costs ~0.4 ms a call, and every IK call makes one
    eye = np.eye(3)
    valid = bool(np.linalg.det(R) > 0) and bool(np.all(np.abs(R @ R.T - eye) <= 1e-12 + 1e-5 * eye))
    quat = Rotation.from_matrix(R, assume_valid=valid).as_quat()
    return list(map(float, T[:3, 3])), list(map(float, quat))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross of (..., 3) arrays, the same products without its axis handling (~3x faster on
    the few vectors of a sensor sample, which runs every other tick)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (rad) of the rotation taking R_a to R_b."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def shrink(vertices: np.ndarray, margin: float) -> np.ndarray:
    """Scale a convex part about its box centre so each face moves in by about `margin`."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    ext = np.maximum(hi - lo, 1e-9)
    scale = np.maximum(ext - 2 * margin, 0.6 * ext) / ext
    return (lo + hi) / 2 + (vertices - (lo + hi) / 2) * scale


def write_obj_parts(path: Path, parts: list[np.ndarray]) -> None:
    """One OBJ object per convex part; pybullet makes a compound of their hulls."""
    lines, offset = [], 1
    for i, verts in enumerate(parts):
        hull = trimesh.convex.convex_hull(verts)
        lines.append(f"o part_{i}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in hull.vertices]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in hull.faces]
        offset += len(hull.vertices)
    text = "\n".join(lines) + "\n"
    write_atomic(path, lambda tmp: tmp.write_text(text))


@contextmanager
def quiet_stdout() -> Iterator[None]:
    """Silence C-level prints on fd 1 (pybullet's connect banner)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def connect(gui: bool = False) -> BulletClient:
    with quiet_stdout():
        return BulletClient(connection_mode=pb.GUI if gui else pb.DIRECT)


@dataclass
class ContactWatch:
    """Ground truth for the judge: the strongest contact between the robot (or what it holds)
    and anything else while the watch is on."""

    max_force: float = 0.0  # N
    other: str | None = None  # what was hit
    part: str | None = None  # robot link or held object that hit it
    point: list[float] | None = None  # where, base frame


@dataclass
class SimObject:
    obj: CatalogObject
    body: int
    T_obj_com: np.ndarray  # (4, 4) pybullet's base (inertial) frame in the object frame


class SimWorld:
    """One pybullet client holding the whole station; `step()` advances time and samples the F/T."""

    def __init__(self, config: DensepackConfig, seed: int = 0) -> None:
        self.config = config
        sim = config.sim
        self.rng = np.random.default_rng(seed)
        self.p = connect(sim.gui)
        self.p.setGravity(0, 0, -9.81)
        self.p.setPhysicsEngineParameter(fixedTimeStep=sim.time_step, numSolverIterations=sim.solver_iterations)
        self.dt = sim.time_step
        self.time = 0.0
        self.steps_per_sample = max(round(1.0 / (sim.ft_rate * sim.time_step)), 1)
        self._step_count = 0
        #: bumped by everything that changes the scene, so cameras know when to render again
        self.revision = 0
        self.ft_samples: deque[Wrench] = deque(maxlen=1000)
        self._velocity: dict[int, np.ndarray] = {}  # held body -> last sampled velocity (inertia term)
        self._attached: dict[int, int] = {}  # grasp constraint -> the body it holds
        self._after_wake: dict[int, tuple[list[float], list[float]]] = {}  # see set_object_velocity
        self.T_base_ws = np.eye(4)
        self.T_base_ws[:3, 3] = self.config.layout.ws_origin
        self.objects: dict[str, SimObject] = {}
        self.watch: ContactWatch | None = None
        self.static: dict[str, int] = {}
        self._build_table_and_container()
        self.urdf = build_panda_urdf(
            config.gripper, sim.finger_friction, sim.finger_spinning_friction, cache_root(config) / "urdf"
        )
        self.robot = self.p.loadURDF(str(self.urdf), useFixedBase=True, flags=pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT)
        self._index_robot()
        for j, q in zip(self.arm_joints, HOME_Q, strict=True):
            self.p.resetJointState(self.robot, j, q)
        for j in self.finger_joints:
            self.p.resetJointState(self.robot, j, config.gripper.max_opening / 2)
        # the Panda hand's fingers are mechanically coupled: one moves, the other mirrors it
        gear = self.p.createConstraint(
            self.robot,
            self.finger_joints[0],
            self.robot,
            self.finger_joints[1],
            jointType=pb.JOINT_GEAR,
            jointAxis=[1, 0, 0],
            parentFramePosition=[0, 0, 0],
            childFramePosition=[0, 0, 0],
        )
        # erp 0.8: the gear also pulls the positions back into mirror, as the hand's rack does; at
        # 0.1 they drifted 1.4 mm apart while holding, and a part released near one jaw stayed
        # pinched (the support: fingers stalled at 39.4 and 37.9 mm of 40, then lifted with the hand)
        self.p.changeConstraint(gear, gearRatio=-1, erp=0.8, maxForce=200)
        self.hold_arm(HOME_Q)
        self.hold_fingers(config.gripper.max_opening, config.gripper.grasp_force)

    # --- construction -------------------------------------------------------------------
    def _box(
        self,
        name: str,
        half: tuple[float, float, float],
        center: tuple[float, float, float],
        rgba: list[float],
        friction: float,
    ) -> None:
        col = self.p.createCollisionShape(pb.GEOM_BOX, halfExtents=half)
        vis = self.p.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba)
        body = self.p.createMultiBody(0.0, col, vis, basePosition=center)
        self.p.changeDynamics(body, -1, lateralFriction=friction)
        self.static[name] = body

    def _build_table_and_container(self) -> None:
        self._box("table", (0.6, 0.8, 0.02), (0.35, 0.0, -0.02), [0.6, 0.5, 0.4, 1], TABLE_FRICTION)
        W, D, H = self.config.container.inner
        t = self.config.layout.wall_thickness
        ox, oy, oz = self.config.layout.ws_origin
        grey = [0.7, 0.7, 0.75, 1]
        self._box(
            "container_floor",
            (W / 2 + t, D / 2 + t, oz / 2),
            (ox + W / 2, oy + D / 2, oz / 2),
            grey,
            CONTAINER_FRICTION,
        )
        walls = {
            "wall_x0": ((t / 2, D / 2 + t, H / 2), (ox - t / 2, oy + D / 2, oz + H / 2)),
            "wall_x1": ((t / 2, D / 2 + t, H / 2), (ox + W + t / 2, oy + D / 2, oz + H / 2)),
            "wall_y0": ((W / 2, t / 2, H / 2), (ox + W / 2, oy - t / 2, oz + H / 2)),
            "wall_y1": ((W / 2, t / 2, H / 2), (ox + W / 2, oy + D + t / 2, oz + H / 2)),
        }
        for name, (half, center) in walls.items():
            self._box(name, half, center, grey, CONTAINER_FRICTION)

    def _index_robot(self) -> None:
        names = {}
        for j in range(self.p.getNumJoints(self.robot)):
            info = self.p.getJointInfo(self.robot, j)
            names[info[1].decode()] = j
        self.arm_joints = [names[f"panda_joint{i}"] for i in range(1, 8)]
        self.finger_joints = [names["panda_finger_joint_left"], names["panda_finger_joint_right"]]
        self.hand_joint = names["panda_hand_joint"]
        self.tcp_link = self.hand_joint  # the hand link's frame is the tcp frame
        self.gripper_links = [self.tcp_link, *self.finger_joints]
        self.gripper_mass = sum(self.p.getDynamicsInfo(self.robot, link)[0] for link in self.gripper_links)
        info = [self.p.getJointInfo(self.robot, j) for j in self.arm_joints]
        self.q_lower = np.array([i[8] for i in info])
        self.q_upper = np.array([i[9] for i in info])
        self.q_effort = np.array([i[10] for i in info])
        self.q_velocity = np.array([i[11] for i in info])

    # --- objects --------------------------------------------------------------------------
    def _mesh_digest(self, obj: CatalogObject) -> str:
        mesh = obj.mesh
        return hashlib.sha1(
            np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes()
            + np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes()
        ).hexdigest()[:16]

    def _visual_file(self, obj: CatalogObject) -> str:
        out = cache_root(self.config) / "visual" / f"{self._mesh_digest(obj)}.obj"
        if not out.exists():
            write_atomic(out, obj.mesh.export)
        return str(out)

    def _collision_file(self, obj: CatalogObject) -> str:
        """An OBJ of convex parts for `obj`, shrunk by pybullet's collision margin, cached by mesh
        hash and decomposition settings.

        Near-convex meshes are one hull; concave ones are decomposed by CoACD, whose parts follow
        the surface: V-HACD's hulls bridged the duck's concavities, a simulated duck up to 8 mm
        fatter than the mesh the planner packs, so fingers planned clear of it touched it."""
        mesh = obj.mesh
        sim = self.config.sim
        threshold = sim.decomposition_threshold
        hull = obj.volume >= sim.convex_ratio * float(mesh.convex_hull.volume)
        # named by everything the parts depend on: the one hull, or CoACD's settings
        how = "hull" if hull else f"coacd{threshold:g}_v{MAX_PART_VERTICES}"
        out = cache_root(self.config) / "parts" / f"{self._mesh_digest(obj)}_{how}_m{CONVEX_MARGIN:g}.obj"
        if out.exists():
            return str(out)
        if hull:
            parts = [np.asarray(mesh.convex_hull.vertices)]
        else:
            coacd.set_log_level("error")
            pieces = coacd.run_coacd(
                coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)),
                threshold=threshold,
                max_ch_vertex=MAX_PART_VERTICES,
                seed=0,
            )
            parts = [np.asarray(vertices) for vertices, _ in pieces]
        write_obj_parts(out, [shrink(v, CONVEX_MARGIN) for v in parts])
        return str(out)

    def add_object(self, key: str, obj: CatalogObject, T_base_obj: np.ndarray) -> SimObject:
        """Create `obj` at T_base_obj under the name `key` (an order may hold one id twice)."""
        if key in self.objects:
            raise ValueError(f"object {key!r} is already in the world")
        mesh: trimesh.Trimesh = obj.mesh
        if obj.watertight and mesh.volume > 0:
            T_com_obj = np.asarray(mesh.principal_inertia_transform)
            T_obj_com = np.linalg.inv(T_com_obj)
            inertia = np.asarray(mesh.principal_inertia_components) * obj.mass / mesh.volume
        else:
            lo, hi = obj.bounds
            T_obj_com = np.eye(4)
            T_obj_com[:3, 3] = (lo + hi) / 2
            e = hi - lo
            inertia = obj.mass / 12 * np.array([e[1] ** 2 + e[2] ** 2, e[0] ** 2 + e[2] ** 2, e[0] ** 2 + e[1] ** 2])
        col = self.p.createCollisionShape(pb.GEOM_MESH, fileName=self._collision_file(obj))
        # cameras see the true surface, not the convex parts physics uses
        vis = self.p.createVisualShape(
            pb.GEOM_MESH, fileName=self._visual_file(obj), rgbaColor=list(self.rng.uniform(0.3, 1, 3)) + [1]
        )
        ipos, iquat = matrix_to_pose(T_obj_com)
        pos, quat = matrix_to_pose(T_base_obj)  # createMultiBody takes the link frame, not the COM
        body = self.p.createMultiBody(
            baseMass=obj.mass,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=pos,
            baseOrientation=quat,
            baseInertialFramePosition=ipos,
            baseInertialFrameOrientation=iquat,
        )
        # pybullet's createMultiBody ignores the inertia of a mesh shape we computed; set it here.
        # Friction anchors hold static friction: without them a duck resting on the support crept
        # 7.5 mm and 5 deg in 6 s with nothing touching it
        self.p.changeDynamics(
            body,
            -1,
            lateralFriction=obj.friction,
            localInertiaDiagonal=list(map(float, inertia)),
            spinningFriction=0.001,
            rollingFriction=0.0005,
            frictionAnchor=True,
        )
        if self.config.sim.sleep_threshold > 0:
            self.p.changeDynamics(
                body,
                -1,
                activationState=pb.ACTIVATION_STATE_ENABLE_SLEEPING,
                sleepThreshold=self.config.sim.sleep_threshold,
            )
        sim_obj = SimObject(obj, body, T_obj_com)
        self.revision += 1
        self.objects[key] = sim_obj
        return sim_obj

    def remove_object(self, key: str) -> None:
        body = self.objects.pop(key).body
        self._after_wake.pop(body, None)
        self.p.removeBody(body)
        if self.config.sim.sleep_threshold > 0:  # what rested on it must not sleep on in the air
            for o in self.objects.values():
                self.p.changeDynamics(o.body, -1, activationState=pb.ACTIVATION_STATE_WAKE_UP)
        self.revision += 1

    def object_pose(self, key: str) -> np.ndarray:
        """True T_base_obj of a simulated object."""
        o = self.objects[key]
        pos, quat = self.p.getBasePositionAndOrientation(o.body)
        return pose_to_matrix(pos, quat) @ np.linalg.inv(o.T_obj_com)

    def object_pose_ws(self, key: str) -> np.ndarray:
        """True T_ws_obj of a simulated object (in the container's frame, as plans are)."""
        return np.linalg.inv(self.T_base_ws) @ self.object_pose(key)

    def set_object_pose(self, key: str, T_base_obj: np.ndarray) -> None:
        o = self.objects[key]
        pos, quat = matrix_to_pose(T_base_obj @ o.T_obj_com)
        self.p.resetBasePositionAndOrientation(o.body, pos, quat)
        self.set_object_velocity(key, [0, 0, 0], [0, 0, 0])

    def set_object_velocity(self, key: str, linear: list[float], angular: list[float]) -> None:
        """Set a simulated object's base velocity (base frame, m/s and rad/s) and wake it: a
        sleeping body takes a reset pose but hangs there, and ignores a velocity, until woken."""
        body = self.objects[key].body
        self.p.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_WAKE_UP)
        self.p.resetBaseVelocity(body, linear, angular)
        if self.config.sim.sleep_threshold > 0 and (any(linear) or any(angular)):
            # Bullet clears the velocity of a body in the step it wakes from sleep: set it again after
            self._after_wake[body] = (list(linear), list(angular))
        self.revision += 1

    def object_speed(self, key: str) -> float:
        lin, ang = self.p.getBaseVelocity(self.objects[key].body)
        return float(np.linalg.norm(lin) + 0.05 * np.linalg.norm(ang))

    # --- robot state ------------------------------------------------------------------------
    def tcp_pose(self) -> np.ndarray:
        state = self.p.getLinkState(self.robot, self.tcp_link, computeForwardKinematics=True)
        return pose_to_matrix(state[4], state[5])

    def arm_q(self) -> np.ndarray:
        return np.array([s[0] for s in self.p.getJointStates(self.robot, self.arm_joints)])

    def finger_q(self) -> np.ndarray:
        return np.array([s[0] for s in self.p.getJointStates(self.robot, self.finger_joints)])

    def hold_arm(self, q: np.ndarray) -> None:
        for j, target, effort, vmax in zip(self.arm_joints, q, self.q_effort, self.q_velocity, strict=True):
            self.p.setJointMotorControl2(
                self.robot,
                j,
                pb.POSITION_CONTROL,
                targetPosition=float(target),
                force=float(effort) * 4,
                maxVelocity=float(vmax),
                positionGain=0.6,
            )

    def hold_fingers(self, width: float, force: float) -> None:
        for j in self.finger_joints:
            self.p.setJointMotorControl2(
                self.robot,
                j,
                pb.POSITION_CONTROL,
                targetPosition=max(width / 2, 0.0),
                force=force,
                maxVelocity=0.05,
                positionGain=0.3,
            )

    # --- time -------------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.p.stepSimulation()
            if self._after_wake:
                for body, (linear, angular) in self._after_wake.items():
                    self.p.resetBaseVelocity(body, linear, angular)
                self._after_wake.clear()
            self.revision += 1
            self.time += self.dt
            self._step_count += 1
            if self._step_count % self.steps_per_sample == 0:
                held = self.held_bodies()  # serves the sensor and the contact watch
                self.ft_samples.append(self._sense_wrench(held))
                if self.watch is not None:
                    self._record_contacts(self.watch, held)

    def _record_contacts(self, watch: ContactWatch, held: set[int]) -> None:
        ignore = {self.robot, *held}
        for body in ignore:
            for c in self.p.getContactPoints(bodyA=body):
                if c[2] in ignore or c[9] <= watch.max_force:
                    continue
                watch.max_force = float(c[9])
                watch.other = self.body_name(c[2])
                watch.part = self.link_name(c[3]) if body == self.robot else self.body_name(body)
                watch.point = [round(float(v), 4) for v in c[5]]

    def link_name(self, link: int) -> str:
        return "panda_link0" if link < 0 else self.p.getJointInfo(self.robot, link)[12].decode()

    def body_name(self, body: int) -> str:
        for key, o in self.objects.items():
            if o.body == body:
                return key
        for name, b in self.static.items():
            if b == body:
                return name
        return f"body {body}"

    def attach(self, body: int, max_force: float) -> int:
        """Hold `body` rigidly in the hand where it is now (the fin-ray pads' wrap, which convex
        contacts cannot give); at most `max_force` N, so a hard knock still makes it slip."""
        hand = self.p.getLinkState(self.robot, self.tcp_link)
        T_hand = pose_to_matrix(hand[0], hand[1])  # the link's centre-of-mass frame, as constraints use
        T_obj = pose_to_matrix(*self.p.getBasePositionAndOrientation(body))
        pos, quat = matrix_to_pose(np.linalg.inv(T_hand) @ T_obj)
        cid = self.p.createConstraint(
            self.robot, self.tcp_link, body, -1, pb.JOINT_FIXED, [0, 0, 0], pos, [0, 0, 0], parentFrameOrientation=quat
        )
        self.p.changeConstraint(cid, maxForce=max_force, erp=0.8)
        self._attached[cid] = body
        return cid

    def detach(self, constraint: int) -> None:
        self.p.removeConstraint(constraint)
        self._attached.pop(constraint, None)

    def anchor_friction(self, bodies: list[int], on: bool) -> None:
        """Friction anchors on the finger pads and on `bodies` (Bullet anchors a contact point
        when either body asks for it)."""
        for link in self.finger_joints:
            self.p.changeDynamics(self.robot, link, frictionAnchor=on)
        live = {o.body for o in self.objects.values()}
        for body in bodies:
            if body in live:
                self.p.changeDynamics(body, -1, frictionAnchor=on)

    def squeezed_bodies(self) -> set[int]:
        """Object bodies touching both fingers: what a grasp closing now would hold. The table and
        the walls never are."""
        left, right = (
            {c[2] for c in self.p.getContactPoints(bodyA=self.robot, linkIndexA=j)} for j in self.finger_joints
        )
        return left & right & {o.body for o in self.objects.values()}

    def held_bodies(self) -> set[int]:
        """Object bodies a grasp holds (`attach`): they ride with the tool. Anything else the hand
        touches is a contact the sensor must read, an object the closed fingers push included
        (touching both fingers, it was read as carried: the push felt no friction at all)."""
        live = {o.body for o in self.objects.values()}
        return {body for body in self._attached.values() if body in live}

    def _sense_wrench(self, held: set[int]) -> Wrench:
        """What the wrist sensor at the flange reads, in base, plus white noise.

        The tool is the hand, the fingers and whatever they hold. Its load is the gripper's
        weight, contact forces from other bodies on the hand and fingers, and for a held object
        its weight, its inertia and the contact forces on it (Newton on the object, so the pads'
        friction need not be read). pybullet's joint reaction forces and its per-contact friction
        reports carry large solver artefacts under position control; normal forces do not."""
        flange = self.p.getLinkState(self.robot, self.arm_joints[-1], computeForwardKinematics=True)
        z_axis = np.asarray(pb.getMatrixFromQuaternion(flange[5]))[[2, 5, 8]]  # the rotation's third column
        origin = np.asarray(flange[4]) + z_axis * FLANGE_OFFSET
        g = np.array([0.0, 0.0, -9.81])
        force = g * self.gripper_mass
        torque = cross(np.asarray(self.p.getLinkState(self.robot, self.tcp_link)[0]) - origin, force)
        loads: list[tuple[np.ndarray, np.ndarray]] = []
        for link in self.gripper_links:
            for c in self.p.getContactPoints(bodyA=self.robot, linkIndexA=link):
                if c[2] not in held:
                    loads.append((np.asarray(c[5]), c[9] * np.asarray(c[7])))
        for body in held:
            pos, _ = self.p.getBasePositionAndOrientation(body)
            mass = self.p.getDynamicsInfo(body, -1)[0]
            v = np.asarray(self.p.getBaseVelocity(body)[0])
            a = (v - self._velocity.get(body, v)) / (self.steps_per_sample * self.dt)
            self._velocity[body] = v
            loads.append((np.asarray(pos), mass * (g - a)))
            for c in self.p.getContactPoints(bodyA=body):
                if c[2] != self.robot:
                    loads.append((np.asarray(c[5]), c[9] * np.asarray(c[7])))
        for body in set(self._velocity) - held:
            del self._velocity[body]
        if loads:
            points, forces = np.array([p for p, _ in loads]), np.array([f for _, f in loads])
            force = force + forces.sum(axis=0)
            torque = torque + cross(points - origin, forces).sum(axis=0)
        sim = self.config.sim
        force = force + self.rng.normal(0, sim.ft_force_noise, 3)
        torque = torque + self.rng.normal(0, sim.ft_torque_noise, 3)
        return Wrench(force, torque, self.time)

    def blown_up(self) -> str | None:
        """A physics blow-up: an object flung far away or moving absurdly fast."""
        for key, o in self.objects.items():
            pos, _ = self.p.getBasePositionAndOrientation(o.body)
            if not np.all(np.isfinite(pos)) or np.linalg.norm(pos) > 3.0 or self.object_speed(key) > 5.0:
                return (
                    f"physics blow-up: object {key!r} at {np.round(pos, 3).tolist()}; the simulation cannot "
                    "go on from here: abort the order (a resume meets the same world)"
                )
        return None

    def close(self) -> None:
        if self.p is not None:
            self.p.disconnect()
            self.p = None
