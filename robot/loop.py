"""The placement loop: what a station (simulated or real) offers the state machine in server/.

One object k of an order at a time: perceive, plan, the execution phases, verify. A phase that
fails returns its failure category (the placement ends, recorded); a station that cannot go on
raises StationFault (a blind camera, a failed calibration, a physics blow-up, a robot reflex).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from core.planner import PlanResult
    from core.scene import PlanningBody

#: execution phases, in order
PHASES = ("pick", "descend", "release", "push")


class StationFault(Exception):
    """The station cannot go on until someone looks (the operator resumes, or the order aborts).

    `record`: the placement record of an object that was already let go in the container when
    the fault came (a reflex during the push): it is kept, and a resume goes on with the next
    object instead of asking for this one again."""

    def __init__(self, message: str, record: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.record = record


@dataclass
class PlanOutcome:
    feasible: bool
    summary: dict[str, Any]  # what the console shows: pose, score, per-term breakdown
    #: the failure category of a plan that cannot be carried out (None: optimizer-infeasible
    #: when not feasible); "unreachable pose": feasible poses exist, the arm reaches none offered
    failure: str | None = None


@dataclass
class SceneView:
    """What the 3D view shows of the station now, in the workspace frame (metres): C_k as a
    heightmap, the placed objects, and the object being planned as its composite sphere tree at
    the chosen pose with the best candidate of each CMA-ES restart."""

    container: tuple[float, float, float]
    cell: float
    heightmap: np.ndarray | None = None  # (nx, ny) heights of C_k
    placed: list[tuple[str, np.ndarray]] = field(default_factory=list)  # (catalog id, T_ws_obj)
    target: str | None = None  # catalog id of the object being placed
    object_spheres: np.ndarray | None = None  # (N, 4) centre + radius in the object frame
    gripper_spheres: np.ndarray | None = None  # (M, 4) likewise, the gripper at its grasp
    plan: np.ndarray | None = None  # (4, 4) T_ws_obj of the chosen pose
    candidates: list[np.ndarray] = field(default_factory=list)  # (4, 4) each

    def show_plan(self, plan: PlanResult | None, body: PlanningBody | None) -> None:
        """Show a feasible plan with the composite body it was made with; nothing for a missing
        or infeasible one."""
        if plan is None or body is None or not plan.feasible:
            return
        self.plan, self.candidates = plan.T_ws_obj, list(plan.candidates)
        self.object_spheres = np.column_stack([body.obj_centers, body.obj_radii])
        self.gripper_spheres = np.column_stack([body.grip_centers, body.grip_radii])


def plan_failure(plan: PlanResult) -> str | None:
    """A plan's failure category: optimizer-infeasible, unreachable pose (feasible poses, none of
    those offered within the arm's reach), or None."""
    if not plan.feasible:
        return "optimizer-infeasible"
    return None if plan.reachable else "unreachable pose"


def plan_detail(plan: PlanResult, why: Callable[[np.ndarray], str]) -> str:
    """What a failed plan's record says; why(T_ws_obj): what of the search's choice the arm cannot make."""
    if not plan.feasible:
        return "no feasible pose found"
    return (
        f"the arm reaches none of the {plan.rejected} feasible poses offered (the search's choice and its "
        f"next best distinct ones); the choice: {why(plan.T_ws_obj)}"
    )


def relocate_detail(err: Exception) -> str:
    """What a record says when the released object could not be re-located: it is already down,
    so its expected pose stands (both stations keep it)."""
    return f"could not re-locate the released object ({err}); its expected pose is kept"


def untracked_detail(object_ids: tuple[str, ...]) -> str:
    """What a record says when the cameras did not find placed objects again before its plan."""
    return (
        f"the cameras did not find placed {', '.join(object_ids)} again: "
        "C_k holds what they see of it, not its sides they do not see"
    )


class PlacementLoop(Protocol):
    def perceive(self, k: int) -> str | None:
        """Perceive for object k; a recorded failure's category (nothing placed), or None."""
        ...

    def plan(self, k: int, seed: int, progress: Callable[[dict[str, Any]], None]) -> PlanOutcome: ...

    def execute(self, k: int, phase: str) -> str | None:
        """Run one execution phase; a failure category ends the placement early, or None."""
        ...

    def verify(self, k: int, failure: str | None) -> dict[str, Any]:
        """Judge and record placement k (its failure so far, if any); the placement record."""
        ...

    def stop(self) -> None:
        """Stop the robot at once (abort)."""
        ...

    def scene(self) -> SceneView:
        """The station as the 3D view draws it (called from the loop's own thread)."""
        ...
