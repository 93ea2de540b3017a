"""Geometric model of the post-release consolidation push (paper Sec. Post-Release Consolidation Push).

After release the object is pushed along -x, then -y, toward the workspace origin. Each axis is
skipped when the object already touches the origin wall, when the gripper's start pose behind
the object would lie outside the container, or when the corridor behind it is occupied per the
heightmap; otherwise it slides until it touches a wall or a placed object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from core.config import DensepackConfig
from core.geometry import transform_points
from core.heightmap import ground_z
from core.objective import stability_on, support_shortfall
from core.scene import ContainerState, PlanningBody


@dataclass(frozen=True)
class PushOutcome:
    axis: str  # "x" or "y"
    done: bool
    reason: str  # "pushed", "at origin wall", "gripper start outside container", "corridor occupied"
    distance: float  # metres moved


def pushed(T_ws_obj: np.ndarray, pushes: list[PushOutcome]) -> np.ndarray:
    """Where the pushes moved an object that lay at T_ws_obj: each toward its origin wall."""
    T = np.array(T_ws_obj, dtype=np.float64)
    for push in pushes:
        T["xy".index(push.axis), 3] -= push.distance
    return T


def pusher_depth(config: DensepackConfig) -> float:
    """How far behind the object the pushing finger reaches (m): the skill stands the closed
    fingers `push_standoff` behind it, `finger_width` deep along the push."""
    return config.execution.push_standoff + config.gripper.finger_width


def corridor_region(points: np.ndarray, state: ContainerState, axis: int, config: DensepackConfig) -> np.ndarray:
    """Heightmap cells (metres) of the corridor behind the object: the +axis side, where the
    finger comes down, `pusher_depth` deep and as wide as the object."""
    cell = config.heightmap.cell
    lo, hi = points.min(axis=0), points.max(axis=0)
    other = 1 - axis
    a0, a1 = hi[axis], hi[axis] + pusher_depth(config)
    b0, b1 = lo[other], hi[other]
    idx = [slice(None), slice(None)]
    idx[axis] = slice(max(int(np.floor(a0 / cell)), 0), max(int(np.ceil(a1 / cell)), 0))
    idx[other] = slice(max(int(np.floor(b0 / cell)), 0), max(int(np.ceil(b1 / cell)), 0))
    return np.asarray(state.heightmap[tuple(idx)])


def skip_reason(points: np.ndarray, state: ContainerState, axis: int, config: DensepackConfig) -> str | None:
    """Why the push along -axis must not run for an object with surface `points` (N, 3) in ws,
    or None when it may: the paper's three skip rules, shared by the model and the real skill."""
    if points[:, axis].min() <= config.push.wall_touch:
        return "at origin wall"
    if points[:, axis].max() + pusher_depth(config) > config.container.inner[axis]:
        return "gripper start outside container"
    region = corridor_region(points, state, axis, config)
    if region.size and region.max() > points[:, 2].min() + config.push.corridor_height:
        return "corridor occupied"
    return None


def slide_distance(
    body: PlanningBody, T: np.ndarray, state: ContainerState, axis: int, config: DensepackConfig
) -> float:
    """How far the object at pose T can slide along -axis before touching a wall or C_k."""
    p = config.push
    tol = config.objective.feasible_tolerance
    # the whole cloud, not its hull subset: that ended a banana 1.2 mm through the origin wall
    to_wall = float(transform_points(T, body.obj_tree.points)[:, axis].min())
    steps = np.arange(0.0, min(p.max_distance, max(to_wall, 0.0)) + p.step, p.step)
    if len(state.centers) == 0:
        return max(min(to_wall, p.max_distance), 0.0)
    dev = state.field.data.device
    leaves = torch.as_tensor(transform_points(T, body.obj_centers), dtype=torch.float32, device=dev)
    shift = torch.zeros(len(steps), 1, 3, device=dev)
    shift[:, 0, axis] = -torch.as_tensor(steps, dtype=torch.float32, device=dev)
    radii = torch.as_tensor(body.obj_radii, dtype=torch.float32, device=dev)
    pen = torch.relu(radii - state.field.query(leaves + shift))
    blocked = (pen.amax(dim=1) > tol).cpu().numpy()
    if blocked[0]:
        return 0.0
    if stability_on(config):
        # an object resting on another one is pushed no further than it stays supported there:
        # a push past the support's edge slides it off (measured: an L pushed off a duck's back)
        support = transform_points(T, body.support_points(config))
        support_t = torch.as_tensor(support, dtype=torch.float32, device=dev)[None] + shift
        centroid = torch.as_tensor(transform_points(T, body.obj_centers).mean(axis=0), dtype=torch.float32, device=dev)
        h = torch.as_tensor(state.heightmap, dtype=torch.float32, device=dev)
        short = support_shortfall(support_t.transpose(1, 2), centroid[None] + shift[:, 0], h, config).cpu().numpy()
        if short[0] <= tol:
            blocked |= short > tol
    first = int(np.argmax(blocked)) if blocked.any() else len(steps)
    return float(min(steps[first - 1], max(to_wall, 0.0)))


def consolidate(
    body: PlanningBody, T: np.ndarray, state: ContainerState, config: DensepackConfig
) -> tuple[np.ndarray, list[PushOutcome]]:
    """Apply the -x then -y push to pose T (4, 4) against C_k; returns the new pose and outcomes."""
    T = T.copy()
    outcomes = []
    for axis, name in ((0, "x"), (1, "y")):
        reason = skip_reason(transform_points(T, body.obj_hull), state, axis, config)
        if reason is not None:
            outcomes.append(PushOutcome(name, False, reason, 0.0))
            continue
        d = slide_distance(body, T, state, axis, config)
        T[axis, 3] -= d
        T = _settle(body, T, state, config)
        outcomes.append(PushOutcome(name, d > 0, "pushed", d))
    return T, outcomes


def _settle(body: PlanningBody, T: np.ndarray, state: ContainerState, config: DensepackConfig) -> np.ndarray:
    """Let a pushed object drop if it slid off a support (never lift it)."""
    rotated = torch.as_tensor(np.r_[body.obj_hull, body.obj_centers] @ T[:3, :3].T, dtype=torch.float32)
    z = ground_z(
        torch.as_tensor(state.heightmap, dtype=torch.float32),
        rotated.T[None],
        torch.as_tensor(T[None, :2, 3], dtype=torch.float32),
        config.heightmap.cell,
        "per_cell",
    )
    T = T.copy()
    T[2, 3] = min(T[2, 3], float(z[0]))
    return T
