"""A packing episode in physics: perceive, plan, pick, carry, guarded descent, release, push, judge.

Each object waits at a random stable pose in the staging area; perception reports C_k and the
target pose; the planner plans against C_k; the skills execute on the drivers; the outcome is
judged from the simulator's ground truth (paper Sec. Execution Robustness categories).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from core.catalog import Catalog, CatalogObject
from core.config import DensepackConfig
from core.episode import (
    Ablation,
    BodyCache,
    EpisodeResult,
    Placement,
    Planner,
    check_choices,
    make_placement,
    plan_one,
    summarise,
)
from core.geometry import transform_points
from core.push import PushOutcome
from core.scene import build_container_state
from robot.base import DeviceError, UnreachablePoseError
from robot.sim.drivers import SimArm, SimForceTorqueSensor, SimGripper
from robot.sim.oracle import OraclePerception
from robot.sim.world import ContactWatch, SimWorld
from robot.skills import (
    Station,
    choose_flip,
    consolidation_push,
    guarded_descent,
    move_above,
    pick,
    release,
    retract,
)

#: the staged object is settled when it moves slower than this (m/s, see SimWorld.object_speed)
SETTLED_SPEED = 2e-3
#: a contact this strong (N) between the carried tool and anything else is an approach collision
APPROACH_CONTACT_FORCE = 2.0


@dataclass
class Judge:
    """Ground-truth verdicts from the simulator."""

    world: SimWorld
    config: DensepackConfig

    def disturbed(self, before: dict[str, np.ndarray]) -> list[str]:
        """Placed objects that moved more than the distance or tilted (their z axis turned) more
        than the angle since `before` (key -> T_base_obj); yaw alone is not a disturbance."""
        ex = self.config.execution
        out = []
        for key, T0 in before.items():
            T = self.world.object_pose(key)
            moved = np.linalg.norm(T[:3, 3] - T0[:3, 3])
            tilt = np.arccos(np.clip(T0[:3, 2] @ T[:3, 2], -1.0, 1.0))
            if moved > ex.disturbance_distance or tilt > ex.disturbance_angle:
                out.append(f"{key} ({moved * 1000:.0f} mm, {np.degrees(tilt):.0f} deg)")
        return out


class PhysicsEpisode:
    """Owns the simulated station for one episode; `run()` packs the order."""

    def __init__(self, catalog: Catalog, config: DensepackConfig, *, seed: int = 0) -> None:
        self.catalog = catalog
        self.config = config
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.world = SimWorld(config, seed=seed)
        self.arm, self.gripper, self.ft = SimArm(self.world), SimGripper(self.world), SimForceTorqueSensor(self.world)
        for device in (self.arm, self.gripper, self.ft):
            device.connect()
        self.station = Station(self.arm, self.gripper, self.ft, self.world.T_base_ws, config)
        self.perception = OraclePerception(self.world, seed=seed + 7)
        self.judge = Judge(self.world, config)
        self.placed: list[str] = []  # world keys of objects released into the container

    def close(self) -> None:
        for device in (self.arm, self.gripper, self.ft):
            device.disconnect()
        self.world.close()

    def __enter__(self) -> PhysicsEpisode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- staging ----------------------------------------------------------------------------
    def stage(self, key: str, obj: CatalogObject) -> None:
        """Drop the next object at a random position and yaw in the staging area and let it settle."""
        lay = self.config.sim.layout
        a = self.rng.uniform(-np.pi, np.pi)
        T = np.eye(4)
        T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
        T[:2, 3] = np.asarray(lay.staging_center) + self.rng.uniform(-1, 1, 2) * np.asarray(lay.staging_half_size)
        T[2, 3] = -float(obj.mesh.vertices[:, 2].min()) + 0.002
        self.world.add_object(key, obj, T)
        for _ in range(100):
            self.world.step(12)
            if self.world.object_speed(key) < SETTLED_SPEED:
                break

    def _discard(self, key: str) -> None:
        if key in self.world.objects and key not in self.placed:
            self.world.remove_object(key)

    def _recover(self) -> None:
        """After a failed placement: let go, go back up and home, whatever the arm was doing."""
        try:
            self.gripper.open(self.config.gripper.max_opening)
            retract(self.station)
        except DeviceError:
            pass
        self.arm.home(self.config.execution.joint_speed)

    # --- one placement ------------------------------------------------------------------------
    def place(self, k: int, obj: CatalogObject, bodies: BodyCache, planner: Planner, ablation: Ablation) -> Placement:
        key = f"{k}:{obj.id}"
        self.stage(key, obj)
        t0 = time.perf_counter()
        cloud = self.perception.container_cloud(self.placed)
        T_base_obj_seen = self.perception.staged_pose(key)
        state = build_container_state(cloud, self.config, device=self.config.cma.device)
        t1 = time.perf_counter()
        plan, _ = plan_one(
            obj, state, self.config, bodies, planner=planner, ablation=ablation, seed=self.seed * 1000 + k
        )
        scene_seconds = (t1 - t0) + (time.perf_counter() - t1 - plan.seconds)
        T_ws_base = np.linalg.inv(self.world.T_base_ws)

        def record(failure: str | None, pushes: list[PushOutcome], detail: str = "", **extra: object) -> Placement:
            T_final = T_ws_base @ self.world.object_pose(key) if key in self.world.objects else plan.T_ws_obj
            return make_placement(
                obj,
                plan,
                planner,
                T_final,
                failure,
                scene_seconds,
                pushes,
                detail=detail,
                execution_seconds=time.perf_counter() - t_exec,
                sim_seconds=self.world.time - sim0,
                **extra,
            )

        t_exec, sim0 = time.perf_counter(), self.world.time
        self.arm.home(self.config.execution.joint_speed)  # a known arm configuration for every placement
        if not plan.feasible:
            self._discard(key)
            return record("optimizer-infeasible", [], "no feasible pose found")
        before = {p: self.world.object_pose(p) for p in self.placed}
        T_base_plan = self.world.T_base_ws @ plan.T_ws_obj
        ex = self.config.execution
        # the grasp must serve at the pick, after the lift, above the goal and at the goal
        lifted = [T.copy() for T in (T_base_obj_seen, T_base_plan)]
        lifted[0][2, 3] += ex.lift_height
        lifted[1][2, 3] = self.station.transport_z + ex.approach_offset
        grasp = choose_flip(
            obj.grasp.T_obj_tcp, [T_base_obj_seen, T_base_plan, *lifted], ex.neutral_yaw, self.arm.reachable
        )
        try:
            staged_z = self.world.object_pose(key)[2, 3]
            picked = pick(self.station, T_base_obj_seen @ grasp, obj.grasp.width)
            rose = self.world.object_pose(key)[2, 3] - staged_z
            if rose < self.config.execution.hold_fraction * self.config.execution.lift_height:
                self._recover()
                self._discard(key)
                return record(
                    "grasp failure",
                    [],
                    f"object rose {rose * 1000:.0f} mm of the "
                    f"{self.config.execution.lift_height * 1000:.0f} mm lift (gripper says holding={picked.holding})",
                )
            goal = T_base_plan @ grasp
            hang = float(np.linalg.norm(transform_points(np.linalg.inv(grasp), obj.cloud), axis=1).max())
            self.world.watch = watch = ContactWatch()
            carried = move_above(self.station, goal, hang)
            self.world.watch = None
            if carried.stopped_by_guard or watch.max_force > APPROACH_CONTACT_FORCE:
                detail = f"{watch.part} hit {watch.other} ({watch.max_force:.1f} N at {watch.point}) while carrying"
                if carried.stopped_by_guard:
                    self._recover()
                    self.placed.append(key)  # it dropped where it was stopped; judge it with the rest
                    return record("approach collision", [], detail + "; the force guard stopped the arm")
                approach_failure: str | None = "approach collision"
            else:
                approach_failure, detail = None, ""
            self.world.watch = touch = ContactWatch()
            descent = guarded_descent(self.station, goal)
            self.world.watch = None
            release(self.station, obj.grasp.width)
            retract(self.station)
            self.placed.append(key)
            pushes: list[PushOutcome] = []
            if self.config.push.enabled and ablation != "A2":
                if self.config.push.perceive_released:
                    believed = T_ws_base @ self.perception.object_pose(key)
                else:
                    believed = plan.T_ws_obj.copy()
                    believed[2, 3] += descent.contact_z - descent.planned_z
                pushes = consolidation_push(self.station, bodies.get(obj, with_gripper=False), believed, state)
        except UnreachablePoseError as err:
            self.world.watch = None
            self._recover()
            self._discard(key)
            return record("unreachable pose", [], str(err))
        self.world.step(int(0.3 / self.world.dt))
        failure, notes = approach_failure, [detail] if detail else []
        if descent.above_plan > self.config.execution.insertion_abort_margin:
            failure = failure or "insertion abort"
            notes.append(
                f"descent stopped {descent.above_plan * 1000:.0f} mm above the plan: {touch.part} on "
                f"{touch.other} at {touch.point}"
            )
        moved = self.judge.disturbed(before)
        if moved:
            failure = failure or "post-release disturbance"
            notes.append(f"disturbed {', '.join(moved)}")
        ws_z = self.world.T_base_ws[2, 3]
        return record(
            failure,
            pushes,
            "; ".join(notes),
            contact_height=descent.contact_z - ws_z,
            planned_tcp_height=descent.planned_z - ws_z,
        )

    # --- the episode ---------------------------------------------------------------------------
    def run(
        self,
        order: list[str],
        *,
        planner: Planner = "cma",
        ablation: Ablation = "A0",
        on_placement: Callable[[Placement], None] | None = None,
    ) -> EpisodeResult:
        check_choices(planner, ablation)
        objects = self.catalog.resolve(order)  # unknown ids fail here, before any motion
        bodies = BodyCache(self.config)
        placements: list[Placement] = []
        for k, obj in enumerate(objects):
            p = self.place(k, obj, bodies, planner, ablation)
            fault = self.world.blown_up()
            if fault:
                p.failure, p.placed, p.detail = "physics fault", False, fault
            placements.append(p)
            if on_placement is not None:
                on_placement(p)
            if fault:
                break
        T_ws_base = np.linalg.inv(self.world.T_base_ws)
        final = {key: T_ws_base @ self.world.object_pose(key) for key in self.placed}
        placed = [(self.world.objects[key].obj, T) for key, T in final.items()]
        summary = summarise(objects, placed, placements, self.config)
        execution = [p.execution_seconds for p in placements]
        sim = [p.sim_seconds for p in placements]
        summary.update(
            mode="sim",
            end_to_end_success=bool(
                len(placements) == len(objects)
                and all(p.failure is None for p in placements)
                and summary["objects_packed"] == len(objects)
            ),
            execution_seconds=execution,
            execution_seconds_median=float(np.median(execution)) if execution else 0.0,
            sim_seconds_total=float(sum(sim)),
            real_time_factor=float(sum(sim) / max(sum(execution), 1e-9)),
        )
        return EpisodeResult(placements, summary, {key.split(":", 1)[1]: T for key, T in final.items()})


def run_physics_episode(
    catalog: Catalog,
    order: list[str],
    config: DensepackConfig,
    *,
    planner: Planner = "cma",
    ablation: Ablation = "A0",
    seed: int = 0,
    on_placement: Callable[[Placement], None] | None = None,
) -> EpisodeResult:
    """Pack `order` (catalog ids) with the simulated Panda; unknown ids fail before any motion."""
    catalog.resolve(order)
    with PhysicsEpisode(catalog, config, seed=seed) as episode:
        return episode.run(order, planner=planner, ablation=ablation, on_placement=on_placement)
