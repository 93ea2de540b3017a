"""The eight-term placement objective (paper Eq. objective), batched over candidates.

Normalisation, so that the paper's weights mean what the paper says:
- quality terms are dimensionless and lie in about [0, 1]: the union's AABB volume over the
  container volume; centroid distance and packing gap over the container diagonal; heights
  over the container height; the frontier is (x + y) / (W + D) of the object centroid, so a
  millimetre toward the origin is worth the same along either wall;
- feasibility terms are summed depths in units of `feasibility_unit` (1 mm by default): one
  millimetre of penetration or overflow scores 50 after weighting, more than the largest
  possible sum of all weighted quality terms (31), so any violation dominates;
- orientation: the hard cone adds 1 + (tilt - alpha) / alpha past alpha = 45 deg, the soft term
  is tilt / alpha.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from core.config import DensepackConfig
from core.geometry import axis_angle_to_matrix
from core.heightmap import cell_heights_xy, ground_z
from core.scene import FOOTPRINT_HULL_POINTS, ContainerState, PlanningBody

#: directions in the xy plane along which the stability rule checks the support region
STABILITY_DIRECTIONS = 8

TERMS = (
    "volume",
    "centroid",
    "packing_gap",
    "height_max",
    "height_centroid",
    "frontier",
    "collision",
    "bounds",
    "orientation_cone",
    "orientation_tilt",
    "stability",
)


@dataclass
class Evaluation:
    """Per-candidate results: every tensor is (B,)."""

    total: torch.Tensor
    terms: dict[str, torch.Tensor]
    z: torch.Tensor
    max_penetration: torch.Tensor  # metres, deepest single leaf
    max_overflow: torch.Tensor  # metres, largest single bounds overflow
    tilt: torch.Tensor  # radians, gripper approach axis from world -z
    unsupported: torch.Tensor | None = None  # metres the centroid lies outside its support region

    def feasible(self, tolerance: float, cone: float | None) -> torch.Tensor:
        ok = (self.max_penetration <= tolerance) & (self.max_overflow <= tolerance)
        if self.unsupported is not None:
            ok = ok & (self.unsupported <= tolerance)
        return ok & (self.tilt <= cone + 1e-6) if cone is not None else ok


def _t(a: np.ndarray, device: str) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a), dtype=torch.float32, device=device)


def stability_on(config: DensepackConfig) -> bool:
    """Whether the stability rule takes part (as a term or a hard rule)."""
    o = config.objective
    return o.weights.stability > 0 or o.stability_required


def stability_directions(device: str | torch.device = "cpu") -> torch.Tensor:
    """(K, 2) unit xy directions along which the stability rule checks the support region."""
    angles = torch.arange(STABILITY_DIRECTIONS, device=device) * (2 * math.pi / STABILITY_DIRECTIONS)
    return torch.stack([torch.cos(angles), torch.sin(angles)], dim=1)


def support_shortfall(
    points: torch.Tensor,
    centroid: torch.Tensor,
    heightmap: torch.Tensor,
    config: DensepackConfig,
    directions: torch.Tensor | None = None,
) -> torch.Tensor:
    """(B,) metres the centroids (B, 3) fall short of lying `stability_margin` inside those of the
    support `points` (B, 3, V coordinate planes) that rest on `heightmap`, summed over the
    directions (K, 2) (see Objective._unsupported). It reads the polygon around the touching
    points' hull, not the hull: measured to the hull's sides the planner packed no better
    (docs/benchmarks.md, "The stability rule against physics")."""
    o = config.objective
    if directions is None:
        directions = stability_directions(points.device)
    under = cell_heights_xy(heightmap, points[:, 0], points[:, 1], config.heightmap.cell)
    gap = points[:, 2] - under
    touching = gap < gap.amin(dim=1, keepdim=True) + o.stability_contact
    reach = directions @ (points[:, :2] - centroid[:, :2, None])  # (B, K, V)
    # points not touching drop out of the max (one always touches); an added float is about
    # twice as fast as a broadcast masked_fill here
    reach.add_(torch.where(touching, 0.0, -1e3)[:, None, :])
    return torch.relu(o.stability_margin - reach.amax(dim=2)).sum(dim=1)


class Objective:
    """f(x) for x = (x, y, theta1, theta2, theta3) in ws metres / axis-angle radians; x, y place the
    body's `search_point` (the mesh origin unless that lies off the body), z is grounded.

    Built once per (body, container configuration); `evaluate(x)` maps (B, 5) -> Evaluation.
    """

    def __init__(
        self,
        body: PlanningBody,
        state: ContainerState,
        config: DensepackConfig,
        *,
        use_orientation: bool = True,
        device: str = "cpu",
    ) -> None:
        self.config = config
        self.body = body
        self.device = device
        c = config.container
        self.W, self.D, self.H = c.inner
        self.height_limit = c.height_limit
        self.wall_clearance = config.objective.wall_clearance
        self._directions = stability_directions(device)
        self.diag = math.sqrt(self.W**2 + self.D**2 + self.H**2)
        self.volume_norm = self.W * self.D * self.H
        o = config.objective
        self.unit = o.feasibility_unit
        self.cone = o.cone_half_angle
        w = o.weights.model_dump()
        if not use_orientation:
            w["orientation_cone"] = w["orientation_tilt"] = 0.0
        self.use_orientation = use_orientation
        self.weights = w
        self.cell = config.heightmap.cell
        self.rule = config.heightmap.grounding
        self.frontier_on = state.occupancy < o.frontier_gate

        # All moving points in one (3, N) block so a candidate batch is one matrix product; the
        # moved points are (B, 3, N) coordinate planes, so every per-coordinate step runs on
        # contiguous rows. Gripper leaves come first: the collision leaves (gripper + object) and
        # the grounding footprint (object leaves + the most extreme hull points) are then each
        # one slice.
        g = config.geometry
        self.overhead = _t(state.overhead, device) if g.insertion_check and state.overhead is not None else None
        self.insertion_cell, self.insertion_tolerance = g.insertion_cell, g.insertion_tolerance
        surface = body.surface if self.overhead is not None else np.zeros((0, 3))
        # the stability rule's points beyond the hull follow it, so hull + those are one slice too
        extra = body.support_points(config)[len(body.obj_hull) :] if stability_on(config) else np.zeros((0, 3))
        parts = [body.grip_centers, body.obj_centers, body.obj_hull, extra, body.grip_hull, surface]
        bounds = np.cumsum([0] + [len(p) for p in parts])
        self._grip, self._obj, self._hull, extra_part, self._corners, self._surface = (
            slice(int(bounds[i]), int(bounds[i + 1])) for i in range(len(parts))
        )
        self._support = slice(self._hull.start, extra_part.stop)
        self._leaves = slice(self._grip.start, self._obj.stop)
        self._footprint = slice(self._obj.start, min(self._hull.start + FOOTPRINT_HULL_POINTS, self._hull.stop))
        self.points = _t(np.concatenate(parts, axis=0).T.copy(), device)  # (3, N)
        self.n_grip = len(body.grip_centers)
        self.leaf_r = _t(np.r_[body.grip_radii, body.obj_radii], device)
        self._below_rim = torch.tensor([0.0, 0.0, 1e-6], device=device)[:, None]
        self.hull_margin = body.hull_margin
        self.cloud = _t(body.obj_tree.points.T.copy(), device)  # (3, Nc) the whole object cloud
        edges = torch.as_tensor(body.grip_edges, dtype=torch.long, device=device).reshape(-1, 2)
        self._edge_a, self._edge_b = edges[:, 0].contiguous(), edges[:, 1].contiguous()
        self.obj_mean = _t(body.obj_centers.mean(axis=0), device)
        # x, y are the ws position of this object-frame point (the origin unless it lies off the body)
        self.search_point = _t(body.search_point, device) if body.search_point.any() else None
        self.approach = _t(body.approach, device)
        self.gap_field = body.gap_field
        self.heightmap = _t(state.heightmap, device)
        self.field = state.field
        ck = state.centers
        self.has_container = len(ck) > 0
        if self.has_container:
            self.ck_lo = _t(ck.min(axis=0), device)
            self.ck_hi = _t(ck.max(axis=0), device)
            self.ck_mean = _t(ck.mean(axis=0), device)
            n = min(o.packing_gap_samples, len(ck))
            pick = np.random.default_rng(0).choice(len(ck), size=n, replace=False)
            self.ck_sample = _t(ck[pick].T.copy(), device)  # (3, M)

    # -- pose ------------------------------------------------------------------------------------

    def _moving(
        self, x: torch.Tensor, z: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Rotations (B, 3, 3), ws translations (B, 3), moved points as planes (B, 3, N).

        z: (B,) heights from elsewhere (the HM baseline's own grounding); None grounds here.
        """
        R = axis_angle_to_matrix(x[:, 2:5])
        rotated = R @ self.points  # (B, 3, N), rotated about the object origin
        xy = x[:, :2] if self.search_point is None else x[:, :2] - (R[:, :2] @ self.search_point)
        if z is None:
            # footprint: leaf centres and the most extreme hull points; lowest point: whole hull
            lowest = rotated[:, 2, self._hull].amin(dim=1)
            z = ground_z(self.heightmap, rotated[:, :, self._footprint], xy, self.cell, self.rule, lowest)
        t = torch.cat([xy, z[:, None]], dim=1)
        return R, t, rotated.add_(t[:, :, None])

    def exact_z(self, x: torch.Tensor) -> torch.Tensor:
        """Grounded z* (B,) with the lowest point taken over the whole object cloud.

        The search reads the lowest point from the hull subset, which may sit up to `hull_margin`
        above the true one; a chosen pose is lifted by the difference so that it does not dip into
        what it rests on (a tilted banana went 1.3 mm into the floor and did not count as packed).
        Under the per-cell rule the drop is taken over every point of the cloud instead.
        """
        x = x.to(device=self.device, dtype=torch.float32)
        R, t, moved = self._moving(x)
        if self.rule == "per_cell":
            full = ground_z(self.heightmap, R @ self.cloud, t[:, :2], self.cell, "per_cell")
            return torch.maximum(t[:, 2], full)
        subset_low = moved[:, 2, self._hull].amin(dim=1)
        full_low = (R @ self.cloud)[:, 2].amin(dim=1) + t[:, 2]
        return t[:, 2] + (subset_low - full_low).clamp(min=0.0)

    def poses(self, x: torch.Tensor, z: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """x: (B, 5) -> rotations (B, 3, 3) and translations (B, 3) of T_ws_obj."""
        # the caller's x may be on the cpu (the planner's finish) while the bodies sit on cuda
        x = x.to(device=self.device, dtype=torch.float32)
        R, t, _ = self._moving(x, None if z is None else z.to(device=self.device, dtype=torch.float32))
        return R, t

    def pose_matrices(self, x: torch.Tensor, z: torch.Tensor | None = None) -> np.ndarray:
        R, t = self.poses(x, z)
        T = np.tile(np.eye(4), (len(x), 1, 1))
        T[:, :3, :3] = R.cpu().numpy()
        T[:, :3, 3] = t.cpu().numpy()
        return T

    # -- terms -----------------------------------------------------------------------------------

    def evaluate(self, x: torch.Tensor, z: torch.Tensor | None = None) -> Evaluation:
        """x: (B, 5) candidates -> Evaluation; z: (B,) optional fixed heights (else grounded)."""
        if x.ndim != 2 or x.shape[1] != 5:
            raise ValueError(f"x must have shape (B, 5), got {tuple(x.shape)}")
        x = x.to(device=self.device, dtype=torch.float32)
        if z is not None:
            z = z.to(device=self.device, dtype=torch.float32)
        R, t, moved = self._moving(x, z)
        hull = moved[:, :, self._hull]  # object hull vertices in ws, (B, 3, V)
        zero = torch.zeros(len(x), device=self.device)
        terms: dict[str, torch.Tensor] = {}

        # packing quality, object only; extremes come exactly from the hull vertices
        mean_o = R @ self.obj_mean + t
        o_lo, o_hi = hull.amin(dim=2), hull.amax(dim=2)
        if self.has_container:
            lo = torch.minimum(o_lo, self.ck_lo)
            hi = torch.maximum(o_hi, self.ck_hi)
            terms["centroid"] = (mean_o - self.ck_mean).norm(dim=-1) / self.diag
            # container samples in each candidate's object frame: R^T (q - t)
            Rt = R.transpose(1, 2)
            local = (Rt @ self.ck_sample).sub_(Rt @ t[:, :, None])  # (B, 3, M)
            gap = self.gap_field.query_xyz(local[:, 0], local[:, 1], local[:, 2])
            terms["packing_gap"] = gap.mean(dim=1) / self.diag
        else:
            lo, hi = o_lo, o_hi
            terms["centroid"] = zero
            terms["packing_gap"] = zero
        terms["volume"] = (hi - lo).prod(dim=-1) / self.volume_norm
        terms["height_max"] = hi[:, 2] / self.H
        terms["height_centroid"] = mean_o[:, 2] / self.H
        if self.frontier_on:
            terms["frontier"] = (mean_o[:, 0] + mean_o[:, 1]) / (self.W + self.D)
        else:
            terms["frontier"] = zero

        # feasibility: collision on object + gripper leaves, bounds on their exact corners
        leaves = moved[:, :, self._leaves]
        pen = torch.relu(self.leaf_r - self.field.query_xyz(leaves[:, 0], leaves[:, 1], leaves[:, 2]))  # (B, Ng + No)
        if self.overhead is not None:
            # straight-down insertion: a part ending below something of C_k beside it scrapes it
            surface = moved[:, :, self._surface]
            over_part = cell_heights_xy(self.overhead, surface[:, 0], surface[:, 1], self.insertion_cell)
            over_part.sub_(surface[:, 2]).sub_(self.insertion_tolerance).relu_()
            pen = torch.cat([pen, over_part], dim=1)
        over = self._overflow(hull, self.hull_margin, object_part=True)
        if self.n_grip:
            rim = self._rim_points(moved[:, :, self._corners])
            over = torch.cat([over, self._overflow(rim, 0.0, object_part=False)], 1)
        terms["collision"] = pen.sum(dim=1) / self.unit
        terms["bounds"] = over.sum(dim=1) / self.unit

        approach = R @ self.approach  # (B, 3)
        tilt = torch.acos((-approach[:, 2]).clamp(-1.0, 1.0))
        if self.use_orientation:
            past = tilt - self.cone
            terms["orientation_cone"] = torch.where(past > 0, 1.0 + past / self.cone, zero)
            terms["orientation_tilt"] = tilt / self.cone
        else:
            terms["orientation_cone"] = terms["orientation_tilt"] = zero

        unsupported = self._unsupported(moved[:, :, self._support], mean_o)
        terms["stability"] = unsupported / self.unit

        total = sum(self.weights[k] * terms[k] for k in TERMS)
        assert isinstance(total, torch.Tensor)
        # the rule is hard only when required; with a weight alone it is a soft term like the others
        hard = unsupported if self.config.objective.stability_required else None
        return Evaluation(total, terms, t[:, 2], pen.amax(dim=1), over.amax(dim=1), tilt, hard)

    def _unsupported(self, points: torch.Tensor, centroid: torch.Tensor) -> torch.Tensor:
        """(B,) metres by which the centroid's xy falls short of lying inside the support region
        by the stability margin: not in the paper, but a pose resting on an edge tips over.

        Support = those of the support points (B, 3, V; `PlanningBody.support_points`) within
        `stability_contact` of the smallest gap between them and the heightmap below (where the
        object comes to rest when dropped). The centroid is inside their convex hull when, in
        every direction, some support point lies at least the margin beyond it; the shortfall is
        summed over STABILITY_DIRECTIONS."""
        if not stability_on(self.config):
            return torch.zeros(len(points), device=points.device)
        return support_shortfall(points, centroid, self.heightmap, self.config, self._directions)

    def _rim_points(self, corners: torch.Tensor) -> torch.Tensor:
        """Gripper corners (B, 3, V) plus, per edge, the point where it crosses the rim plane.

        An edge that does not cross contributes its first corner again, so the set stays exact
        for the rim rule: the part of a convex piece below the rim is the hull of these points.
        """
        a, b = corners.index_select(2, self._edge_a), corners.index_select(2, self._edge_b)
        za, zb = a[:, 2], b[:, 2]
        dz = zb - za
        s = ((self.H - za) / torch.where(dz.abs() < 1e-9, torch.ones_like(dz), dz)).clamp_(0.0, 1.0)
        crossing = (za - self.H) * (zb - self.H) < 0
        s = s.masked_fill_(~crossing, 0.0)
        # nudge crossing points just below the rim so the rule counts them
        p = a + s[:, None, :] * (b - a) - self._below_rim
        return torch.cat([corners, p], dim=2)

    def _overflow(self, p: torch.Tensor, r: float, *, object_part: bool) -> torch.Tensor:
        """Per-point summed overflow (B, N) of spheres (points when r = 0) beyond the container.

        p: (B, 3, N) planes. The object stays inside at all heights (and below the height
        limit); the gripper only while below the rim, and never below the floor.
        """
        x, y, z = p.unbind(1)
        r_side = r + self.wall_clearance
        side = (
            torch.relu(r_side - x)
            + torch.relu(x + r_side - self.W)
            + torch.relu(r_side - y)
            + torch.relu(y + r_side - self.D)
        )
        if object_part:
            # z grounding already rests the lowest point on the floor: no margin below
            return side + torch.relu(-z) + torch.relu(z + r - self.height_limit)
        return side * (z - r < self.H) + torch.relu(r - z)

    # -- breakdown --------------------------------------------------------------------------------

    def breakdown(self, x: np.ndarray) -> dict[str, float]:
        """Weighted per-term scores of one candidate x: (5,)."""
        return self.weighted_terms(self.evaluate(torch.as_tensor(np.asarray(x, dtype=np.float32)[None])))

    def is_feasible(self, ev: Evaluation) -> torch.Tensor:
        """(B,) bool: within the penetration/overflow tolerance and, unless A3, inside the cone."""
        cone = self.cone if self.use_orientation else None
        return ev.feasible(self.config.objective.feasible_tolerance, cone)

    def weighted_terms(self, ev: Evaluation, index: int = 0) -> dict[str, float]:
        """The per-term breakdown of candidate `index` of an evaluation, weights applied."""
        return {k: float(self.weights[k] * ev.terms[k][index]) for k in TERMS}


def exact_collision(
    moving_c: np.ndarray, moving_r: np.ndarray, fixed_c: np.ndarray, fixed_r: np.ndarray
) -> tuple[float, float]:
    """Paper definition: summed pairwise sphere penetrations, and the deepest pair.

    moving_c: (N, 3), moving_r: (N,), fixed_c: (M, 3), fixed_r: (M,) metres.
    """
    if len(moving_c) == 0 or len(fixed_c) == 0:
        return 0.0, 0.0
    total, deepest = 0.0, 0.0
    for s in range(0, len(moving_c), 512):
        d = np.linalg.norm(moving_c[s : s + 512, None, :] - fixed_c[None, :, :], axis=-1)
        pen = np.maximum(moving_r[s : s + 512, None] + fixed_r[None, :] - d, 0.0)
        total += float(pen.sum())
        deepest = max(deepest, float(pen.max()))
    return total, deepest
