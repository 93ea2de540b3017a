"""A packing episode in physics: perceive, plan, pick, carry, guarded descent, release, push, judge.

Each object waits at a random stable pose in the staging area; perception reports C_k and the
target pose; the planner plans against C_k; the skills execute on the drivers; the outcome is
judged from the simulator's ground truth (paper Sec. Execution Robustness categories).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from core.catalog import Catalog, CatalogObject, load_catalog
from core.choices import Ablation, Planner
from core.config import DensepackConfig
from core.episode import BodyCache, EpisodeResult, Placement, check_choices, make_placement, plan_one, summarise
from core.geometry import transform_points
from core.metrics import outside_extent
from core.perception.errors import (
    CalibrationError,
    CameraMoved,
    NoObjectFound,
    ObjectOutOfView,
    ObjectsTouching,
    PerceptionError,
    StagingCrowded,
    UnrecognisedObject,
)
from core.perception.metrics import Symmetry, mesh_symmetry, tilt_up_to_symmetry
from core.planner import PlanResult
from core.push import PushOutcome, pushed
from core.scene import ContainerState, PlanningBody, build_container_state
from robot.base import CameraFault, DeviceError, MotionStopped, UnreachablePoseError
from robot.loop import (
    PlanOutcome,
    SceneView,
    StationFault,
    plan_detail,
    plan_failure,
    relocate_detail,
    untracked_detail,
)
from robot.perception import CameraPerception, Percept, Perception
from robot.sim.drivers import SimArm, SimForceTorqueSensor, SimGripper
from robot.sim.rig import sim_perception
from robot.sim.world import ContactWatch, SimWorld
from robot.skills import (
    NO_CONTACT,
    DescentResult,
    PlacementCheck,
    Station,
    carry_threshold,
    consolidation_push,
    floor_gap,
    guarded_descent,
    hand_in_container,
    move_above,
    pick,
    release,
    retract,
)

#: the staged object is settled when it moves slower than this (m/s, see SimWorld.object_speed)
SETTLED_SPEED = 2e-3
#: a contact this strong (N) between the carried tool and anything else is an approach collision
APPROACH_CONTACT_FORCE = 2.0
#: the recorded failure of each perception error that spoils only its placement
PERCEPTION_FAILURES: dict[type[PerceptionError], str] = {
    NoObjectFound: "no object found",
    ObjectOutOfView: "object out of view",
    StagingCrowded: "staging crowded",
    ObjectsTouching: "objects touching",
    UnrecognisedObject: "unrecognised object",
}


def stage_object(world: SimWorld, key: str, obj: CatalogObject, rng: np.random.Generator) -> None:
    """Drop `obj` upright at a random yaw with its footprint centre at a random point of the staging
    area (mesh origins can lie anywhere), and let it settle into a stable pose."""
    lay = world.config.layout
    a = rng.uniform(-np.pi, np.pi)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    centre = np.r_[obj.mesh.bounds.mean(axis=0)[:2], 0.0]
    goal = np.asarray(lay.staging_center) + rng.uniform(-1, 1, 2) * np.asarray(lay.staging_half_size)
    T[:2, 3] = goal - (T[:3, :3] @ centre)[:2]
    T[2, 3] = -float(obj.mesh.vertices[:, 2].min()) + 0.002
    world.add_object(key, obj, T)
    for _ in range(100):
        world.step(12)
        if world.object_speed(key) < SETTLED_SPEED:
            break


@dataclass
class Judge:
    """Ground-truth verdicts from the simulator."""

    world: SimWorld
    config: DensepackConfig
    _symmetry: dict[str, Symmetry] = field(default_factory=dict)

    def tilt(self, key: str, T_a: np.ndarray, T_b: np.ndarray) -> float:
        """How far (rad) object `key` at pose T_b is turned over from T_a, any turn about the
        world's z aside and up to the part's symmetries: the YCB orange, rolled in place, read as
        toppled 68-108 deg (`tilt_up_to_symmetry`)."""
        obj = self.world.objects[key].obj
        if obj.id not in self._symmetry:
            self._symmetry[obj.id] = mesh_symmetry(obj.mesh)
        return tilt_up_to_symmetry(T_a[:3, :3], T_b[:3, :3], self._symmetry[obj.id])

    def disturbed(self, before: dict[str, np.ndarray]) -> list[str]:
        """Placed objects whose centroid moved more than the distance or that tilted more than the
        angle since `before` (key -> T_base_obj); yaw alone is not a disturbance, nor a roll that
        maps the part onto itself (`tilt`). The centroid, not the mesh frame's origin, which may
        lie off the part (the YCB banana's, 135 mm: a 5 deg turn in place moved it 11.8 mm)."""
        ex = self.config.execution
        out = []
        for key, T0 in before.items():
            T = self.world.object_pose(key)
            centroid = np.asarray(self.world.objects[key].obj.mesh.centroid, float)
            moved = np.linalg.norm(transform_points(T, centroid[None]) - transform_points(T0, centroid[None]))
            tilt = self.tilt(key, T0, T)
            if moved > ex.disturbance_distance or tilt > ex.disturbance_angle:
                out.append(f"{key} ({moved * 1000:.0f} mm, {np.degrees(tilt):.0f} deg)")
        return out

    def fell_over(self, key: str, T_ws_planned: np.ndarray) -> str | None:
        """How far object `key` turned over from its planned orientation (`tilt`) when that is
        more than the disturbance angle; None when it rests as planned.

        A released object that falls over (an L sliding off a curved back onto its side) but
        disturbs nothing and stays inside is placed in the paper's terms: its end-to-end success
        counts "an aborted insertion, dropped grasp, or toppled neighbor". It is recorded
        (`Placement.fell_over`) and counted apart (`end_to_end_upright`)."""
        T = self.world.object_pose_ws(key)
        tilt = self.tilt(key, T_ws_planned, T)
        if tilt <= self.config.execution.disturbance_angle:
            return None
        return f"{key} toppled after release ({np.degrees(tilt):.0f} deg off its planned orientation)"

    def left_container(self, key: str, obj: CatalogObject) -> str | None:
        """How object `key` ended outside the container (above the height limit included), in ws
        millimetres; None when it lies inside."""
        spans = outside_extent(transform_points(self.world.object_pose_ws(key), obj.cloud), self.config.container)
        return None if spans is None else f"{key} ended outside the container ({spans} mm)"


@dataclass
class _Attempt:
    """What one placement has gathered so far, phase by phase."""

    k: int
    obj: CatalogObject
    key: str  # the object's name in the world
    percept: Percept | None = None
    state: ContainerState | None = None
    plan: PlanResult | None = None
    body: PlanningBody | None = None  # the composite body the plan was made with
    perceived_id: str | None = None
    perception_seconds: float = 0.0
    scene_seconds: float = 0.0
    t_exec: float = 0.0
    sim0: float = 0.0
    before: dict[str, np.ndarray] = field(default_factory=dict)
    goal: np.ndarray | None = None
    reach: PlacementCheck | None = None  # the plan's reach check; the pick takes its grasp
    descent: DescentResult | None = None
    touch: ContactWatch | None = None
    pushes: list[PushOutcome] = field(default_factory=list)
    late_failure: str | None = None
    detail: str = ""
    notes: list[str] = field(default_factory=list)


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
        self._perception: Perception | None = None
        self._recalibrate = False  # a camera moved: calibrate again before the next perceive
        self.judge = Judge(self.world, config)
        self.placed: list[str] = []  # world keys of objects released into the container

    @classmethod
    def for_order(
        cls, catalog_path: str, config: DensepackConfig, seed: int, items: list[str], finished: list[dict[str, Any]]
    ) -> PhysicsEpisode:
        """A station ready for an order of the catalog at `catalog_path` (what a station process
        builds), with the placements an interrupted run already made put back."""
        catalog = load_catalog(catalog_path, config)
        episode = cls(catalog, config, seed=seed)
        episode.begin(items)
        episode.restore(finished)
        return episode

    @property
    def perception(self) -> Perception:
        """The configured perception, the cameras calibrated on first use (CalibrationError names
        a camera that cannot see the marker)."""
        if self._perception is None:
            self._perception = sim_perception(self.world, self.catalog, self.config, seed=self.seed + 7)
        return self._perception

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
        stage_object(self.world, key, obj, self.rng)

    def _discard(self, key: str) -> None:
        if key in self.world.objects and key not in self.placed:
            self.world.remove_object(key)

    def _recover(self) -> None:
        """After a failed placement: let go, go back up and home. An arm that cannot go up out of
        the container faults the station, as the real one does: a joint move home from there
        sweeps the hand through the packed parts."""
        try:
            self.gripper.open(self.config.gripper.max_opening)
            retract(self.station)
        except MotionStopped:
            raise  # the operator's abort: the arm stays where it stopped
        except DeviceError as err:
            if hand_in_container(self.station):
                raise StationFault(f"the arm cannot go up out of the container: {err}") from None
        self.arm.home(self.config.execution.joint_speed)

    # --- the placement loop: one phase at a time (the station state machine drives it) ----------
    def begin(self, order: list[str], *, planner: Planner = "cma", ablation: Ablation = "A0") -> int:
        """Prepare to pack `order` (catalog ids); unknown ids fail here, before any motion."""
        check_choices(planner, ablation)
        self.objects = self.catalog.resolve(order)
        self.planner, self.ablation = planner, ablation
        self.bodies = BodyCache(self.config)
        self.placements: list[Placement] = []
        self.station_fault: str | None = None
        return len(self.objects)

    def restore(self, finished: list[dict[str, Any]]) -> None:
        """Resume an interrupted order: the placements it already made are put back where they
        ended (their records' T_ws_obj), so perception finds the container as it was."""
        for record in finished:
            placement = Placement.from_record(record)
            self.placements.append(placement)
            if placement.placed or placement.released:
                k = len(self.placements) - 1
                key = f"{k}:{placement.object_id}"
                T_base = self.world.T_base_ws @ np.asarray(placement.T_ws_obj)
                self.world.add_object(key, self.catalog[placement.object_id], T_base)
                self.placed.append(key)
                self.perception.remember(self.catalog[placement.object_id], T_base)
        self.world.step(int(0.5 / self.world.dt))

    def perceive(self, k: int) -> str | None:
        """Stage object k and perceive; a recorded failure's category, or None. Raises StationFault
        when the station cannot see (a camera fault, a failed calibration) or physics blew up."""
        fault = self.world.blown_up()
        if fault:
            raise StationFault(fault)
        obj = self.objects[k]
        a = self._attempt = _Attempt(k, obj, f"{k}:{obj.id}")
        self.stage(a.key, obj)
        t0 = time.perf_counter()
        try:
            if self._recalibrate and isinstance(self.perception, CameraPerception):
                self.perception.calibrate()  # resumed after a camera moved: on the marker again
            self._recalibrate = False
            a.percept = self.perception.perceive()
        except (CalibrationError, CameraFault) as err:
            self._discard(a.key)
            self._recalibrate = self._recalibrate or isinstance(err, CameraMoved)
            raise StationFault(str(err)) from None
        except tuple(PERCEPTION_FAILURES) as err:
            self._discard(a.key)
            a.perception_seconds = time.perf_counter() - t0
            a.detail = str(err)
            return PERCEPTION_FAILURES[type(err)]
        seen = a.percept.target
        a.perceived_id, a.perception_seconds = seen.object_id, a.percept.seconds
        if a.percept.untracked:
            a.notes.append(untracked_detail(a.percept.untracked))
        if obj.id not in seen.same_shape:
            self._discard(a.key)
            a.detail = f"staged {obj.id!r}, perception saw {seen.object_id!r} (Chamfer {seen.chamfer * 1000:.1f} mm)"
            return "misidentified"
        a.state = build_container_state(a.percept.container_cloud, self.config, device=self.config.cma.device)
        a.scene_seconds = time.perf_counter() - t0
        return None

    def plan(self, k: int, seed: int, progress: Callable[[dict[str, Any]], None]) -> PlanOutcome:
        a = self._attempt
        assert a.state is not None, "perceive() first"

        generations = 0  # counted across every run of this plan (retries, the stability fallback)

        def report(generation: int, best: float, sigma: float) -> None:
            nonlocal generations
            generations += 1
            progress({"generation": generations, "best": best, "sigma": sigma})

        assert a.percept is not None
        a.reach = reach = PlacementCheck(self.station, a.obj.grasp.T_obj_tcp, a.percept.target.T_base_obj, a.obj.cloud)
        t0 = time.perf_counter()
        a.plan, objective = plan_one(
            a.obj,
            a.state,
            self.config,
            self.bodies,
            planner=self.planner,
            ablation=self.ablation,
            seed=seed,
            progress=report,
            accept=reach,
            coming=self.objects[k + 1 :],
        )
        a.scene_seconds += time.perf_counter() - t0 - a.plan.seconds
        a.body = objective.body
        failure = plan_failure(a.plan)
        if failure is not None:
            self._discard(a.key)
            a.detail = plan_detail(a.plan, reach.why)
        return PlanOutcome(failure is None, a.plan.summary(), failure)

    def execute(self, k: int, phase: str) -> str | None:
        """One execution phase of the planned placement (pick, descend, release, push); a failure
        category ends the placement (recovered: gripper open, arm home), or None."""
        a = self._attempt
        try:
            return self._phase(a, phase)
        except StationFault as fault:
            if a.key in self.placed:  # let go, then stuck (see _recover): the order keeps its record
                a.detail = f"released in the container, then: {fault}"
                fault.record = self.verify(k, "unreachable pose")
            raise
        except MotionStopped as stopped:  # an abort or a shutdown: a part let go keeps its record too
            if a.key in self.placed:
                stopped.record = self.verify(k, None)  # type: ignore[attr-defined]
            raise

    def _phase(self, a: _Attempt, phase: str) -> str | None:
        try:
            return getattr(self, f"_{phase}")(a)
        except UnreachablePoseError as err:
            self.world.watch = None
            a.detail = str(err)
            self._recover()
            self._discard(a.key)
            return "unreachable pose"

    def _pick(self, a: _Attempt) -> str | None:
        assert a.plan is not None and a.percept is not None
        ex = self.config.execution
        a.t_exec, a.sim0 = time.perf_counter(), self.world.time
        # a known arm configuration for every placement; each placement also ends there (_push),
        # so the next perceive step sees past the arm: with cameras on opposite sides of the
        # container, the arm where the push left it hid the staging area from one of them (a YCB
        # can unrecognised at Chamfer 7.5 mm; 2.2 mm with the arm home)
        self.arm.home(ex.joint_speed)
        a.before = {p: self.world.object_pose(p) for p in self.placed}
        assert a.reach is not None
        T_seen = a.percept.target.T_base_obj
        T_base_plan = self.world.T_base_ws @ a.plan.T_ws_obj
        grasp = a.reach.grasp(a.plan.T_ws_obj)
        staged_z = self.world.object_pose(a.key)[2, 3]
        picked = pick(self.station, T_seen @ grasp, a.obj.grasp.width)
        rose = self.world.object_pose(a.key)[2, 3] - staged_z
        # the real station's test too: the hand says whether it holds (jaws where the grasp put them)
        if rose < ex.hold_fraction * ex.lift_height or not picked.holding:
            self._recover()
            self._discard(a.key)
            a.detail = (
                f"object rose {rose * 1000:.0f} mm of the {ex.lift_height * 1000:.0f} mm lift "
                f"(gripper says holding={picked.holding})"
            )
            return "grasp failure"
        a.goal = T_base_plan @ grasp
        return None

    def _descend(self, a: _Attempt) -> str | None:
        assert a.goal is not None and a.reach is not None
        self.world.watch = watch = ContactWatch()
        carried = move_above(self.station, a.goal, a.reach.hang, a.obj.mass)
        self.world.watch = None
        if carried.stopped_by_guard or watch.max_force > APPROACH_CONTACT_FORCE:
            if watch.other is None:  # a guard trip without contact: the wrist read the part's own inertia
                ex = self.config.execution
                a.notes.append(
                    f"nothing was hit while carrying: the wrist read the held part's own inertia ({a.obj.mass:g} kg) "
                    f"as a force change over the {carry_threshold(self.station, a.obj.mass):.1f} N carry guard "
                    f"(execution.collision_force_threshold {ex.collision_force_threshold:g} N + mass x "
                    f"execution.carry_acceleration {ex.carry_acceleration:g} m/s^2)"
                )
            else:
                a.notes.append(
                    f"{watch.part} hit {watch.other} ({watch.max_force:.1f} N at {watch.point}) while carrying"
                )
            if carried.stopped_by_guard:
                self._recover()
                a.notes[-1] += "; the force guard stopped the arm"
                self.world.step(int(0.3 / self.world.dt))  # where it dropped, at rest
                outside = self.judge.left_container(a.key, a.obj)
                if outside is None:
                    self.placed.append(a.key)  # it is in the cell now; judge it with the rest
                else:
                    # back in the staging area, say: taken away, as an operator clears it, or the
                    # next object is dropped onto it there (physics blew up)
                    self.world.remove_object(a.key)
                    a.notes.append(f"{outside}: taken away")
                return "approach collision"
            a.late_failure = "approach collision"  # it went on; judged after the release
        self.world.watch = a.touch = ContactWatch()
        assert a.plan is not None
        a.descent = guarded_descent(self.station, a.goal, floor_gap(a.obj, a.plan.T_ws_obj))
        self.world.watch = None
        return None

    def _release(self, a: _Attempt) -> str | None:
        release(self.station, a.obj.grasp.width)
        self.placed.append(a.key)  # let go: it stays in the container, even if the retract fails
        retract(self.station)
        return None

    def _push(self, a: _Attempt) -> str | None:
        assert a.plan is not None and a.descent is not None and a.state is not None
        believed = a.plan.T_ws_obj.copy()
        believed[2, 3] += a.descent.above_plan
        located = False
        if self.config.push.enabled and self.ablation != "A2":
            if self.config.push.perceive_released:  # release drift must not become a shove
                believed, located = self._located(a, believed), True
            a.pushes = consolidation_push(self.station, self.bodies.get(a.obj, with_gripper=False), believed, a.state)
        believed = pushed(believed, a.pushes)
        self.arm.home(self.config.execution.joint_speed)  # out of the cameras' view: see _pick
        moved = not located or any(p.distance > 0 for p in a.pushes)
        if moved and isinstance(self.perception, CameraPerception):  # the oracle remembers nothing
            # as the real station: remembered where the cameras now see it (a pushed banana rolls)
            believed = self._located(a, believed)
        self.perception.remember(a.obj, self.world.T_base_ws @ believed)
        return None

    def _located(self, a: _Attempt, believed: np.ndarray) -> np.ndarray:
        """The released object's T_ws_obj as the cameras see it, from the belief; the belief when
        they cannot tell (as the real station: a camera that fails here faults the next perceive)."""
        try:
            return np.linalg.inv(self.world.T_base_ws) @ self.perception.locate(a.obj, self.world.T_base_ws @ believed)
        except (PerceptionError, CameraFault) as err:
            a.detail = relocate_detail(err)
            return believed

    def verify(self, k: int, failure: str | None) -> dict[str, Any]:
        """Judge placement k from the physics and record it; the record as a plain dict."""
        a = self._attempt
        plan = a.plan or PlanResult.unplanned(a.obj.id, self.planner)
        extra: dict[str, Any] = {}
        if failure is None and a.descent is not None:
            self.world.step(int(0.3 / self.world.dt))
            failure = a.late_failure
            if a.descent.above_plan > self.config.execution.insertion_abort_margin:
                failure = failure or "insertion abort"
                touch = a.touch or ContactWatch()
                a.notes.append(
                    f"descent stopped {a.descent.above_plan * 1000:.0f} mm above the plan: {touch.part} on "
                    f"{touch.other} at {touch.point}"
                )
            moved = self.judge.disturbed(a.before)
            if moved:
                failure = failure or "post-release disturbance"
                a.notes.append(f"disturbed {', '.join(moved)}")
            turned = self.judge.fell_over(a.key, plan.T_ws_obj)
            if turned:
                extra["fell_over"] = True
                a.notes.append(turned)
            left = self.judge.left_container(a.key, a.obj)  # e.g. the retract carried it up
            if left:
                failure = failure or "post-release disturbance"
                a.notes.append(left)
            if not a.descent.contact:
                failure = failure or "insertion abort"
                a.notes.append(NO_CONTACT)
            ws_z = self.world.T_base_ws[2, 3]
            extra.update(
                contact_height=a.descent.contact_z - ws_z if a.descent.contact else None,
                planned_tcp_height=a.descent.planned_z - ws_z,
            )
        elif failure == "approach collision":
            self.world.step(int(0.3 / self.world.dt))
        T_final = self.world.object_pose_ws(a.key) if a.key in self.world.objects else plan.T_ws_obj
        extra["released"] = a.key in self.placed
        fault = self.world.blown_up()
        if fault:
            failure, a.notes = "physics fault", [fault]
        placement = make_placement(
            a.obj,
            plan,
            self.planner,
            T_final,
            failure,
            a.scene_seconds,
            a.pushes,
            detail="; ".join([a.detail, *a.notes] if a.detail else a.notes),
            execution_seconds=time.perf_counter() - a.t_exec if a.t_exec else 0.0,
            sim_seconds=self.world.time - a.sim0 if a.t_exec else 0.0,
            perceived_id=a.perceived_id,
            perception_seconds=a.perception_seconds,
            **extra,
        )
        self.placements.append(placement)
        return asdict(placement)

    def stop(self) -> None:
        """Abort: stop the arm where it is."""
        self.arm.stop()

    def scene(self) -> SceneView:
        view = SceneView(
            container=self.config.container.inner,
            cell=self.config.heightmap.cell,
            placed=[
                (self.world.objects[key].obj.id, self.world.object_pose_ws(key))
                for key in self.placed
                if key in self.world.objects
            ],
        )
        a: _Attempt | None = getattr(self, "_attempt", None)
        if a is None:
            return view
        view.target = a.obj.id
        if a.state is not None:
            view.heightmap = a.state.heightmap
        view.show_plan(a.plan, a.body)
        return view

    def result(self) -> EpisodeResult:
        """The episode so far: placements, summary (as `densepack pack --json`) and final poses."""
        final = {key: self.world.object_pose_ws(key) for key in self.placed}
        placements = self.placements
        # as the paper counts, and as the kinematic episode does: an object whose own placement
        # failed (it fell in after an approach collision, or an insertion was aborted) is not
        # packed, wherever it came to rest
        succeeded = {f"{k}:{p.object_id}" for k, p in enumerate(placements) if p.placed}
        placed = [(self.world.objects[key].obj, T) for key, T in final.items() if key in succeeded]
        summary = summarise(self.objects, placed, placements, self.config)
        execution = [p.execution_seconds for p in placements]
        sim = [p.sim_seconds for p in placements]
        perceive = [p.perception_seconds for p in placements if p.perception_seconds > 0]
        summary.update(
            mode="sim",
            perception=self.config.perception.source,
            station_fault=self.station_fault,
            perception_seconds_median=float(np.median(perceive)) if perceive else 0.0,
            end_to_end_success=bool(
                self.station_fault is None
                and len(placements) == len(self.objects)
                and all(p.failure is None for p in placements)
                and summary["objects_packed"] == len(self.objects)
            ),
            # the in/out rule's misses among the placed, with where they ended: a part can leave
            # after its own placement was judged (a later one nudged it, the stack pressed it down)
            ended_outside=[
                {"k": int(key.split(":", 1)[0]), "object_id": self.world.objects[key].obj.id, "where": d}
                for key in self.placed
                if (d := self.judge.left_container(key, self.world.objects[key].obj))
            ],
            execution_seconds=execution,
            execution_seconds_median=float(np.median(execution)) if execution else 0.0,
            sim_seconds_total=float(sum(sim)),
            real_time_factor=float(sum(sim) / max(sum(execution), 1e-9)),
        )
        # stricter than the paper: every object also came to rest as planned
        summary["end_to_end_upright"] = summary["end_to_end_success"] and summary["fell_over"] == 0
        return EpisodeResult(placements, summary, {key.split(":", 1)[1]: T for key, T in final.items()})

    def summary(self) -> dict[str, Any]:
        return self.result().summary
