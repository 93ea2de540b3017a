import numpy as np
import pytest

from core.config import load_config
from core.metrics import FLOOR_PENETRATION, inside_container


@pytest.fixture(scope="module")
def container():
    return load_config().container


def _box(lo, hi):
    """The eight corners of an axis-aligned box, metres."""
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def test_a_part_resting_in_the_floor_counts_as_in_and_one_through_it_does_not(container):
    assert inside_container(_box((0.01, 0.01, -0.002), (0.05, 0.05, 0.02)), container)  # 2 mm into the floor
    assert not inside_container(_box((0.01, 0.01, -FLOOR_PENETRATION - 0.001), (0.05, 0.05, 0.02)), container)


def test_the_walls_and_the_height_limit_allow_one_millimetre(container):
    W, D, _ = container.inner
    h = container.height_limit
    assert inside_container(_box((-0.0009, 0.01, 0.0), (0.05, D + 0.0009, h + 0.0009)), container)
    assert not inside_container(_box((-0.002, 0.01, 0.0), (0.05, 0.05, 0.02)), container)  # 2 mm past x = 0
    assert not inside_container(_box((0.01, 0.01, 0.0), (W + 0.002, 0.05, 0.02)), container)
    assert not inside_container(_box((0.01, 0.01, 0.0), (0.05, D + 0.002, 0.02)), container)
    assert not inside_container(_box((0.01, 0.01, 0.0), (0.05, 0.05, h + 0.002)), container)  # above the limit
