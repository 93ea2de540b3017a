"""The live 3D view of the station (viser, in the server's process, on the viewer port).

It draws the container, C_k as the 5 mm heightmap the planner grounds on, the placed objects at
their poses in the simulator (or as last perceived), and the object being placed as its
composite sphere tree (object and gripper) at the chosen pose, with the best candidate of every
CMA-ES restart as a small frame. It is redrawn from the loop's `scene()` when the station
reaches planning, when a plan is ready and after every placement.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import trimesh
import viser
import viser.transforms as vtf

from core.catalog import Catalog
from robot.loop import SceneView

#: colours of the placed objects, cycled (RGB)
PALETTE = [(231, 111, 81), (42, 157, 143), (233, 196, 106), (38, 70, 83), (244, 162, 97), (138, 177, 125)]
OBJECT_SPHERES = (90, 200, 255)
GRIPPER_SPHERES = (255, 120, 200)
#: redraw on these events (the heightmap is known once planning starts)
REDRAW = {"plan", "placement"}

_SPHERE = trimesh.creation.icosphere(subdivisions=1, radius=1.0)


def heightmap_mesh(heights: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """A cell-per-column surface of the heightmap: one raised quad per non-empty cell, so the
    view shows exactly the 5 mm columns the planner sees."""
    ix, iy = np.nonzero(heights > 1e-4)
    z = heights[ix, iy]
    x0, y0 = ix * cell, iy * cell
    corners = np.stack(
        [
            np.column_stack([x0, y0, z]),
            np.column_stack([x0 + cell, y0, z]),
            np.column_stack([x0 + cell, y0 + cell, z]),
            np.column_stack([x0, y0 + cell, z]),
        ],
        axis=1,
    ).reshape(-1, 3)
    base = 4 * np.arange(len(z))[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]]).astype(np.int32)
    return corners.astype(np.float32), faces


def _wxyz(T: np.ndarray) -> np.ndarray:
    return vtf.SO3.from_matrix(T[:3, :3]).wxyz


class StationView:
    """The viser server and what it shows; `show(view)` redraws from a SceneView."""

    def __init__(self, catalog: Catalog, host: str = "127.0.0.1", port: int = 8080) -> None:
        self.catalog = catalog
        self.server = viser.ViserServer(host=host, port=port, label="densepack station", verbose=False)
        self.port = self.server.get_port()
        self.server.scene.set_up_direction("+z")
        self.server.gui.configure_theme(show_share_button=False)
        self.server.gui.main_panel.minimize()  # the console has the controls; the view is the scene
        self.server.scene.add_grid("/table", width=1.0, height=1.0, cell_size=0.05, position=(0.076, 0.152, 0.0))
        self.shown: dict[str, Any] = {}  # scene node name -> handle
        self._container: tuple[float, float, float] | None = None

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.port}"

    def close(self) -> None:
        self.server.stop()

    def _put(self, name: str, handle: Any) -> None:
        self.shown[name] = handle

    def _drop(self, keep: Callable[[str], bool]) -> None:
        for name in [n for n in self.shown if not keep(n)]:
            self.shown.pop(name).remove()

    def show(self, view: SceneView) -> None:
        scene = self.server.scene
        if view.container != self._container:
            W, D, H = view.container
            self._put(
                "/container",
                scene.add_box(
                    "/container",
                    color=(120, 120, 120),
                    dimensions=(W, D, H),
                    wireframe=True,
                    position=(W / 2, D / 2, H / 2),
                ),
            )
            self._container = view.container
            # looking down into the container from the front-left corner
            self.server.initial_camera.position = (W / 2 - 0.35, D / 2 - 0.45, H + 0.45)
            self.server.initial_camera.look_at = (W / 2, D / 2, 0.0)
            self.server.initial_camera.up = (0.0, 0.0, 1.0)
        empty = (np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
        vertices, faces = heightmap_mesh(view.heightmap, view.cell) if view.heightmap is not None else empty
        if len(faces):
            self._put(
                "/heightmap",
                scene.add_mesh_simple("/heightmap", vertices, faces, color=(180, 180, 200), opacity=0.6, side="double"),
            )
        else:  # an empty container (a new order's) or none known: the last order's must not stay
            self._drop(lambda n: n != "/heightmap")
        placed = {f"/placed/{i}" for i in range(len(view.placed))}
        self._drop(lambda n: not n.startswith("/placed/") or n in placed)
        for i, (object_id, T) in enumerate(view.placed):
            mesh = self.catalog[object_id].mesh
            name = f"/placed/{i}"
            self._put(
                name,
                scene.add_mesh_simple(
                    name,
                    np.asarray(mesh.vertices, dtype=np.float32),
                    np.asarray(mesh.faces, dtype=np.int32),
                    color=PALETTE[i % len(PALETTE)],
                    wxyz=_wxyz(T),
                    position=T[:3, 3],
                ),
            )
        self._drop(lambda n: not n.startswith("/plan"))
        if view.plan is None:
            return
        T = view.plan
        for part, spheres, colour in (
            ("object", view.object_spheres, OBJECT_SPHERES),
            ("gripper", view.gripper_spheres, GRIPPER_SPHERES),
        ):
            if spheres is None or not len(spheres):
                continue
            centres = spheres[:, :3] @ T[:3, :3].T + T[:3, 3]
            name = f"/plan/{part}_spheres"
            self._put(
                name,
                scene.add_batched_meshes_simple(
                    name,
                    np.asarray(_SPHERE.vertices, dtype=np.float32),
                    np.asarray(_SPHERE.faces, dtype=np.int32),
                    batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (len(centres), 1)),
                    batched_positions=centres.astype(np.float32),
                    batched_scales=spheres[:, 3].astype(np.float32),
                    batched_colors=colour,
                    opacity=0.5 if part == "gripper" else 0.8,
                ),
            )
        if view.candidates:
            C = np.stack(view.candidates)
            self._put(
                "/plan/candidates",
                scene.add_batched_axes(
                    "/plan/candidates",
                    batched_wxyzs=np.stack([_wxyz(c) for c in C]),
                    batched_positions=C[:, :3, 3],
                    axes_length=0.03,
                    axes_radius=0.002,
                ),
            )
        if view.target:
            self._put(
                "/plan/label",
                scene.add_label("/plan/label", view.target, position=T[:3, 3] + [0.0, 0.0, 0.06]),
            )

    def listener(self, current_scene: Callable[[], SceneView | None]) -> Callable[[dict[str, Any]], None]:
        """An event listener for the runner: redraws from `current_scene()` (called in the
        station's own thread, where the simulator may be touched)."""

        def on_event(event: dict[str, Any]) -> None:
            # perceiving too: a new order's first object is perceived (the simulator loading) long
            # before it is planned, and the view showed the last order's container meanwhile
            if event["type"] in REDRAW or (event["type"] == "state" and event["to"] in ("perceiving", "planning")):
                view = current_scene()
                if view is not None:
                    self.show(view)

        return on_event
