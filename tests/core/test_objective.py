import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from core.geometry import transform_points, xyz_rpy_to_matrix
from core.objective import TERMS, Objective, exact_collision
from core.scene import build_body, build_container_state


def make(obj, config, cloud=None, device="cpu", **kw):
    state = build_container_state(np.zeros((0, 3)) if cloud is None else cloud, config, device=device)
    body = build_body(obj, config, device=device, **kw)
    return Objective(body, state, config, device=device), body, state


def without_insertion_check(config):
    return config.model_copy(update={"geometry": config.geometry.model_copy(update={"insertion_check": False})})


def x_of(x, y, theta=(0.0, 0.0, 0.0)):
    return torch.tensor([[x, y, *theta]], dtype=torch.float32)


def yaw_for_jaw_along(obj, axis):
    """Yaw (rad) that turns the grasp's jaw axis onto world x (axis=0) or y (axis=1)."""
    j = obj.grasp.T_obj_tcp[:3, 1]
    return (0.0 if axis == 0 else math.pi / 2) - math.atan2(j[1], j[0])


def placed_cloud(obj, x, y, yaw=0.0):
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = (x, y, 0)
    return transform_points(T, obj.cloud)


class TestCollision:
    def test_zero_apart_positive_in_overlap(self, printed, config, device):
        vase = printed["vase_1"]
        cloud = placed_cloud(vase, 0.076, 0.08)
        o, _, _ = make(vase, config, cloud, device)
        yaw = yaw_for_jaw_along(vase, 1)
        # jaw axis toward the placed vase: footprints stay apart (z grounding would lift an
        # overlapping object on top), but the finger between them cuts into the neighbour
        far = o.evaluate(x_of(0.076, 0.25, (0, 0, yaw)))
        near = o.evaluate(x_of(0.076, 0.08 + 0.074, (0, 0, yaw)))
        deep = o.evaluate(x_of(0.076, 0.08 + 0.066, (0, 0, yaw)))
        assert far.terms["collision"].item() == 0.0
        assert near.terms["collision"].item() > 0.0
        assert deep.terms["collision"].item() > near.terms["collision"].item()

    def test_field_matches_the_exact_pairwise_definition(self, printed, config, device):
        duck = printed["duck_1"]
        cloud = np.r_[placed_cloud(printed["l_1"], 0.02, 0.02), placed_cloud(printed["vase_1"], 0.1, 0.2)]
        leaves_only = without_insertion_check(config)
        o, body, state = make(duck, leaves_only, cloud, device)
        rng = np.random.default_rng(0)
        X = torch.as_tensor(
            np.c_[
                rng.uniform(0.03, 0.13, 300),
                rng.uniform(0.03, 0.28, 300),
                rng.normal(0, 0.1, (300, 2)),
                rng.uniform(-3, 3, 300),
            ],
            dtype=torch.float32,
        )
        ev = o.evaluate(X)
        T = o.pose_matrices(X)
        exact_max = []
        for k in range(len(X)):
            moving = np.r_[transform_points(T[k], body.obj_centers), transform_points(T[k], body.grip_centers)]
            radii = np.r_[body.obj_radii, body.grip_radii]
            exact_max.append(exact_collision(moving, radii, state.centers, state.radii)[1])
        exact_max = np.asarray(exact_max)
        approx_max = ev.max_penetration.cpu().numpy()
        # the field keeps the deepest pair per leaf: same verdict, depth within a millimetre
        assert np.mean((exact_max > 1e-3) == (approx_max > 1e-3)) >= 0.97
        err = np.abs(exact_max - approx_max)
        shallow = exact_max < 5e-3  # around the feasibility threshold the field is tight
        assert err[shallow].max() < 1e-3 and err.max() < 2e-3
        assert np.corrcoef(exact_max, approx_max)[0, 1] > 0.98


class TestInsertion:
    """The object is lowered straight down: it may not end under something standing beside it."""

    @staticmethod
    def ledge(x_edge, height, config):
        """A thin plate at `height` m covering x >= x_edge across the container (a neighbour's
        overhang), as C_k points."""
        W, D, _ = config.container.inner
        g = np.mgrid[x_edge:W:0.002, 0.0:D:0.002].reshape(2, -1).T
        return np.c_[g, np.full(len(g), height)]

    def test_a_part_under_an_overhang_is_infeasible(self, printed, config, device):
        vase = printed["vase_1"]
        top = float(vase.cloud[:, 2].max())
        high = top + 0.02  # well clear of the vase's top: the sphere trees see no collision
        plate = self.ledge(0.076, high, config)
        unchecked = without_insertion_check(config)
        # the object alone: the fingers, standing over the vase's top, would hit the plate anyway
        o, body, _ = make(vase, config, plate, device, with_gripper=False)
        off, _, _ = make(vase, unchecked, plate, device, with_gripper=False)
        half = float(np.ptp(body.surface[:, 0]) / 2)
        floor = torch.zeros(1)
        # the vase at x, on the floor (z given, as the HM baseline gives it)
        under = x_of(0.076 - half + 0.01, 0.15)
        beside_near = x_of(0.076 - half - 0.0009, 0.15)
        beside_clear = x_of(0.076 - half - 0.004, 0.15)
        assert off.evaluate(under, floor).max_penetration.item() == 0.0  # the leaves see nothing
        tucked = o.evaluate(under, floor)
        assert tucked.max_penetration.item() > high - top  # the plate stands over the vase's top
        assert not o.is_feasible(tucked).item()
        assert not o.is_feasible(o.evaluate(beside_near, floor)).item()  # within the clearance
        clear = o.evaluate(beside_clear, floor)
        assert clear.max_penetration.item() == 0.0 and o.is_feasible(clear).item()

    def test_resting_on_a_support_is_not_an_insertion_fault(self, printed, config, device):
        # an object dropped onto what is under it (z grounded): the check adds no penetration,
        # on the support's flat top nor on a duck's curved back
        unchecked = without_insertion_check(config)
        for below, above in (("support", "duck_1"), ("duck_1", "l_1")):
            cloud = placed_cloud(printed[below], 0.076, 0.15)
            on, _, _ = make(printed[above], config, cloud, device, with_gripper=False)
            off, _, _ = make(printed[above], unchecked, cloud, device, with_gripper=False)
            x = x_of(0.076, 0.15)
            extra = on.evaluate(x).max_penetration.item() - off.evaluate(x).max_penetration.item()
            assert extra <= config.objective.feasible_tolerance, (below, above, extra)


class TestBounds:
    def test_gripper_may_overhang_above_the_rim_but_not_below(self, printed, config, device):
        vase = printed["vase_1"]  # tall: the palm stays above the 101.6 mm rim
        o, body, _ = make(vase, config, device=device)
        yaw = yaw_for_jaw_along(vase, 1)
        x = x_of(0.076, 0.06, (0, 0, yaw))
        ev = o.evaluate(x)
        corners = transform_points(o.pose_matrices(x)[0], body.grip_hull)
        assert corners[:, 1].min() < -0.02  # the palm reaches well past the y = 0 wall ...
        assert ev.terms["bounds"].item() == 0.0  # ... above the rim, which is allowed

        support = printed["support"]  # flat: the fingers reach below the rim beside it
        o2, _, _ = make(support, config, device=device)
        x2 = x_of(0.076, 0.045, (0, 0, yaw_for_jaw_along(support, 1)))
        pts = transform_points(o2.pose_matrices(x2)[0], support.cloud)
        assert pts[:, 1].min() > 0  # the support itself is inside ...
        assert o2.evaluate(x2).terms["bounds"].item() > 0  # ... but a finger below the rim is not

    def test_object_must_stay_inside_at_all_heights(self, printed, config, device):
        vase = printed["vase_1"]
        o, _, _ = make(vase, config, device=device, with_gripper=False)
        inside = o.evaluate(x_of(0.076, 0.15))
        over = o.evaluate(x_of(0.02, 0.15))
        assert inside.terms["bounds"].item() == 0.0 and inside.max_overflow.item() == 0.0
        assert over.terms["bounds"].item() > 0
        clearance = config.objective.wall_clearance  # planned poses keep this from the walls
        assert over.max_overflow.item() == pytest.approx(0.031 - 0.02 + clearance, abs=0.001)  # 11 mm past x = 0


class TestStability:
    def test_an_object_resting_on_an_edge_is_unsupported(self, printed, config, device):
        support = printed["support"]
        cloud = transform_points(xyz_rpy_to_matrix([0.038, 0.152, 0.0], [0, 0, np.pi / 2]), support.cloud)
        state = build_container_state(cloud, config, device=device)
        body = build_body(printed["duck_1"], config, with_gripper=False, device=device)
        o = Objective(body, state, config, device=device)
        # the support spans x 0-76 mm: a duck centred on it is held, one centred at 100 mm overhangs
        on = o.evaluate(x_of(0.038, 0.152))
        off = o.evaluate(x_of(0.100, 0.152))
        assert on.z.item() == pytest.approx(0.028, abs=0.003) and on.unsupported.item() == 0.0
        assert off.unsupported.item() > 0.01
        assert not bool(o.is_feasible(off)[0])  # a hard rule, like collision and bounds
        # not required: a soft term only (its weight still scores the overhang)
        soft = config.model_copy(
            update={"objective": config.objective.model_copy(update={"stability_required": False})}
        )
        o2 = Objective(body, state, soft, device=device)
        off2 = o2.evaluate(x_of(0.100, 0.152))
        assert off2.unsupported is None and off2.terms["stability"].item() > 10.0

    def test_a_contact_inside_a_face_is_seen_by_the_surface_samples(self, printed, config, device):
        # a slab lying flat on a block under one end of its underside: every hull vertex of that
        # face hovers at the block's height above the floor, so the hull alone calls it held
        # (measured in pybullet: an L planned so on a duck's head tipped off it)
        slab = printed["support"]
        bodies = {}
        for rule in ("hull", "surface"):
            c = config.model_copy(update={"objective": config.objective.model_copy(update={"stability_support": rule})})
            bodies[rule] = (build_body(slab, c, with_gripper=False, device=device), c)

        def unsupported(rule, block_y, half):
            g = np.arange(-half, half + 1e-9, 0.002)
            block = np.stack(np.meshgrid(0.076 + g, block_y + g, [0.0, 0.04], indexing="ij"), -1).reshape(-1, 3)
            body, c = bodies[rule]
            o = Objective(body, build_container_state(block, c, device=device), c, device=device)
            ev = o.evaluate(x_of(0.076, 0.15, (0, 0, math.pi / 2)))  # footprint x 38-114, y 75-225 mm
            assert ev.z.item() == pytest.approx(0.04, abs=1e-4)
            return ev.unsupported.item()

        off_centre = 0.105  # a 10 mm block 45 mm from the slab's centre
        assert unsupported("hull", off_centre, 0.005) == 0.0
        assert unsupported("surface", off_centre, 0.005) > 0.03
        # a 40 mm block under the centre holds it under either rule
        assert unsupported("surface", 0.15, 0.02) == 0.0
        assert unsupported("hull", 0.15, 0.02) == 0.0


class TestOrientation:
    def test_cone_penalty_only_past_45_degrees(self, printed, config, device):
        o, _, _ = make(printed["duck_1"], config, device=device)
        tilts = np.radians([0, 20, 44, 46, 70])
        X = torch.as_tensor([[0.076, 0.15, t, 0, 0] for t in tilts], dtype=torch.float32)
        ev = o.evaluate(X)
        assert ev.tilt.numpy() == pytest.approx(tilts, abs=1e-4)
        cone = ev.terms["orientation_cone"].numpy()
        assert np.all(cone[:3] == 0) and np.all(cone[3:] >= 1.0) and cone[4] > cone[3]
        soft = ev.terms["orientation_tilt"].numpy()
        assert np.all(np.diff(soft) > 0)

    def test_a3_drops_the_orientation_term(self, printed, config, device):
        state = build_container_state(np.zeros((0, 3)), config)
        body = build_body(printed["duck_1"], config, with_gripper=False)
        o = Objective(body, state, config, use_orientation=False)
        ev = o.evaluate(torch.tensor([[0.076, 0.15, math.pi, 0, 0]]))  # upside down
        assert ev.terms["orientation_cone"].item() == 0 and ev.terms["orientation_tilt"].item() == 0


class TestQualityTerms:
    def test_height_and_frontier_prefer_low_and_near_the_origin(self, printed, config, device):
        duck = printed["duck_1"]
        cloud = placed_cloud(printed["support"], 0.076, 0.25)  # a slab to stand on, far corner
        o, _, _ = make(duck, config, cloud, device)
        on_floor = o.evaluate(x_of(0.076, 0.08))
        on_slab = o.evaluate(x_of(0.076, 0.25))
        assert on_slab.z.item() == pytest.approx(0.028, abs=1e-4)
        assert on_slab.terms["height_centroid"].item() > on_floor.terms["height_centroid"].item()
        assert on_slab.terms["height_max"].item() > on_floor.terms["height_max"].item()
        assert on_floor.terms["frontier"].item() < on_slab.terms["frontier"].item()

    def test_frontier_gate_closes_once_the_floor_is_covered(self, printed, config, device):
        rng = np.random.default_rng(0)
        floor = np.c_[rng.uniform(0, 0.1524, 40000), rng.uniform(0, 0.3048, 40000), np.full(40000, 0.01)]
        o, _, _ = make(printed["duck_1"], config, floor, device)
        assert not o.frontier_on
        assert o.evaluate(x_of(0.1, 0.2)).terms["frontier"].item() == 0.0

    def test_packing_gap_and_centroid_reward_nestling_against_the_pile(self, printed, config, device):
        duck = printed["duck_1"]
        cloud = placed_cloud(printed["vase_1"], 0.04, 0.04)
        o, _, _ = make(duck, config, cloud, device)
        near, far = o.evaluate(x_of(0.076, 0.12)), o.evaluate(x_of(0.076, 0.26))
        assert near.terms["packing_gap"].item() < far.terms["packing_gap"].item()
        assert near.terms["centroid"].item() < far.terms["centroid"].item()
        assert near.terms["volume"].item() < far.terms["volume"].item()

    def test_breakdown_sums_to_the_total(self, printed, config, device):
        o, _, _ = make(printed["l_1"], config, placed_cloud(printed["duck_1"], 0.05, 0.05), device)
        x = np.array([0.08, 0.2, 0.1, -0.05, 1.0])
        parts = o.breakdown(x)
        total = o.evaluate(torch.as_tensor(x[None], dtype=torch.float32)).total.item()
        assert sum(parts.values()) == pytest.approx(total, rel=1e-5)
        # the eight paper terms (height and orientation in two parts each) plus stability
        assert tuple(parts) == TERMS and len(TERMS) == 11


@pytest.mark.parametrize("rule", ["paper", "per_cell"])
def test_a_mesh_off_its_origin_scores_and_grounds_as_the_centred_one_at_the_same_body_pose(
    printed, off_origin_support, config, rule
):
    config = config.model_copy(update={"heightmap": config.heightmap.model_copy(update={"grounding": rule})})
    centred, off = printed["support"], off_origin_support["support"]
    offset = off.mesh.bounds[0] - centred.mesh.bounds[0]  # the mesh's shift in its own frame
    # a 20 mm slab under the left half: where the body stands decides its height
    slab = np.c_[np.random.default_rng(0).uniform(0, 0.1524, (5000, 2)) * [0.5, 2], np.full(5000, 0.02)]
    state = build_container_state(slab, config)
    a = Objective(build_body(centred, config), state, config)
    b = Objective(build_body(off, config), state, config)
    rng = np.random.default_rng(1)
    n = 64
    x_off = np.c_[
        rng.uniform(0.02, 0.13, n), rng.uniform(0.02, 0.28, n), rng.uniform(-0.3, 0.3, (n, 2)), rng.uniform(-3, 3, n)
    ]
    R = Rotation.from_rotvec(x_off[:, 2:]).as_matrix()
    # the same body pose for the centred mesh: its x, y place the origin, the off mesh's its search point
    x_centred = x_off.copy()
    x_centred[:, :2] += (R @ (offset - b.body.search_point))[:, :2]
    xa, xb = (torch.as_tensor(x, dtype=torch.float32) for x in (x_centred, x_off))
    with torch.inference_mode():
        ea, eb = a.evaluate(xa), b.evaluate(xb)
        Ta, Tb = a.pose_matrices(xa, a.exact_z(xa)), b.pose_matrices(xb, b.exact_z(xb))
    body_a = np.stack([transform_points(T, centred.cloud) for T in Ta])
    body_b = np.stack([transform_points(T, off.cloud) for T in Tb])
    assert np.abs(body_a - body_b).max() < 1e-6
    assert body_a[:, :, 2].min(axis=1).max() > 0.019  # some poses stand on the slab
    # float32 rounds the two frames' points apart by ~1e-8 m: a point on a cell's edge may read the
    # next cell (one heavily penalised pose of 64 differs by 0.12 % under the per-cell rule)
    assert eb.total.numpy() == pytest.approx(ea.total.numpy(), rel=5e-3)
    assert np.median(np.abs(eb.total.numpy() / ea.total.numpy() - 1)) < 1e-5
