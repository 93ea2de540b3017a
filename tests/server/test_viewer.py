"""The 3D view (viser, on loopback) shows the station's scene as it is now."""

from __future__ import annotations

import numpy as np

from robot.loop import SceneView
from server.viewer import StationView


def test_a_new_order_on_an_empty_container_shows_no_old_heightmap(printed, config):
    # the heightmap node was only ever replaced: an empty container (all zero, so no faces)
    # went on showing the last order's columns
    view = StationView(printed, host="127.0.0.1", port=0)
    try:
        inner = tuple(config.container.inner)
        heights = np.zeros((31, 61))
        heights[:10, :10] = 0.03
        T = np.eye(4)
        T[:3, 3] = (0.075, 0.038, 0.0)
        view.show(SceneView(container=inner, cell=0.005, heightmap=heights, placed=[("support", T)]))
        assert {"/container", "/heightmap", "/placed/0"} <= set(view.shown)
        view.show(SceneView(container=inner, cell=0.005, heightmap=np.zeros((31, 61))))
        assert "/heightmap" not in view.shown and "/placed/0" not in view.shown
        view.show(SceneView(container=inner, cell=0.005, heightmap=heights))
        assert "/heightmap" in view.shown
        view.show(SceneView(container=inner, cell=0.005))
        assert "/heightmap" not in view.shown
    finally:
        view.close()


def test_the_view_clears_the_last_order_when_a_new_one_starts_perceiving(printed, config):
    # it redrew on plans, placements and planning only: while a new order's first object was
    # perceived (the simulator loading) it showed the last order's packed container
    view = StationView(printed, host="127.0.0.1", port=0)
    try:
        inner = tuple(config.container.inner)
        T = np.eye(4)
        T[:3, 3] = (0.075, 0.038, 0.0)
        scenes = [SceneView(container=inner, cell=0.005, placed=[("support", T)], target="l_1")]
        on_event = view.listener(lambda: scenes[-1])
        on_event({"type": "placement", "k": 0, "placement": {}})
        assert "/placed/0" in view.shown
        scenes.append(SceneView(container=inner, cell=0.005))  # the new order's station: nothing placed yet
        on_event({"type": "state", "from": "idle", "to": "perceiving", "k": 0, "phase": None})
        assert "/placed/0" not in view.shown
        scenes.append(scenes[0])
        on_event({"type": "progress", "k": 0, "generation": 1, "best": 1.0, "sigma": 1.0})
        assert "/placed/0" not in view.shown  # not redrawn at every CMA-ES generation
    finally:
        view.close()
