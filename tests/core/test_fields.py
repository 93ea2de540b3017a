"""The distance fields behind collision and the packing gap, against exact distances."""

from __future__ import annotations

import numpy as np
import torch

from core.fields import FAR, sphere_distance_field

CELL = 0.0025
CENTRE = np.array([0.05, 0.04, 0.03])
RADIUS = 0.01
LO, HI = np.zeros(3), np.array([0.1, 0.08, 0.06])


def _exact(p: np.ndarray) -> np.ndarray:
    return np.linalg.norm(p - CENTRE, axis=-1) - RADIUS


def _points_inside(n: int, seed: int = 0) -> np.ndarray:
    p = np.random.default_rng(seed).uniform(LO, HI, size=(n, 3))
    return p[np.linalg.norm(p - CENTRE, axis=1) > 0.006]  # first order needs some distance to the centre


def test_one_sphere_is_read_to_first_order_and_never_with_more_clearance_than_there_is():
    field = sphere_distance_field(CENTRE[None], np.array([RADIUS]), LO, HI, CELL, cutoff=0.2)
    p = _points_inside(4000)
    got = field.query(torch.tensor(p, dtype=torch.float32)).numpy()
    err = _exact(p) - got
    # |p - c| is convex, so the tangent plane from the cell centre lies below it
    assert err.min() > -2e-6
    assert np.median(err) < 5e-5 and err.max() < 6e-4
    # the same reading with the coordinates as separate planes (the planner's layout)
    t = torch.tensor(p.T.copy(), dtype=torch.float32)
    assert torch.equal(field.query_xyz(t[0], t[1], t[2]), torch.tensor(got))


def test_a_far_field_reports_far_beyond_its_box():
    field = sphere_distance_field(CENTRE[None], np.array([RADIUS]), LO, HI, CELL, cutoff=0.2)
    outside = torch.tensor([[-0.02, 0.04, 0.03], [0.05, 0.2, 0.03], [0.05, 0.04, -0.5]], dtype=torch.float32)
    assert torch.allclose(field.query(outside), torch.full((3,), FAR))


def test_an_extended_field_adds_the_distance_to_its_box():
    field = sphere_distance_field(CENTRE[None], np.array([RADIUS]), LO, HI, CELL, cutoff=0.2, outside="extend")
    p = _points_inside(2000, seed=1)
    inside = field.query(torch.tensor(p, dtype=torch.float32)).numpy()
    assert np.abs(_exact(p) - inside).max() < 6e-4
    # 3 cm beyond the +x face, level with a row of cell centres: the value at the centre of the
    # edge cell it clamps to, plus its 3 cm to the box
    q = np.array([[HI[0] + 0.03, CENTRE[1] + 0.5 * CELL, CENTRE[2] + 0.5 * CELL]])
    edge_centre = np.array([[HI[0] - 0.5 * CELL, q[0, 1], q[0, 2]]])
    want = _exact(edge_centre)[0] + 0.03
    got = float(field.query(torch.tensor(q, dtype=torch.float32))[0])
    assert abs(got - want) < 1e-5


def test_cells_beyond_the_cutoff_hold_it_and_every_other_cell_its_distance():
    # the cells left unqueried are found by blocks: a block test too tight would leave a cell
    # within the cutoff holding the cutoff
    rng = np.random.default_rng(3)
    centres = rng.uniform(LO + 0.015, HI - 0.015, size=(6, 3))
    radii = rng.uniform(0.002, 0.006, size=6)
    cutoff = 0.012
    field = sphere_distance_field(centres, radii, LO, HI, CELL, cutoff=cutoff)
    axes = [o + (np.arange(n) + 0.5) * CELL for o, n in zip(field.origin.tolist(), field.shape, strict=True)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    got = field.query(torch.tensor(g, dtype=torch.float32)).numpy()  # a cell centre reads its cell's own value
    dist = np.linalg.norm(g[:, None] - centres[None], axis=-1)
    want = np.where(dist < cutoff, dist - radii, np.inf).min(axis=1)
    want[~np.isfinite(want)] = cutoff
    inner = np.zeros(field.shape, dtype=bool)
    inner[1:-1, 1:-1, 1:-1] = True  # the one-cell border reads FAR
    inner = inner.ravel()
    assert np.abs(got[inner] - want[inner]).max() < 1e-6
    assert np.all(got[~inner] == FAR)
    assert 0.05 < (want[inner] < cutoff).mean() < 0.5  # both kinds of cell are there
