"""catalog.yaml loading: meshes, volumes, sampled clouds and grasps (given or generated).

Format (paths relative to the catalog file, lengths in metres after `scale`):

    objects:
      - id: duck
        mesh: meshes/duck.stl        # any format trimesh reads
        scale: 1.0                   # optional, default 1.0
        mass: 0.12                   # kg
        friction: 0.6
        grasp:                       # optional: TCP pose in the object frame + jaw width
          xyz: [0.0, 0.0, 0.03]
          rpy: [3.14159, 0.0, 0.0]   # extrinsic x-y-z, radians; tcp +z is the approach direction
          width: 0.05

The mesh frame's +z is taken as the object's up direction; it need not be centred or aligned.
"""

from __future__ import annotations

import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from pydantic import BaseModel, ConfigDict, Field, StrictFloat, ValidationError, field_validator
from scipy.spatial import Delaunay, QhullError
from scipy.spatial.transform import Rotation

from core.config import ContainerConfig, DensepackConfig, load_config, read_yaml
from core.geometry import pose_matrix, tilt_from_down, xyz_rpy_to_matrix
from core.gripper import FinRayGripper, sample_surface

#: (m) a mesh thinner than this along any axis spans no volume to pack
MIN_EXTENT = 0.0005

#: (m) how far a grasp's pad may stand off the object's sampled surface, or the surface cross
#: into a finger, before the grasp is refused (about a cloud spacing)
GRASP_CONTACT_TOLERANCE = 0.003

#: (m) how far over the height limit the least sampled standing height may be before loading stops
STAND_TOLERANCE = 0.002

#: generated grasps keep the fingertips this far (m) above the object's lowest point, so the
#: fingers' sphere tree clears the surface the object is set down on
TIP_CLEARANCE = 0.008

#: (m) how far past the object's far side along the approach a given grasp's fingertips may reach
#: (the cloud's spacing: its farthest sample lies up to that short of the true surface)
TIP_TOLERANCE = 0.003

#: m/s^2, for an object's weight
GRAVITY = 9.81

#: (m) hull points this close to the lowest carry an object set down as its mesh frame stands
REST_CONTACT = 0.002


class CatalogError(ValueError):
    """A catalog that cannot be used; the message names the file and the entry."""


class CatalogWarning(UserWarning):
    """Something in a catalog entry that loads but deserves a look."""


#: what an id may hold: an order lists ids separated by commas, a URL path names one
ID_PATTERN = r"^[A-Za-z0-9_.\-]+$"


class GraspEntry(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    # strict, as the object's numbers: a quoted '0.06' or a `true` is a slip, not a number
    xyz: tuple[StrictFloat, StrictFloat, StrictFloat]
    rpy: tuple[StrictFloat, StrictFloat, StrictFloat]
    width: StrictFloat = Field(gt=0)


#: an object this many times the container's longest room is no real part for it: a unit slip
UNIT_SLIP = 2.0
#: the other units meshes come in: the factor from one of them to metres, and its name
UNITS = ((0.001, "millimetres"), (0.01, "centimetres"), (0.0254, "inches"))
#: metres: an object smaller than this after a scale other than 1 may have been given the wrong one
SMALL_AFTER_SCALE = 0.02

#: kg the Panda carries at its flange; the hand and the F/T sensor count against it too, which the
#: catalog does not know, so an object alone above it is surely a unit slip (grams)
ARM_PAYLOAD = 3.0


class ObjectEntry(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    id: str = Field(min_length=1, pattern=ID_PATTERN)
    mesh: str
    # strict: YAML's `true` is no number (pydantic would read it as 1.0)
    scale: float = Field(default=1.0, gt=0, strict=True)
    mass: float = Field(gt=0, strict=True)
    # a friction grip holds nothing without friction
    friction: float = Field(gt=0, strict=True)
    grasp: GraspEntry | None = None

    @field_validator("id", mode="before")
    @classmethod
    def _text(cls, value: object) -> object:
        # SKUs and barcodes are numbers: YAML reads 0123 as 83 and `off` as false, so the id that
        # would be shown is not the one written
        if isinstance(value, bool | int | float):
            kind = "a boolean" if isinstance(value, bool) else "a number"
            raise ValueError(
                f"reads as {kind} in YAML ({value!r}), not as text: quote the id as you wrote it (id: '0123')"
            )
        return value

    @field_validator("id")
    @classmethod
    def _not_dots_alone(cls, value: str) -> str:
        if not value.strip("."):
            raise ValueError(f"{value!r} is no id: a URL path names an object, and reads dots alone as a folder")
        return value

    @field_validator("mass")
    @classmethod
    def _within_the_payload(cls, mass: float) -> float:
        if mass > ARM_PAYLOAD:
            raise ValueError(
                f"{mass:g} kg is more than the arm's {ARM_PAYLOAD:g} kg payload (mass is in kg, not grams)"
            )
        return mass


@dataclass(frozen=True)
class Grasp:
    """T_obj_tcp: (4, 4) TCP pose in the object frame; width: jaw gap, metres."""

    T_obj_tcp: np.ndarray
    width: float
    generated: bool


@dataclass(frozen=True)
class CatalogObject:
    id: str
    mesh_path: Path
    mesh: trimesh.Trimesh  # scaled, in the object frame
    mass: float
    friction: float
    grasp: Grasp
    volume: float  # m^3
    watertight: bool
    cloud: np.ndarray = field(repr=False)  # (N, 3) surface samples in the object frame
    #: (3, 3) the mesh frame to the pose the planners call upright (`rest_rotation` for a generated
    #: grasp; the identity for a given one, set down as its mesh stands)
    rest: np.ndarray = field(default_factory=lambda: np.eye(3), repr=False)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) axis-aligned bounds in the object frame."""
        return np.asarray(self.mesh.bounds)

    @property
    def extents(self) -> np.ndarray:
        return self.bounds[1] - self.bounds[0]


@dataclass(frozen=True)
class Catalog:
    path: Path
    objects: dict[str, CatalogObject]

    def __getitem__(self, object_id: str) -> CatalogObject:
        try:
            return self.objects[object_id]
        except KeyError:
            raise KeyError(f"unknown object id {object_id!r}; known ids: {', '.join(self.ids)}") from None

    @property
    def ids(self) -> list[str]:
        return list(self.objects)

    def order_problem(self, ids: list[str]) -> str | None:
        """What is wrong with an order of catalog ids, in words; None if nothing is."""
        unknown = [i for i in ids if i not in self.objects]
        if unknown:
            return f"unknown object id(s) {', '.join(unknown)}; known ids: {', '.join(self.ids)}"
        repeated = [i for i, n in Counter(ids).items() if n > 1]
        if repeated:
            return (
                f"object id(s) {', '.join(repeated)} repeated in the order: each catalog id is one object "
                "(give copies ids of their own, as duck_1 and duck_2)"
            )
        return None

    def resolve(self, ids: list[str]) -> list[CatalogObject]:
        """Look up an order; unknown or repeated ids raise one KeyError naming them."""
        problem = self.order_problem(ids)
        if problem is not None:
            raise KeyError(problem)
        return [self.objects[i] for i in ids]


def load_catalog(path: str | Path, config: DensepackConfig | None = None) -> Catalog:
    """Read a catalog.yaml. `config` (default: `config/default.yaml`, the file the CLI reads
    when given none) sets the container its objects must fit, the gripper whose jaws grasp them
    and the spacing of their surface clouds: the catalog loaded here is the one that `densepack
    pack` with the same config plans with."""
    path = Path(path)
    config = config or load_config()
    o = config.objective
    # the planner keeps every pose wall_clearance from the walls, give or take its tolerance
    room = max(o.wall_clearance - o.feasible_tolerance, 0.0)
    rules = _Rules(
        config.container,
        FinRayGripper(config.gripper),
        config.geometry.cloud_spacing,
        o.cone_half_angle,
        room,
        config.sim.finger_friction,
    )
    try:
        raw = read_yaml(path, "catalog")
    except ValueError as err:
        raise CatalogError(str(err)) from None
    entries = raw.get("objects") if isinstance(raw, dict) else None
    if not isinstance(entries, list) or not entries:
        raise CatalogError(f"{path}: expected a top-level 'objects:' list with at least one entry")
    others = sorted(map(str, set(raw) - {"objects"}))
    if others:  # e.g. a grasp: block dedented out of its object would be dropped unseen
        raise CatalogError(
            f"{path}: unknown top-level key {', '.join(map(repr, others))}: a catalog holds only 'objects:' "
            "(is it indented under an object?)"
        )
    objects: dict[str, CatalogObject] = {}
    for n, item in enumerate(entries, start=1):
        name = item.get("id", f"#{n}") if isinstance(item, dict) else f"#{n}"
        where = f"{path}: object {name!r} (entry {n})"
        try:
            entry = ObjectEntry.model_validate(item)
        except ValidationError as err:
            detail = "; ".join(f"'{'.'.join(map(str, e['loc']))}': {e['msg']}" for e in err.errors())
            raise CatalogError(f"{where}: {detail}") from None
        if entry.id in objects:
            raise CatalogError(f"{where}: duplicate id {entry.id!r}")
        objects[entry.id] = _load_object(entry, path.parent, where, rules)
    return Catalog(path, objects)


@dataclass(frozen=True)
class _Rules:
    """What a catalog's objects are measured against (from the config)."""

    container: ContainerConfig  # they must fit in it, below its height limit
    hand: FinRayGripper  # whose jaws grasp them
    spacing: float  # of their surface clouds
    cone: float  # the approach cone their grasps are set down within
    wall_room: float  # metres a planned pose keeps from each wall
    pad_friction: float  # the pads' friction coefficient, which the object's multiplies (sim.finger_friction)


def _load_object(entry: ObjectEntry, root: Path, where: str, rules: _Rules) -> CatalogObject:
    mesh_path = (root / entry.mesh).resolve()
    if mesh_path.is_dir():
        raise CatalogError(f"{where}: mesh {mesh_path} is a directory, not a mesh file")
    if not mesh_path.is_file():
        raise CatalogError(f"{where}: mesh file not found: {mesh_path}")
    try:
        mesh = trimesh.load(mesh_path, force="mesh")
    except ModuleNotFoundError as err:  # trimesh reads some formats (STEP: cascadio) through extras
        raise CatalogError(
            f"{where}: cannot read mesh {mesh_path}: trimesh reads {mesh_path.suffix or 'such'} files only with an "
            f"optional package ({err}); export the mesh as STL, OBJ, PLY or GLB"
        ) from None
    except Exception as err:  # trimesh raises many types for unreadable files
        raise CatalogError(f"{where}: cannot read mesh {mesh_path}: {err}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise CatalogError(f"{where}: mesh {mesh_path} has no triangles")
    mesh = mesh.copy()
    mesh.apply_scale(entry.scale)
    if not mesh.is_winding_consistent:
        # some faces turned inward (a bad export or a hand-edited mesh): its volume, centre of
        # mass and the simulator's collision shape would all be wrong, silently
        mesh.fix_normals(multibody=True)
        warnings.warn(
            f"{where}: mesh's faces are wound inconsistently (some face inward); turned to face outward"
            + (f", volume {abs(mesh.volume) * 1e6:.1f} cm^3 after" if mesh.is_watertight else ""),
            CatalogWarning,
            stacklevel=2,
        )
    elif mesh.is_watertight and mesh.volume < 0:  # inside out as a whole: the same mesh turned
        mesh.invert()
    extents = np.asarray(mesh.extents)
    if mesh.area <= 0 or extents.min() < MIN_EXTENT:
        raise CatalogError(
            f"{where}: mesh {mesh_path} is flat or degenerate ({' x '.join(f'{e * 1000:.1f}' for e in extents)} mm "
            "after scale): an object needs a volume"
        )
    try:
        return _measured_object(entry, mesh_path, mesh, where, rules)
    except CatalogError as err:
        if entry.scale != 1.0 and extents.max() < SMALL_AFTER_SCALE:  # e.g. a centimetre mesh given 0.001
            raise CatalogError(
                f"{err} ({' x '.join(f'{e * 1000:.1f}' for e in extents)} mm after `scale: {entry.scale:g}`: "
                "is that the mesh's unit?)"
            ) from None
        raise
    except QhullError as err:  # a hull of points that span no volume (slivers the extent test missed)
        raise CatalogError(f"{where}: mesh {mesh_path} is degenerate: {str(err).splitlines()[0]}") from None


def _measured_object(
    entry: ObjectEntry, mesh_path: Path, mesh: trimesh.Trimesh, where: str, rules: _Rules
) -> CatalogObject:
    hand = rules.hand
    _check_fits(mesh, entry.scale, rules.container, rules.wall_room, where)
    bodies = int(mesh.body_count)
    if bodies > 1:
        warnings.warn(
            f"{where}: mesh has {bodies} separate bodies; they are planned and grasped as one rigid object",
            CatalogWarning,
            stacklevel=3,
        )
    watertight = bool(mesh.is_watertight)
    if watertight:
        volume = float(abs(mesh.volume))
    else:
        volume = _fallback_volume(mesh)
        warnings.warn(
            f"{where}: mesh is not watertight; volume {volume * 1e6:.1f} cm^3 estimated (patched, voxel fill or hull)",
            CatalogWarning,
            stacklevel=3,
        )
    cloud = sample_surface(mesh, rules.spacing)
    rest = np.eye(3)
    if entry.grasp is None:
        rest = rest_rotation(mesh, centre_of_mass(mesh, cloud))
        grasp = generate_grasp(mesh, cloud, hand, where, rest)
    else:
        if entry.grasp.width > hand.config.max_opening:
            raise CatalogError(
                f"{where}: grasp width {entry.grasp.width * 1000:.1f} mm exceeds the gripper's "
                f"opening {hand.config.max_opening * 1000:.1f} mm"
            )
        if np.abs(entry.grasp.rpy).max() > 2 * np.pi + 1e-6:
            raise CatalogError(
                f"{where}: grasp rpy {list(entry.grasp.rpy)} is beyond a turn: rpy is in radians, not degrees"
            )
        grasp = Grasp(xyz_rpy_to_matrix(entry.grasp.xyz, entry.grasp.rpy), entry.grasp.width, generated=False)
    _check_grasp(cloud, grasp, hand, where)
    _check_tips(cloud, grasp, hand, rules.cone, where)
    _check_stands(mesh, grasp, rules.container, rules.cone, where)
    _check_hold(entry, hand, rules.pad_friction, where)
    return CatalogObject(entry.id, mesh_path, mesh, entry.mass, entry.friction, grasp, volume, watertight, cloud, rest)


def _check_fits(mesh: trimesh.Trimesh, scale: float, container: ContainerConfig, wall_room: float, where: str) -> None:
    """The object's oriented box must fit the room the planner leaves it: the container less
    `wall_room` from each wall, below the height limit (a 300 mm rail fits the 304.8 mm container
    but no pose `wall_room` from both ends)."""
    W, D, _ = container.inner
    box = (W - 2 * wall_room, D - 2 * wall_room, container.height_limit)
    extents = np.sort(np.asarray(mesh.bounding_box_oriented.primitive.extents))
    if np.any(extents > np.sort(box) + 1e-9):
        room = (
            f" less the {wall_room * 1000:.0f} mm planned poses keep from each wall (objective.wall_clearance)"
            if wall_room > 0
            else ""
        )
        units = _unit_hint(extents, scale, box) if extents.max() > UNIT_SLIP * max(box) else ""
        raise CatalogError(
            f"{where}: object ({' x '.join(f'{e * 1000:.0f}' for e in extents)} mm) is larger than "
            f"the container{room}: {' x '.join(f'{b * 1000:.0f}' for b in box)} mm{units}"
        )


def _unit_hint(extents: np.ndarray, scale: float, box: tuple[float, float, float]) -> str:
    """For an object far larger than the container: the sizes it would have if its mesh were in
    one of the usual other units, those that fit (the user knows which is right)."""
    sizes = []
    for factor, unit in UNITS:
        scaled = extents / scale * factor  # from the mesh's own numbers: `scale` may be the slip
        if np.all(scaled <= np.sort(box) + 1e-9):
            mm = " x ".join(f"{e * 1000:.0f}" for e in scaled)
            sizes.append(f"`scale: {factor:g}` ({unit}) makes it {mm} mm")
    return f" (is the mesh in other units? {'; '.join(sizes)})" if sizes else ""


def _check_grasp(cloud: np.ndarray, grasp: Grasp, hand: FinRayGripper, where: str) -> None:
    """The jaws must close on the object: some of it lies between the fingers, and each pad meets
    its surface within GRASP_CONTACT_TOLERANCE (a TCP written in mm, a rotation in the wrong axis
    or a width wider than the object would hold nothing; one narrower puts the pads inside it)."""
    c = hand.config
    T = grasp.T_obj_tcp
    p = (cloud - T[:3, 3]) @ T[:3, :3]  # the cloud in the tcp frame
    half = grasp.width / 2
    span = (np.abs(p[:, 0]) <= c.finger_width / 2) & (p[:, 2] >= hand.finger_base_z) & (p[:, 2] <= hand.tip_z)
    between = span & (np.abs(p[:, 1]) <= half + GRASP_CONTACT_TOLERANCE)
    tcp = ", ".join(f"{v * 1000:.1f}" for v in T[:3, 3])
    if not between.any():
        raise CatalogError(
            f"{where}: the grasp closes on nothing: no part of the object lies between its fingers "
            f"(tcp at {tcp} mm in the object frame, width {grasp.width * 1000:.1f} mm; xyz in metres, rpy in radians)"
        )
    y = p[between, 1]
    for side, name in ((1, "+y"), (-1, "-y")):
        gap = half - float((side * y).max())
        if gap > GRASP_CONTACT_TOLERANCE:
            raise CatalogError(
                f"{where}: the grasp's {name} pad stands {gap * 1000:.1f} mm off the object: between the fingers "
                f"it is {np.ptp(y) * 1000:.1f} mm across, the grasp's width {grasp.width * 1000:.1f} mm"
            )
    # the object's surface crossing a finger: the finger would be in the object
    depth = np.abs(p[span, 1]) - half
    inside = (depth > GRASP_CONTACT_TOLERANCE) & (depth <= min(c.finger_tip_thickness, c.finger_base_thickness))
    if inside.any():
        raise CatalogError(
            f"{where}: the grasp's fingers would be inside the object: at width {grasp.width * 1000:.1f} mm its "
            f"surface crosses a finger {float(depth[inside].max()) * 1000:.1f} mm beyond the pad"
        )


def _check_tips(cloud: np.ndarray, grasp: Grasp, hand: FinRayGripper, cone: float, where: str) -> None:
    """The fingertips must end short of the object's far side along the set-down direction in some
    pose its grasp can set it down in (the approach within `cone` of straight down): past it, they
    would be in the surface it rests on, and every plan for it would be infeasible, with nothing
    to say why (a 5 mm cube held at its middle: 423 generations, optimizer-infeasible)."""
    c = hand.config
    T = grasp.T_obj_tcp
    p = (cloud - T[:3, 3]) @ T[:3, :3]  # the cloud in the tcp frame, z the approach
    half = grasp.width / 2
    x, y = np.meshgrid(
        [-c.finger_width / 2, c.finger_width / 2], [-half - c.finger_tip_thickness, half + c.finger_tip_thickness]
    )
    tips = np.stack([x.ravel(), y.ravel(), np.full(x.size, hand.tip_z)], axis=1)
    # down in the tcp frame: straight along the approach first, then tilted within the cone
    tilt, turn = (
        a.ravel()
        for a in np.meshgrid(np.linspace(0.0, cone, 4), np.linspace(0.0, 2 * np.pi, 12, endpoint=False), indexing="ij")
    )
    down = np.stack([np.sin(tilt) * np.cos(turn), np.sin(tilt) * np.sin(turn), np.cos(tilt)], axis=1)
    past = (tips @ down.T).max(axis=0) - (p @ down.T).max(axis=0)  # tips beyond the object, per direction
    if past.min() > TIP_TOLERANCE:
        raise CatalogError(
            f"{where}: the grasp's fingertips reach {past[0] * 1000:.1f} mm past the object's far side along the "
            f"approach, into the surface it is set down on (and past it in every tilt within "
            f"{np.degrees(cone):.0f} degrees): move the tcp back along the approach (up, for a grasp from the top) "
            f"by at least {past[0] * 1000:.1f} mm; the tips are {c.pad_offset * 1000:.0f} mm beyond the tcp "
            "(gripper.pad_offset)"
        )


def _check_hold(entry: ObjectEntry, hand: FinRayGripper, pad_friction: float, where: str) -> None:
    """Warn when the grasp's friction cannot carry the object's weight: the jaws squeeze it with
    `gripper.grasp_force` each, and friction holds at most that times both coefficients per pad."""
    force = hand.config.grasp_force
    hold = 2 * force * pad_friction * entry.friction
    weight = entry.mass * GRAVITY
    if weight > hold:
        warnings.warn(
            f"{where}: it weighs {weight:.1f} N, more than the {hold:.1f} N its grasp holds (2 pads x "
            f"gripper.grasp_force {force:g} N x pad friction {pad_friction:g} (sim.finger_friction) x its friction "
            f"{entry.friction:g}): it slips out of the jaws in the simulator; a real hand needs more grip",
            CatalogWarning,
            stacklevel=4,
        )


def _check_stands(mesh: trimesh.Trimesh, grasp: Grasp, container: ContainerConfig, cone: float, where: str) -> None:
    """The object must stand below the container's height limit in some pose its grasp can set
    it down in: the approach within `cone` of straight down, any turn about it (the sorted
    box test above would let a rod lie on its side, which a top-down grasp cannot)."""
    hull = np.asarray(mesh.convex_hull.vertices)
    approach = grasp.T_obj_tcp[:3, 2]
    down = Rotation.align_vectors([[0.0, 0.0, -1.0]], [approach])[0]
    turns = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    t, p = (a.ravel() for a in np.meshgrid(np.linspace(0.0, cone, 4), turns, indexing="ij"))
    tilts = Rotation.from_rotvec(t[:, None] * np.stack([np.cos(p), np.sin(p), np.zeros_like(p)], -1))
    spins = Rotation.from_rotvec(turns[:, None] * approach)
    # every tilt after every turn, all at once: only the rows giving world z are needed
    z_rows = np.stack([(tilt * down * spins).as_matrix()[:, 2, :] for tilt in tilts]).reshape(-1, 3)
    lowest = float(np.ptp(hull @ z_rows.T, axis=0).min())
    # the poses are sampled (4 tilts x 12 directions x 12 turns): the true least height may lie a
    # little lower, and an object that barely stands is the planner's to place, not this check's
    if lowest > container.height_limit + STAND_TOLERANCE:
        raise CatalogError(
            f"{where}: object stands {lowest * 1000:.0f} mm tall at the least in the poses its grasp can set it "
            f"down in (approach within {np.degrees(cone):.0f} degrees of vertical), above the container's "
            f"height limit of {container.height_limit * 1000:.0f} mm"
        )


def _fallback_volume(mesh: trimesh.Trimesh) -> float:
    """Volume of an open mesh: patch small holes and measure, else fill voxels, else the hull."""
    patched = mesh.copy()
    patched.fill_holes()
    if patched.is_watertight:
        return float(abs(patched.volume))
    pitch = max(float(mesh.extents.max()) / 48, 1e-4)
    try:
        volume = float(mesh.voxelized(pitch).fill().points.shape[0]) * pitch**3
    except Exception:  # voxelisation of degenerate meshes can fail in many ways
        volume = 0.0
    hull = float(mesh.convex_hull.volume)
    # a leaking fill only marks the shell: fall back to the hull then
    return volume if volume > 0.3 * hull else hull


def centre_of_mass(mesh: trimesh.Trimesh, cloud: np.ndarray) -> np.ndarray:
    """(3,) the mesh's centre of mass, or its surface samples' mean where it is not watertight."""
    return np.asarray(mesh.center_mass if mesh.is_watertight else cloud.mean(axis=0), dtype=float)


def rest_rotation(mesh: trimesh.Trimesh, com: np.ndarray) -> np.ndarray:
    """(3, 3) rotation from the mesh frame to the stable resting pose nearest it: the identity
    when the mesh frame stands (the centre of mass `com` over the hull of its lowest points, which
    span an area), else the least tilt onto one of trimesh's stable poses. The YCB banana's frame
    lies flat on its arc, its centre of mass 1.1 mm outside it: it rolls 12 deg when let go."""
    hull = np.asarray(mesh.convex_hull.vertices)
    low = hull[hull[:, 2] <= hull[:, 2].min() + REST_CONTACT, :2]
    if _inside_hull(com[:2], low):
        return np.eye(3)
    # trimesh draws the centre of mass again until it lies inside the hull: never, for one outside
    if not _inside_hull(com, hull):
        return np.eye(3)
    transforms, _ = mesh.compute_stable_poses(center_mass=com, n_samples=1)
    if not len(transforms):
        return np.eye(3)
    ups = np.asarray(transforms)[:, 2, :3]  # world up in the mesh frame, per stable pose
    up = ups[int(np.argmax(ups[:, 2]))]
    return np.asarray(Rotation.align_vectors([[0.0, 0.0, 1.0]], [up])[0].as_matrix())


def _inside_hull(point: np.ndarray, points: np.ndarray) -> bool:
    """Whether `point` (D,) lies in the convex hull of `points` (N, D); False when they span no
    volume (in 2-D, no area: a cube on its corner, a cone on its tip)."""
    if len(points) <= point.shape[0]:
        return False
    try:
        return bool(Delaunay(points).find_simplex(point) >= 0)
    except QhullError:
        return False


def generate_grasp(
    mesh: trimesh.Trimesh, cloud: np.ndarray, hand: FinRayGripper, where: str, rest: np.ndarray
) -> Grasp:
    """A top-down antipodal grasp through the centroid, across the narrowest horizontal extent,
    of the object as it rests (`rest`, from `rest_rotation`): set down with the approach
    vertical, it stays.

    The fingers span from the palm to the tips; the jaw width is the object's extent along the
    jaw axis over that whole span, within the finger's width of the grasp line.
    """
    if not np.array_equal(rest, np.eye(3)):
        T_rest = pose_matrix(rest, np.zeros(3))
        rested = mesh.copy().apply_transform(T_rest)
        grasp = top_down_grasp(rested, cloud @ rest.T, hand, where)
        return Grasp(np.linalg.inv(T_rest) @ grasp.T_obj_tcp, grasp.width, generated=True)
    return top_down_grasp(mesh, cloud, hand, where)


def top_down_grasp(mesh: trimesh.Trimesh, cloud: np.ndarray, hand: FinRayGripper, where: str) -> Grasp:
    """`generate_grasp` in the frame the mesh is given in."""
    c = hand.config
    center = centre_of_mass(mesh, cloud)
    zmin, zmax = cloud[:, 2].min(), cloud[:, 2].max()
    reach = c.finger_length - c.pad_offset  # tcp to palm face
    z_tcp = float(np.clip(center[2], zmax - reach + 0.005, zmax - 0.005))
    z_tcp = max(z_tcp, zmin + c.pad_offset + TIP_CLEARANCE)
    band = cloud[(cloud[:, 2] > z_tcp - c.pad_offset - 0.003) & (cloud[:, 2] < z_tcp + reach)]
    best: tuple[float, float, float] | None = None
    for yaw in np.linspace(0.0, np.pi, 90, endpoint=False):
        d = np.array([np.cos(yaw), np.sin(yaw)])
        perp = np.array([-d[1], d[0]])
        rel = band[:, :2] - center[:2]
        sel = np.abs(rel @ perp) <= c.finger_width / 2
        if sel.sum() < 3:
            continue
        proj = rel[sel] @ d
        width = float(proj.max() - proj.min())
        if width <= c.max_opening and (best is None or width < best[0] - 1e-6):
            best = (width, float(yaw), float((proj.max() + proj.min()) / 2))
    if best is None:
        height = zmax - zmin
        if len(band) < 3:
            raise CatalogError(
                f"{where}: no top-down grasp: the object is {height * 1000:.1f} mm tall, and generated grasps keep "
                f"the fingertips {TIP_CLEARANCE * 1000:.0f} mm above its lowest point (to clear the surface it is "
                "set down on); give a grasp in the catalog"
            )
        extent = np.ptp(cloud[:, :2], axis=0).min()
        raise CatalogError(
            f"{where}: no top-down grasp: the narrowest horizontal extent ({extent * 1000:.1f} mm) "
            f"exceeds the gripper's opening {c.max_opening * 1000:.1f} mm; give a grasp in the catalog"
        )
    width, yaw, mid = best
    y_axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    z_axis = np.array([0.0, 0.0, -1.0])
    x_axis = np.cross(y_axis, z_axis)
    position = np.array([center[0], center[1], z_tcp]) + mid * y_axis
    return Grasp(pose_matrix(np.stack([x_axis, y_axis, z_axis], axis=1), position), width, generated=True)


def catalog_summary(catalog: Catalog) -> list[dict[str, Any]]:
    """One row per object for `densepack catalog show`."""
    rows = []
    for obj in catalog.objects.values():
        t = obj.grasp.T_obj_tcp[:3, 3]
        rows.append(
            {
                "id": obj.id,
                "extents_mm": [round(float(e) * 1000, 1) for e in obj.extents],
                "volume_cm3": round(obj.volume * 1e6, 1),
                "mass_kg": obj.mass,
                "friction": obj.friction,
                "grasp": "generated" if obj.grasp.generated else "given",
                "grasp_xyz_mm": [round(float(v) * 1000, 1) for v in t],
                # the approach off the mesh's -z: a grasp generated as the part rests (`rest_rotation`)
                "grasp_tilt_deg": round(float(np.degrees(tilt_from_down(obj.grasp.T_obj_tcp[:3, 2]))), 1),
                "jaw_width_mm": round(obj.grasp.width * 1000, 1),
                "watertight": obj.watertight,
            }
        )
    return rows
