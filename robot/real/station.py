"""The real station's placement loop: the Panda and its hand, the wrist F/T sensor and the RealSense
cameras, driven through the same skills and the same state machine as the simulator.

An operator (or a feeder) puts each object of the order in the staging area. Perception finds it
and the container; the planner plans against C_k; the skills pick, carry, descend under the
force guard, release and push; verify re-perceives the released object for its achieved pose.
What needs a person becomes a StationFault (the console holds the order in `faulted`, names the
problem and how to recover, and resume re-perceives): a device that does not connect or answer,
a robot reflex or lost connection, a camera that cannot calibrate, an empty staging area or one
holding more than one object. What only spoils one placement is recorded as its failure
category, as in simulation; an object perception failed on (unrecognised, or not the order's) is
recorded and the order then holds too, as it still stands in the staging area.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from typing import Any

import numpy as np

from core.catalog import Catalog, load_catalog
from core.choices import Ablation, Planner
from core.config import DensepackConfig
from core.episode import BodyCache, Placement, check_choices, make_placement, plan_one, summarise
from core.geometry import transform_points
from core.metrics import outside_extent
from core.perception.errors import (
    CalibrationError,
    CameraMoved,
    NoObjectFound,
    ObjectOutOfView,
    PerceptionError,
    StagingCrowded,
    UnrecognisedObject,
)
from core.planner import PlanResult
from core.push import PushOutcome, pushed
from core.scene import ContainerState, build_container_state
from robot.base import (
    Arm,
    Camera,
    CameraFault,
    Device,
    DeviceError,
    ForceTorqueSensor,
    Gripper,
    MotionStopped,
    UnreachablePoseError,
)
from robot.loop import (
    PlanOutcome,
    SceneView,
    StationFault,
    plan_detail,
    plan_failure,
    relocate_detail,
    untracked_detail,
)
from robot.perception import CameraPerception, Percept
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

#: what the operator reads after a device problem
RECOVERY = "check it (densepack check-hardware), clear the cell if needed, then resume (re-perceives) or abort"


def cell_frame(config: DensepackConfig) -> np.ndarray:
    """T_base_ws: the container's inner floor corner in the robot's base (config.layout)."""
    T = np.eye(4)
    T[:3, 3] = config.layout.ws_origin
    return T


class RealStation:
    """Implements the runner's OrderLoop on real devices (or any devices of the robot.base protocols)."""

    def __init__(
        self,
        catalog: Catalog,
        config: DensepackConfig,
        arm: Arm,
        gripper: Gripper,
        ft: ForceTorqueSensor,
        cameras: Sequence[Camera],
        *,
        seed: int = 0,
    ) -> None:
        self.catalog, self.config = catalog, config
        self.arm, self.gripper, self.ft, self.cameras = arm, gripper, ft, list(cameras)
        self.T_base_ws = cell_frame(config)
        self.station = Station(arm, gripper, ft, self.T_base_ws, config)
        self.perception = CameraPerception(self.cameras, catalog, config, self.T_base_ws, seed=seed)
        self.bodies = BodyCache(config)
        self.objects: list[Any] = []
        self.planner: Planner = "cma"
        self.ablation: Ablation = "A0"
        self.placements: list[Placement] = []
        self.final: list[tuple[str, np.ndarray]] = []  # (catalog id, T_ws_obj as perceived after release)
        self._calibrated = False
        self._needs_recovery = False
        self._reset()

    @classmethod
    def for_order(
        cls, catalog_path: str, config: DensepackConfig, seed: int, items: list[str], finished: list[dict[str, Any]]
    ) -> RealStation:
        """The station for an order, on the devices config.hardware names (connected on first use,
        so a device that does not answer faults the order rather than failing it)."""
        from robot.real.netft import NetFTSensor, WristRotation
        from robot.real.panda import FrankyArm, FrankyGripper
        from robot.real.realsense import RealSenseCamera

        hw = config.hardware
        catalog = load_catalog(catalog_path, config)
        arm = FrankyArm(hw.panda, config.gripper, hw.ft.stack_height)
        station = cls(
            catalog,
            config,
            arm,
            FrankyGripper(hw.panda, config.gripper),
            NetFTSensor(hw.ft, rotation=WristRotation(arm, arm.T_flange_tcp, hw.ft.mount_rpy)),
            [RealSenseCamera(c) for c in hw.cameras],
            seed=seed,
        )
        station.begin(items)
        station.restore(finished)
        return station

    # --- devices ----------------------------------------------------------------------------------
    @property
    def devices(self) -> list[Any]:
        return [self.arm, self.gripper, self.ft, *self.cameras]

    def _ready(self) -> None:
        """Connect whatever is not connected, clear a reflex, calibrate once; StationFault if not."""
        if not self.cameras:
            raise StationFault(f"no cameras configured (hardware.cameras): {RECOVERY}")
        for device in self.devices:
            if isinstance(device, Device) and not device.is_connected:
                try:
                    device.connect()
                except DeviceError as err:
                    raise StationFault(f"{err}; {RECOVERY}") from None
        try:
            # the box streams to the last client that asked (check-hardware, a power cycle)
            ensure_streaming = getattr(self.ft, "ensure_streaming", None)
            if ensure_streaming is not None:
                ensure_streaming()
            if self._needs_recovery:
                recover = getattr(self.arm, "recover", None)
                if recover is not None:
                    recover()
                # as after a failed placement: straight up out of the container, then home; a
                # joint move from where the fault stopped the arm swung it through the packed parts
                self._back_off()
                self._needs_recovery = False
            if not self._calibrated:
                self.perception.calibrate()
                self._calibrated = True
        except (DeviceError, CalibrationError) as err:
            raise StationFault(f"{err}; {RECOVERY}") from None

    def _guarded(self, k: int, step: Callable[[], str | None]) -> str | None:
        """Run an execution step: an unreachable pose is this placement's failure; a reflex or a
        lost connection is a station fault (the robot must be looked at before it moves again)."""
        try:
            return step()
        except UnreachablePoseError as err:
            self._detail = f"released in the container, then: {err}" if self._released else str(err)
        except MotionStopped as err:
            # the operator's abort (or a shutdown): the state machine ends the order; a part let
            # go (the hand opened, the retract cut short) lies in the container and keeps its record
            if self._released:
                err.record = self.verify(k, None)  # type: ignore[attr-defined]
            raise
        except DeviceError as err:
            raise self._fault(k, err) from None
        try:
            self._back_off()
        except DeviceError as err:
            raise self._fault(k, err) from None
        return "unreachable pose"

    def _fault(self, k: int, err: DeviceError) -> StationFault:
        """The fault for a device error. Once the object is let go it lies in the container
        whatever comes after: the fault then carries its record, so the order keeps it and a
        resume goes on with the next object instead of asking for this one again."""
        self._needs_recovery = True
        message = f"{err}; {RECOVERY}"
        if not self._released:
            return StationFault(message)
        self._detail = f"released in the container, then: {err}"
        return StationFault(message, record=self.verify(k, None))

    def _back_off(self) -> None:
        """After a failed placement (and on resume after a fault): let go, go up and home. A
        DeviceError on the way goes up (the caller makes it a fault): the arm is not recovered
        and moved again unseen. A straight line up that the arm cannot take matters only inside
        the container, as in the simulator: from elsewhere a joint move home sweeps through nothing."""
        self.gripper.open(self.config.gripper.max_opening)
        try:
            retract(self.station)
        except UnreachablePoseError:
            if hand_in_container(self.station):
                raise
        self.arm.home(self.config.execution.joint_speed)

    # --- the placement loop -----------------------------------------------------------------------
    def begin(self, order: list[str], *, planner: Planner = "cma", ablation: Ablation = "A0") -> int:
        check_choices(planner, ablation)
        self.objects = self.catalog.resolve(order)
        self.planner, self.ablation = planner, ablation
        return len(self.objects)

    def restore(self, finished: list[dict[str, Any]]) -> None:
        """Resume an interrupted order: earlier placements are kept as records; the container is
        simply perceived as it now is."""
        for record in finished:
            placement = Placement.from_record(record)
            self.placements.append(placement)
            if placement.placed or placement.released:
                self.final.append((placement.object_id, np.asarray(placement.T_ws_obj)))
                self.perception.remember(self.catalog[placement.object_id], self.T_base_ws @ self.final[-1][1])

    def _reset(self) -> None:
        self._percept: Percept | None = None
        self._state: ContainerState | None = None
        self._plan: PlanResult | None = None
        self._body: Any = None
        self._grasp: np.ndarray | None = None
        self._goal: np.ndarray | None = None
        self._reach: PlacementCheck | None = None  # the plan's reach check; the pick takes its grasp
        self._descent: DescentResult | None = None
        self._pushes: list[PushOutcome] = []
        self._released = False  # the object is down in the container
        self._seen = True  # the cameras found it where `_located` last looked (else the belief stands)
        self._detail = ""
        self._t0 = 0.0
        self._perceive_s = 0.0

    def perceive(self, k: int) -> str | None:
        self._ready()
        # the hand is empty and still between placements: zero the wrist sensor's own offset
        zero = getattr(self.ft, "zero_hanging", None)
        if zero is not None:
            try:
                zero(self.config.hardware.ft.hand_mass)
            except DeviceError as err:
                raise StationFault(f"{err}; {RECOVERY}") from None
        self._reset()
        obj = self.objects[k]
        t0 = time.perf_counter()
        try:
            self._percept = self.perception.perceive()
        except CameraFault as err:
            raise StationFault(f"{err}; {RECOVERY}") from None
        except CameraMoved as err:
            self._calibrated = False  # resume calibrates every camera on the marker again
            raise StationFault(f"{err} (on resume, the marker must be in view); {RECOVERY}") from None
        except NoObjectFound:
            raise StationFault(f"nothing in the staging area: put {obj.id!r} there, then resume") from None
        except StagingCrowded as err:
            raise StationFault(f"{err} ({obj.id!r}), then resume") from None
        except ObjectOutOfView as err:  # identified on what is seen, it could pass as another shape
            raise StationFault(f"{err}; then resume") from None
        except UnrecognisedObject as err:
            self._detail, self._perceive_s = str(err), time.perf_counter() - t0
            raise self._left_in_staging(k, "unrecognised object", str(err), "the object") from None
        self._perceive_s = time.perf_counter() - t0
        if self._percept.untracked:
            self._add_detail(untracked_detail(self._percept.untracked))
        seen = self._percept.target
        if obj.id not in seen.same_shape:
            wrong = f"the order wants {obj.id!r}, the staging area holds {seen.object_id!r}"
            self._add_detail(wrong)  # the record keeps the untracked note too; the operator is told this
            if any(o.id in seen.same_shape for o in self.objects[k + 1 :]):
                # a part of this order put down out of turn: swapped, nothing is lost (recorded and
                # gone on past, object k was failed while it lay on the bench)
                raise StationFault(
                    f"misidentified: {wrong}, which comes later in this order; put {obj.id!r} there instead, "
                    "then resume"
                )
            raise self._left_in_staging(k, "misidentified", f"misidentified: {wrong}", repr(seen.object_id))
        self._state = build_container_state(self._percept.container_cloud, self.config, device=self.config.cma.device)
        return None

    def _left_in_staging(self, k: int, failure: str, why: str, what: str) -> StationFault:
        """Placement k failed on what perception saw, and `what` it saw still stands in the staging
        area: the failure is recorded and the order holds until the operator takes it away. Going
        on, the next perceive saw it again, alone or beside the next object, and failed that one too."""
        record = self.verify(k, failure)
        last = k + 1 == len(self.objects)
        then = "then resume (the order ends)" if last else f"put {self.objects[k + 1].id!r} there, then resume"
        return StationFault(f"{why}; take {what} out of the staging area, {then}", record=record)

    def plan(self, k: int, seed: int, progress: Callable[[dict[str, Any]], None]) -> PlanOutcome:
        assert self._state is not None and self._percept is not None, "perceive() first"
        generations = 0
        obj = self.objects[k]
        self._reach = reach = PlacementCheck(
            self.station, obj.grasp.T_obj_tcp, self._percept.target.T_base_obj, obj.cloud
        )

        def report(generation: int, best: float, sigma: float) -> None:
            nonlocal generations
            generations += 1
            progress({"generation": generations, "best": best, "sigma": sigma})

        self._plan, objective = plan_one(
            self.objects[k],
            self._state,
            self.config,
            self.bodies,
            planner=self.planner,
            ablation=self.ablation,
            seed=seed,
            progress=report,
            accept=reach,
            coming=self.objects[k + 1 :],
        )
        self._body = objective.body
        failure = plan_failure(self._plan)
        if failure is not None:
            self._add_detail(plan_detail(self._plan, reach.why))
        return PlanOutcome(failure is None, self._plan.summary(), failure)

    def execute(self, k: int, phase: str) -> str | None:
        step = {"pick": self._pick, "descend": self._descend, "release": self._release, "push": self._push}[phase]
        return self._guarded(k, lambda: step(k))

    def _pick(self, k: int) -> str | None:
        assert self._plan is not None and self._percept is not None
        obj, ex = self.objects[k], self.config.execution
        self._t0 = time.perf_counter()
        self.arm.home(ex.joint_speed)
        T_seen = self._percept.target.T_base_obj
        T_base_plan = self.T_base_ws @ self._plan.T_ws_obj
        assert self._reach is not None
        grasp = self._reach.grasp(self._plan.T_ws_obj)
        picked = pick(self.station, T_seen @ grasp, obj.grasp.width)
        if not picked.holding:
            self._add_detail("the hand closed on nothing")
            self._back_off()
            return "grasp failure"
        self._grasp = grasp
        self._goal = T_base_plan @ grasp
        return None

    def _descend(self, k: int) -> str | None:
        assert self._goal is not None and self._reach is not None
        mass = self.objects[k].mass
        carried = move_above(self.station, self._goal, self._reach.hang, mass)
        if carried.stopped_by_guard:
            self._add_detail(
                f"the wrist force guard stopped the carry (over {carry_threshold(self.station, mass):.1f} N)"
            )
            self._back_off()
            return "approach collision"
        assert self._plan is not None
        self._descent = guarded_descent(self.station, self._goal, floor_gap(self.objects[k], self._plan.T_ws_obj))
        return None

    def _release(self, k: int) -> str | None:
        release(self.station, self.objects[k].grasp.width)
        self._released = True
        retract(self.station)
        return None

    def _believed(self) -> np.ndarray:
        """Where the object should be now (T_ws_obj): the plan, at the height where the descent
        made contact, moved by the pushes so far."""
        assert self._plan is not None
        T = self._plan.T_ws_obj.copy()
        if self._descent is not None:
            T[2, 3] += self._descent.above_plan
        return pushed(T, self._pushes)

    def _push(self, k: int) -> str | None:
        assert self._state is not None
        if self.config.push.enabled and self.ablation != "A2":
            body = self.bodies.get(self.objects[k], with_gripper=False)
            self._pushes = consolidation_push(self.station, body, self._located(k), self._state)
        self.arm.home(self.config.execution.joint_speed)  # out of the cameras' view (robot/episode.py _pick)
        return None

    def _located(self, k: int) -> np.ndarray:
        """The object's T_ws_obj as the cameras now see it (the belief if they cannot tell)."""
        believed = self._believed()
        try:
            T_base = self.perception.locate(self.objects[k], self.T_base_ws @ believed)
        except (PerceptionError, CameraFault) as err:
            # the object is already down: its record is kept on the belief, and a camera still
            # dead faults the station at the next perceive step
            self._add_detail(relocate_detail(err))  # once: the push and the verdict both look
            self._seen = False
            return believed
        self._seen = True
        return np.linalg.inv(self.T_base_ws) @ T_base

    def _add_detail(self, text: str) -> None:
        """Add `text` to the placement record's detail, after what it says already (once)."""
        if text not in self._detail:
            self._detail = f"{self._detail}; {text}" if self._detail else text

    def verify(self, k: int, failure: str | None) -> dict[str, Any]:
        obj = self.objects[k]
        plan = self._plan or PlanResult.unplanned(obj.id, self.planner)
        extra: dict[str, Any] = {}
        T_final = plan.T_ws_obj
        if self._descent is not None and (failure is None or self._released):
            # an object let go is in the container, even when a later step failed
            if failure is None and self._descent.above_plan > self.config.execution.insertion_abort_margin:
                failure = "insertion abort"
                self._add_detail(f"descent stopped {self._descent.above_plan * 1000:.0f} mm above the plan")
            elif failure is None and not self._descent.contact:
                failure = "insertion abort"
                self._add_detail(NO_CONTACT)
            T_final = self._located(k)
            spans = outside_extent(transform_points(T_final, obj.cloud), self.config.container)
            if spans is not None:  # as the summary counts it: out (the cameras see it outside, or too high)
                failure = failure or "post-release disturbance"
                self._add_detail(
                    f"{obj.id} ended outside the container ({spans} mm, {'as seen' if self._seen else 'as expected'})"
                )
            self.final.append((obj.id, T_final))
            self.perception.remember(obj, self.T_base_ws @ T_final)
            ws_z = self.T_base_ws[2, 3]
            extra = {
                "contact_height": self._descent.contact_z - ws_z if self._descent.contact else None,
                "planned_tcp_height": self._descent.planned_z - ws_z,
                "released": True,
            }
        placement = make_placement(
            obj,
            plan,
            self.planner,
            T_final,
            failure,
            self._perceive_s,
            self._pushes,
            detail=self._detail,
            execution_seconds=time.perf_counter() - self._t0 if self._t0 else 0.0,
            perceived_id=self._percept.target.object_id if self._percept else None,
            perception_seconds=self._perceive_s,
            **extra,
        )
        self.placements.append(placement)
        return asdict(placement)

    def stop(self) -> None:
        """Abort, from any thread: the arm stops within one guard period and moves no more."""
        self.arm.stop()

    def scene(self) -> SceneView:
        view = SceneView(
            container=self.config.container.inner, cell=self.config.heightmap.cell, placed=list(self.final)
        )
        if self._state is not None:
            view.heightmap = self._state.heightmap
        if self._plan is not None:  # the plan drawn is of the object it names (after verify too)
            view.target = self._plan.object_id
        elif self.objects:
            view.target = self.objects[min(len(self.placements), len(self.objects) - 1)].id
        view.show_plan(self._plan, self._body)
        return view

    def summary(self) -> dict[str, Any]:
        placed = [(self.catalog[i], T) for i, T in self.final]
        s = summarise(self.objects, placed, self.placements, self.config)
        s.update(
            mode="real",
            end_to_end_success=bool(
                len(self.placements) == len(self.objects)
                and all(p.failure is None for p in self.placements)
                and s["objects_packed"] == len(self.objects)
            ),
        )
        return s

    def close(self) -> None:
        for device in self.devices:
            if isinstance(device, Device) and device.is_connected:
                device.disconnect()
