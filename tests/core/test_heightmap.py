import numpy as np
import pytest
import torch

from core.geometry import axis_angle_to_matrix
from core.heightmap import floor_occupancy, ground_z, heightmap_from_points

CELL = 0.005
INNER = (0.1524, 0.3048)


def box_cloud(lo, hi, n=4000, seed=0):
    """Points on the surface of an axis-aligned box."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(lo), np.asarray(hi)
    p = rng.uniform(lo, hi, size=(n, 3))
    axis = rng.integers(0, 3, n)
    side = rng.integers(0, 2, n)
    p[np.arange(n), axis] = np.where(side == 1, hi[axis], lo[axis])
    return p


def test_heightmap_is_max_per_cell_and_floor_zero():
    pts = np.array([[0.0012, 0.0012, 0.02], [0.0031, 0.004, 0.05], [0.051, 0.1, 0.03], [0.2, 0.1, 0.5]])
    h = heightmap_from_points(pts, INNER, CELL)
    assert h.shape == (31, 61)
    assert h[0, 0] == pytest.approx(0.05)
    assert h[10, 20] == pytest.approx(0.03)
    assert h.sum() == pytest.approx(0.08)  # the point outside the planform is ignored
    assert floor_occupancy(h) == pytest.approx(2 / h.size)


class TestGroundZ:
    @pytest.fixture()
    def scene(self):
        # two slabs of different heights on the floor
        cloud = np.r_[box_cloud((0, 0, 0), (0.08, 0.1, 0.03)), box_cloud((0.08, 0, 0), (0.15, 0.1, 0.05), seed=1)]
        return torch.as_tensor(heightmap_from_points(cloud, INNER, CELL), dtype=torch.float32)

    def test_flat_box_rests_exactly_on_the_highest_support(self, scene):
        obj = torch.as_tensor(box_cloud((-0.02, -0.02, 0.0), (0.02, 0.02, 0.02), seed=2), dtype=torch.float32)
        xy = torch.tensor([[0.04, 0.05], [0.12, 0.05], [0.08, 0.05], [0.1, 0.2]])
        z = ground_z(scene, obj.T[None].expand(4, -1, -1), xy, CELL)
        # on the low slab, on the high slab, straddling both (highest wins), on the floor
        assert z.tolist() == pytest.approx([0.03, 0.05, 0.05, 0.0], abs=1e-6)

    @pytest.mark.parametrize("rule", ["paper", "per_cell"])
    def test_never_interpenetrates_and_never_floats_more_than_a_cell(self, scene, rule):
        rng = np.random.default_rng(4)
        obj = torch.as_tensor(box_cloud((-0.025, -0.015, -0.01), (0.025, 0.015, 0.02), seed=3), dtype=torch.float32)
        B = 200
        theta = torch.as_tensor(rng.normal(size=(B, 3)) * [0.3, 0.3, 2.0], dtype=torch.float32)
        R = axis_angle_to_matrix(theta)
        rot = obj @ R.transpose(1, 2)
        xy = torch.as_tensor(rng.uniform([0.03, 0.03], [0.12, 0.27], size=(B, 2)), dtype=torch.float32)
        z = ground_z(scene, rot.transpose(1, 2), xy, CELL, rule)
        placed = rot + torch.cat([xy, z[:, None]], 1)[:, None, :]
        i = (placed[..., 0] / CELL).long().clamp(0, 30)
        j = (placed[..., 1] / CELL).long().clamp(0, 60)
        under = scene[i, j]
        gap = placed[..., 2] - under  # (B, N): object point above the support in its cell
        assert gap.min() >= -1e-6  # never below the surface in any cell it covers
        lowest = placed[..., 2].min(dim=1).values
        assert torch.all(lowest - under.max(dim=1).values <= CELL + 1e-6)
        if rule == "per_cell":
            assert torch.all(gap.min(dim=1).values <= 1e-6)  # touches in at least one cell
