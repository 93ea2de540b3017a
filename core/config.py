"""Configuration schema: the one source of truth for every tunable value.

`config/default.yaml` holds the defaults; `load_config(path)` validates a YAML file into a
frozen `DensepackConfig` and raises `ConfigError` naming the offending key.
"""

from __future__ import annotations

import copy
import difflib
import math
import re
from collections.abc import Callable
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator

from core.perception.calibration import marker_dictionary  # the marker a config names must be one OpenCV has

DEFAULT_CONFIG_PATH = Path(__file__).resolve().parents[1] / "config" / "default.yaml"

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Count = Annotated[int, Field(ge=1)]


def _bare(annotation: Any) -> Any:
    """The type inside Annotated[...] (pydantic strips it from a field's own type only)."""
    return get_args(annotation)[0] if get_origin(annotation) is Annotated else annotation


def _scalars(annotation: Any) -> set[Any]:
    """The types a field's annotation allows, through X | None and Annotated."""
    annotation = _bare(annotation)
    if get_origin(annotation) in (Union, UnionType):
        return {_bare(a) for a in get_args(annotation) if a is not type(None)}
    return {annotation}


def _lax(value: Any, kinds: set[Any]) -> str | None:
    """What is wrong with `value` for a field of those kinds, where pydantic's lax mode would read
    it as something else (`true` as 1, "0.1" as 0.1, "no" as false); None when nothing is."""
    if kinds <= {int, float} and isinstance(value, bool | str):
        return "a number, unquoted (YAML reads true, false, yes and no as booleans)"
    if kinds == {bool} and not isinstance(value, bool):
        return "true or false, unquoted"
    return None


class _Model(BaseModel):
    # inf and nan are never a setting: `.inf` for a cell size crashed deep in the planner
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _as_written(cls, value: Any, info: ValidationInfo) -> Any:
        # a catalog refuses `restarts: true` and a quoted number, and so does a config now: lax
        # mode read `true` as 1 and `stability_required: "no"` as false, silently
        assert info.field_name is not None  # a field's validator
        annotation = cls.model_fields[info.field_name].annotation
        if get_origin(annotation) is tuple and isinstance(value, list | tuple):
            kinds = {_bare(a) for a in get_args(annotation) if a is not Ellipsis}
            wrong = next(filter(None, (_lax(v, kinds) for v in value)), None)
        else:
            wrong = _lax(value, _scalars(annotation))
        if wrong:
            raise ValueError(f"should be {wrong}")
        return value


class _UniqueKeyLoader(yaml.SafeLoader):
    """YAML whose mappings refuse a repeated key (PyYAML keeps the last one silently: a second
    `cma:` block would drop the first's settings) and a key YAML reads as a boolean (`on:` became
    True, reported as the key '1')."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if isinstance(key, bool):
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {key_node.value!r} reads as {str(key).lower()}: quote it", key_node.start_mark
                )
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"repeated key {key!r}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


# YAML 1.1 (PyYAML) reads 5e-2 and 1.0e3 as strings (its floats need a dot and a signed
# exponent): a strict number field then refused what is visibly a number. YAML 1.2's float forms
# are added (quoted strings stay strings)
_UniqueKeyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def read_yaml(path: Path, what: str) -> Any:
    """A YAML file's data; a ValueError names the file and what is wrong with it (`what`: the
    kind of file, for the message)."""
    try:
        return yaml.load(path.read_text(), Loader=_UniqueKeyLoader)  # a SafeLoader
    except FileNotFoundError:
        raise ValueError(f"{what} file not found: {path}") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a directory, not a {what} file") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file (a {what} is YAML)") from None
    except OSError as err:
        raise ValueError(f"{path}: cannot read it ({err.strerror or err})") from None
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: not valid YAML: {err}") from None


#: metres: no container side or height limit is longer (the Panda reaches 0.855 m); a longer one
#: is a length in millimetres (152.4 for 0.1524 asked for a 346 GiB heightmap)
LONGEST_SIDE = 1.0


class ContainerConfig(_Model):
    #: inner size (x, y, z), metres; the workspace origin is the inner corner
    inner: tuple[Positive, Positive, Positive] = (0.1524, 0.3048, 0.1016)
    #: objects must lie below this height (metres) to count as placed (the vase height)
    height_limit: Positive = 0.105

    @field_validator("inner", "height_limit")
    @classmethod
    def _in_metres(cls, value: Any) -> Any:
        for side in value if isinstance(value, tuple) else (value,):
            if side > LONGEST_SIDE:
                raise ValueError(f"{side:g} m is longer than the arm can reach: lengths are in metres")
        return value


class HeightmapConfig(_Model):
    #: heightmap cell size, metres
    cell: Positive = 0.005
    #: "paper": Eq. zground; "per_cell": lowest z that clears every cell under the object
    grounding: Literal["paper", "per_cell"] = "paper"


class GeometryConfig(_Model):
    #: mean spacing of sampled surface clouds, metres
    cloud_spacing: Positive = 0.004
    #: maximum points in a sphere-tree leaf
    leaf_size: Annotated[int, Field(ge=2)] = 10
    #: object leaf radii shrink by this (metres) so touching surfaces do not collide
    contact_skin: NonNegative = 0.003
    #: gripper leaf radii grow by this (metres): clearance the gripper keeps
    gripper_clearance: NonNegative = 0.002
    #: distance-field grid spacing, metres
    field_cell: Positive = 0.0025
    #: the object goes in straight down: no part of it may end below something of C_k within
    #: `insertion_clearance` (metres) beside it, read on a heightmap of this cell (metres) ...
    insertion_check: bool = True
    insertion_cell: Positive = 0.001
    insertion_clearance: NonNegative = 0.0015
    #: ... by more than this (metres): a resting object's underside reads its support's slope
    insertion_tolerance: NonNegative = 0.001


class Weights(_Model):
    volume: NonNegative = 2.0
    centroid: NonNegative = 2.0
    packing_gap: NonNegative = 2.0
    height_max: NonNegative = 10.0
    height_centroid: NonNegative = 5.0
    frontier: NonNegative = 10.0
    collision: NonNegative = 50.0
    bounds: NonNegative = 50.0
    orientation_cone: NonNegative = 50.0
    orientation_tilt: NonNegative = 4.0
    #: not in the paper: centroid outside the support region (see objective.stability_*)
    stability: NonNegative = 50.0


class ObjectiveConfig(_Model):
    #: planned poses keep this far (metres) from the container walls, so perception and grasp
    #: drift do not jam the object on the rim; the push closes the gap afterwards
    wall_clearance: NonNegative = 0.005
    weights: Weights = Weights()
    #: frontier term active only while floor occupancy is below this fraction
    frontier_gate: Annotated[float, Field(gt=0, le=1)] = 0.70
    #: hard-cone half angle on the gripper approach axis, radians
    cone_half_angle: Annotated[float, Field(gt=0, lt=3.1416)] = 0.7853981633974483
    #: metres of summed penetration/overflow that score 1.0 before weighting
    feasibility_unit: Positive = 0.001
    #: stability (beyond the paper): support points within this of the heightmap below them carry
    #: the object; along each of 8 directions one must reach this far beyond the centroid (the
    #: octagon around their hull, see objective.support_shortfall); `stability_required`
    #: makes it a hard rule like collision and bounds
    stability_contact: Positive = 0.002
    stability_margin: NonNegative = 0.005
    stability_required: bool = True
    #: which points of the object may carry it: the hull vertices, or surface samples beside
    #: them (which see a contact inside a face, see PlanningBody.support_points, but in pybullet
    #: accepted more L's on a duck's back that then tipped)
    stability_support: Literal["hull", "surface"] = "hull"
    #: when no pose passes the stability rule, plan once more without it (the paper's objective)
    #: rather than leave the object out: late objects in a full container often have only
    #: poses whose heightmap support is misjudged (5 mm cells, hovering at the Eq. zground height)
    stability_fallback: bool = True
    #: container leaf centres sampled for the packing-gap term
    packing_gap_samples: Annotated[int, Field(ge=1)] = 64
    #: metres: a pose is feasible when no leaf penetrates or overflows more than this
    feasible_tolerance: NonNegative = 0.001


class CMAConfig(_Model):
    population: Annotated[int, Field(ge=4)] = 128
    max_generations: Annotated[int, Field(ge=1)] = 200
    #: initial step size in the normalised search space (restarts from random means)
    sigma0: Positive = 1.0
    #: where the restarts begin. scan: at the best distinct upright poses of one batched scan of
    #: the objective over an x, y, yaw grid; random: at random means with sigma0 (the paper)
    start: Literal["scan", "random"] = "scan"
    #: the scan's grid points in x, y and yaw
    scan_grid: tuple[Count, Count, Count] = (12, 24, 8)
    #: initial step size of a restart begun from the scan
    scan_sigma0: Positive = 0.3
    #: generations without improvement before a restart stops
    patience: Annotated[int, Field(ge=1)] = 50
    restarts: Annotated[int, Field(ge=1)] = 3
    #: improvements smaller than this do not reset patience
    improvement_tol: NonNegative = 1e-2
    #: stop a restart once the median of its population scores within this of its best (0: off)
    tol_fun: NonNegative = 1e-3
    #: extra rounds of `restarts` instances, fresh seeds, when a round finds nothing feasible
    infeasible_retries: Annotated[int, Field(ge=0)] = 1
    #: the default episode seed (`pack --seed`, the console's base seed): object k of an episode
    #: plans with seed * 1000 + k
    seed: Annotated[int, Field(ge=0)] = 0
    #: torch device of the batched objective (planner, push, scene fields)
    device: Literal["cpu", "cuda"] = "cpu"

    @field_validator("device")
    @classmethod
    def _device_present(cls, device: str) -> str:
        """'cuda' where torch cannot reach a GPU fails here, by its key, not in the first search."""
        if device == "cuda":
            import torch  # imported only for this check: loading a CPU config stays light

            if not torch.backends.cuda.is_built():
                release = torch.__version__.split("+")[0]
                raise ValueError(
                    f"'cuda' requested, but this torch ({torch.__version__}) is built without CUDA: "
                    f"install a CUDA build of torch {release}, or set cpu"
                )
            if not torch.cuda.is_available():
                raise ValueError(
                    "'cuda' requested, but torch sees no CUDA device (driver, CUDA_VISIBLE_DEVICES): set cpu"
                )
        return device


class LookaheadConfig(_Model):
    """Beyond the paper (`core.lookahead`): the CMA-ES plan is chosen among the search's best
    distinct feasible poses by a heightmap-only greedy fill of the objects still to come."""

    #: how many of the coming objects the fill places (0: off, the paper's greedy choice)
    objects: Annotated[int, Field(ge=0)] = 2
    #: distinct feasible poses compared, the search's best first
    candidates: Annotated[int, Field(ge=2)] = 6
    #: the fill's xy step, metres, and its yaws over one turn (HM_Low's grid)
    cell: Positive = 0.010
    yaws: Count = 8


class HMGrid(_Model):
    #: xy step, metres
    cell: Positive
    #: number of yaw angles, evenly spaced over 2 pi
    yaws: Annotated[int, Field(ge=1)]


class HMConfig(_Model):
    low: HMGrid = HMGrid(cell=0.010, yaws=8)
    high: HMGrid = HMGrid(cell=0.005, yaws=16)
    #: bottom-left tie-break weight per cell of travel
    tie_break: NonNegative = 0.01
    #: candidates per batch in the composite-body hard filter
    filter_batch: Annotated[int, Field(ge=1)] = 512


class PushConfig(_Model):
    enabled: bool = True
    #: geometric push resolution, metres
    step: Positive = 0.001
    #: longest push, metres
    max_distance: Positive = 0.30
    #: metres: closer than this to the origin wall counts as touching it
    wall_touch: NonNegative = 0.003
    #: metres: corridor cells higher than this behind the object count as occupied
    corridor_height: NonNegative = 0.010
    #: the push starts from the released object's perceived pose rather than the plan corrected
    #: by the contact height, so release drift does not turn into shoving a neighbour
    perceive_released: bool = True


class GripperConfig(_Model):
    """Parametric fin-ray parallel-jaw gripper on a Panda hand (see core/gripper.py)."""

    #: palm (hand body) size along tcp x (depth), y (jaw axis), z (height), metres
    palm: tuple[Positive, Positive, Positive] = (0.063, 0.204, 0.065)
    #: finger length from palm face to fingertip, metres
    finger_length: Positive = 0.105
    #: finger width along tcp x, metres
    finger_width: Positive = 0.022
    #: fin-ray wedge thickness (along the jaw axis) at the palm and at the tip, metres
    finger_base_thickness: Positive = 0.018
    finger_tip_thickness: Positive = 0.006
    #: the tcp (pad centre) lies this far above the fingertip, metres
    pad_offset: Positive = 0.018
    #: jaw opening limits, metres (distance between the finger pads)
    max_opening: Positive = 0.080
    #: grasp force used by the simulator and real gripper, newtons
    grasp_force: Positive = 40.0


class StationLayout(_Model):
    """Where things stand on the table, in `base` (metres); ws axes are parallel to base."""

    #: base-frame position of the workspace origin (the container's inner floor corner)
    ws_origin: tuple[float, float, float] = (0.40, -0.1524, 0.005)
    #: staging area centre (x, y) in base and its half-size (x, y) for random staging positions
    staging_center: tuple[float, float] = (0.45, 0.38)
    staging_half_size: tuple[NonNegative, NonNegative] = (0.03, 0.03)
    #: container wall and floor thickness, metres
    wall_thickness: Positive = 0.006


class SimCameraConfig(_Model):
    """A simulated RealSense-like RGB-D camera: pinhole intrinsics, where it truly stands, and its
    stereo depth noise (error grows with depth squared: sigma_z = z^2 * subpixel / (fx * baseline))."""

    name: str
    model: str = "D415"
    width: Annotated[int, Field(ge=16)] = 848
    height: Annotated[int, Field(ge=16)] = 480
    fx: Positive = 616.0
    fy: Positive = 616.0
    cx: float = 424.0
    cy: float = 240.0
    #: true optical centre and the point it looks at, in base (the calibration must find them)
    position: tuple[float, float, float] = (0.95, -0.30, 0.65)
    target: tuple[float, float, float] = (0.47, 0.13, 0.0)
    #: stereo baseline (m) and disparity noise (pixels RMS)
    baseline: Positive = 0.055
    subpixel: Positive = 0.08
    #: valid depth range, metres; outside it the camera returns no depth (0)
    min_depth: Positive = 0.3
    max_depth: Positive = 3.0
    #: pixels next to a depth step larger than this (m) lose their return with `edge_hole_rate`
    edge_step: Positive = 0.01
    edge_hole_rate: Annotated[float, Field(ge=0, le=1)] = 0.5
    #: of those pixels next to a step, this fraction returns a depth mixed between the two sides
    #: (a flying pixel, the same at every capture of a still scene) rather than a hole; a real
    #: D4xx has them, and the perception settles them (perception.flying_pixel_step)
    flying_pixel_rate: Annotated[float, Field(ge=0, le=1)] = 0.0
    #: random loss of returns anywhere
    dropout_rate: Annotated[float, Field(ge=0, le=1)] = 0.003
    #: colour noise, grey levels RMS
    color_noise: NonNegative = 2.0


# on the far side of the table from the robot, left and right, so the arm at home hides nothing
D415 = SimCameraConfig(name="d415", model="D415", position=(0.95, -0.30, 0.65), target=(0.47, 0.13, 0.0))
D455 = SimCameraConfig(
    name="d455",
    model="D455",
    fx=426.0,
    fy=426.0,
    baseline=0.095,
    position=(0.95, 0.60, 0.65),
    target=(0.47, 0.13, 0.0),
)


class SimConfig(_Model):
    """The pybullet station (robot/sim)."""

    #: physics step, seconds
    time_step: Positive = 1.0 / 240.0
    solver_iterations: Annotated[int, Field(ge=1)] = 50
    #: objects whose squared speed (m^2/s^2 plus rad^2/s^2) stays below this for Bullet's 2 s
    #: sleep until something touches them or they are moved; 0 (default): never. At 0.005 a
    #: packed container at rest steps in a quarter of the time and a placement executes in 22 %
    #: less time, but settling slower than 7 cm/s freezes too: oracle seeds 0-9 went from 9/10 to
    #: 6/10 end to end (README "The physics station"). Resting parts jitter up to 1.1e-3 (a
    #: support under an L), so at 1e-3 they never slept
    sleep_threshold: NonNegative = 0.0
    #: open a pybullet GUI window instead of running headless
    gui: bool = False
    #: lateral friction of the fin-ray pads (pybullet multiplies it with the object's)
    finger_friction: Positive = 1.5
    #: torsional friction of the pads (pybullet spinning friction): a fin-ray finger wraps the
    #: object, so a held object does not swing about the jaw axis
    finger_spinning_friction: NonNegative = 0.05
    #: wrist F/T sample rate (Hz), a whole number of physics steps per sample (120 Hz: every
    #: 2nd step at 240 Hz), and white noise standard deviation (N, N m)
    ft_rate: Positive = 120.0
    ft_force_noise: NonNegative = 0.05
    ft_torque_noise: NonNegative = 0.003
    #: oracle perception: noise on the staged object's pose (metres, radians of yaw)
    perception_position_noise: NonNegative = 0.001
    perception_yaw_noise: NonNegative = 0.005
    #: the simulator's cache (convex parts, visuals, URDF, marker); null = ~/.cache/densepack
    cache_dir: str | None = None
    #: objects whose volume is below this fraction of their convex hull are decomposed (CoACD)
    convex_ratio: Annotated[float, Field(gt=0, le=1)] = 0.92
    #: CoACD's concavity threshold: lower gives more, tighter parts (0.05: the printed duck in 8
    #: parts within 2.6 mm of its mesh; 0.02: 29 parts, 1 mm, three times the time)
    decomposition_threshold: Annotated[float, Field(gt=0, le=1)] = 0.05
    #: two RGB-D cameras on opposite sides of the workspace
    cameras: tuple[SimCameraConfig, ...] = (D415, D455)

    @model_validator(mode="after")
    def _samples_on_steps(self) -> SimConfig:
        # the sensor samples on physics steps: 100 Hz at 240 Hz would stream at 120 Hz
        steps = 1.0 / (self.ft_rate * self.time_step)
        if steps < 1 - 1e-6 or abs(steps - round(steps)) > 1e-6:
            whole = sorted({1.0 / (n * self.time_step) for n in (max(int(steps), 1), int(steps) + 1)})
            raise ValueError(
                f"sim.ft_rate {self.ft_rate:g} Hz is not a whole number of physics steps of "
                f"{self.time_step:.6g} s ({steps:.3g} steps); use {' or '.join(f'{r:g}' for r in whole)} Hz, "
                "or change sim.time_step"
            )
        return self


class ExecutionConfig(_Model):
    """The execution skills (robot/skills), shared by sim and real drivers."""

    #: Cartesian speeds, m/s
    transport_speed: Positive = 0.30
    approach_speed: Positive = 0.05
    descent_speed: Positive = 0.02
    push_speed: Positive = 0.015
    #: tcp yaw (base, rad) at the middle of the wrist joint's range; the symmetric hand is turned
    #: by pi when that keeps the wrist nearer it (Panda: joint 7 at 0)
    neutral_yaw: float = 0.7853981633974483
    #: free-space (joint) moves run at this fraction of the joint velocity limits
    joint_speed: Annotated[float, Field(gt=0, le=1)] = 0.35
    #: travel height of the fingertips above the workspace floor, metres
    transport_height: Positive = 0.20
    #: pre-grasp and pre-descent stand-off above the goal, metres
    approach_offset: Positive = 0.04
    lift_height: Positive = 0.12
    #: samples averaged for the wrench baseline before a guarded motion
    baseline_samples: Annotated[int, Field(ge=1)] = 10
    #: stop the descent when the z force changes by more than this, newtons
    descent_force_threshold: Positive = 3.0
    #: a force change beyond this while carrying the object is an unexpected contact, newtons
    collision_force_threshold: Positive = 8.0
    #: m/s^2: the carry guard allows for the held part's own inertia, its mass times this, over
    #: collision_force_threshold. The simulator's carries peak at 4.4-4.5 m/s^2 (a 2 kg cube read
    #: 9.0 N with nothing touching, and a 2.9 kg one tripped the 8 N guard); a real arm's depend
    #: on hardware.panda.dynamics_factor: measure them carrying your heaviest part
    carry_acceleration: NonNegative = 5.0
    #: the descent continues at most this far below the planned height, metres
    descent_overshoot: Positive = 0.015
    #: a descent that stops more than this above the planned height is an insertion abort, metres
    insertion_abort_margin: Positive = 0.015
    #: extra jaw opening at release, metres
    release_opening: NonNegative = 0.004
    #: stop a push when the horizontal force changes by more than this, newtons
    push_force_threshold: Positive = 3.0
    #: a push goes at most this far past where C_k says the object touches something, metres
    push_overshoot: NonNegative = 0.003
    #: fingertip gap to the object's side before a push, metres
    push_standoff: Positive = 0.006
    #: push contact height as a fraction of the object's height (low pushes, high tips)
    push_height_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.3
    #: a placed object that moves or tilts more than this is disturbed (metres, radians); a released
    #: object that comes to rest turned over from its planned orientation by more than the angle
    #: fell over (Placement.fell_over: recorded, not a failure, as the paper counts end to end)
    disturbance_distance: Positive = 0.010
    disturbance_angle: Positive = 0.17453292519943295
    #: object z must rise at least this fraction of the lift for the grasp to count as holding
    hold_fraction: Annotated[float, Field(gt=0, le=1)] = 0.8


class MarkerConfig(_Model):
    """The ArUco marker fixed on the table: the calibration target of every camera."""

    dictionary: str = "DICT_4X4_50"
    id: Annotated[int, Field(ge=0)] = 7
    #: side of the black square, metres
    length: Positive = 0.16
    #: marker centre (base; z is the printed sheet's surface) and its yaw about base z
    position: tuple[float, float, float] = (0.72, 0.13, 0.0005)
    yaw: float = 0.0

    @field_validator("dictionary")
    @classmethod
    def _a_dictionary_opencv_knows(cls, name: str) -> str:
        marker_dictionary(name)
        return name

    @model_validator(mode="after")
    def _an_id_the_dictionary_holds(self) -> MarkerConfig:
        size = marker_dictionary(self.dictionary).bytesList.shape[0]
        if self.id >= size:
            raise ValueError(f"id {self.id} is not in {self.dictionary}, which holds ids 0-{size - 1}")
        return self


class PerceptionConfig(_Model):
    """The perception pipeline (core/perception), shared by simulated and real cameras."""

    #: "cameras": the RGB-D pipeline; "oracle": the simulator's ground truth plus noise (sim only)
    source: Literal["cameras", "oracle"] = "cameras"
    marker: MarkerConfig = MarkerConfig()
    #: frames per camera averaged for calibration and for each perceive step
    calibration_captures: Annotated[int, Field(ge=1)] = 10
    #: after the marker, each camera is turned about it until the table its depth shows is level
    level_on_table: bool = True
    #: a calibrated camera is taken to have moved on its mount (a fault, recalibrated on resume)
    #: when the table its depth shows is tilted more than this (degrees) or shifted more than this
    #: (m) from where calibration saw it; 0 turns the check off
    moved_tilt: NonNegative = 0.3
    moved_shift: NonNegative = 0.003
    captures: Annotated[int, Field(ge=1)] = 10
    #: a pixel keeps its depth when at least this fraction of the captures returned one
    min_valid_fraction: Annotated[float, Field(gt=0, le=1)] = 0.5
    #: a camera whose averaged depth covers less than this fraction of its pixels is faulted
    min_depth_coverage: Annotated[float, Field(ge=0, le=1)] = 0.2
    #: a pixel with no neighbour this close in depth (m) on either side along some image direction
    #: is a flying pixel (mixed across an edge, in mid-air): it takes the depth of a nearer surface
    #: beside it or goes (core/perception/clouds.settle_flying_pixels); 0 (the default) keeps every
    #: pixel as read: settling still lowers an edge-on curved part's silhouette a column in a test
    flying_pixel_step: NonNegative = 0.0
    #: merged clouds are voxel-downsampled to this, metres
    voxel: Positive = 0.002
    #: table plane: RANSAC inlier distance (m) and iterations; points this close above it go too
    plane_distance: Positive = 0.004
    plane_iterations: Annotated[int, Field(ge=10)] = 300
    #: C_k's unseen sides are filled in down to the lower neighbouring column (or the floor), on
    #: a grid of this cell (m): what the cameras cannot see is taken as occupied, as the heightmap does
    fill_sides: bool = True
    fill_cell: Positive = 0.004
    #: columns of the container neither camera sees at all (a low object behind the wall that
    #: faces them) take the placed objects' model surfaces, each re-located at every step
    remember_placed: bool = True
    #: container crop: this far inside the walls and above the floor, metres
    container_inset: NonNegative = 0.003
    container_floor_clearance: NonNegative = 0.003
    #: staging crop: the staging area grown by this on each side, metres
    staging_margin: NonNegative = 0.11
    #: DBSCAN neighbourhood (m) and core-point count for the staging clusters
    dbscan_eps: Positive = 0.008
    dbscan_min_points: Annotated[int, Field(ge=1)] = 10
    #: clusters with fewer points are noise, not objects
    min_cluster_points: Annotated[int, Field(ge=1)] = 150
    #: a second object-sized cluster in the staging area is a second object ("staging crowded",
    #: not the largest identified and the other ignored) when it has at least this fraction of the
    #: largest's points, or lies further than crowded_gap (m) from it; nearer and smaller, it is a
    #: piece the depth holes cut off the one object (a mug's handle: 18 % of its body, 9 mm off)
    crowded_fraction: Annotated[float, Field(gt=0, le=1)] = 0.25
    crowded_gap: Positive = 0.03
    #: identification: initial yaws per catalog object, ICP correspondence distance and iterations
    icp_yaws: Annotated[int, Field(ge=1)] = 12
    icp_max_distance: Positive = 0.015
    icp_iterations: Annotated[int, Field(ge=1)] = 40
    #: model surface samples spacing for matching, metres
    model_spacing: Positive = 0.002
    #: best Chamfer (m, symmetric mean) above this: "unrecognised object"
    unrecognised_chamfer: Positive = 0.004
    #: an unrecognised staged object spanning more than its best match by over this (m) is two
    #: objects touching ("objects touching"; one object spans at most its own shape: -5 to +1 mm
    #: over 15 shapes)
    touching_margin: Positive = 0.01
    #: CPU threads open3d may use (process-wide; 0 = all). Its TBB reductions sum in a different
    #: order on every run, so with more than one thread ICP poses, and the episodes planned on
    #: them, differ from run to run; 1 makes every run of a seed bit-identical
    threads: Annotated[int, Field(ge=0)] = 1


class NetFTConfig(_Model):
    """An ATI Net F/T box on the wrist (robot/real/netft.py)."""

    #: the box's address; no default: it lives in the station's config file (config/panda.yaml)
    host: str | None = None
    port: Annotated[int, Field(ge=1, le=65535)] = 49152
    #: the box's web server (netftapi2.xml): on connect, counts per unit, units and RDT rate are
    #: read from it; 0 reads nothing and takes the three values below as they are
    http_port: Annotated[int, Field(ge=0, le=65535)] = 80
    #: counts per newton and per newton-metre (cfgcpf, cfgcpt) where the box's web server does not answer
    counts_per_force: Positive = 1_000_000.0
    counts_per_torque: Positive = 1_000_000.0
    #: the box's RDT output rate (Hz), where its web server does not answer
    rate: Positive = 100.0
    #: seconds without a sample before the box counts as not answering
    timeout: Positive = 1.0
    #: seconds: a latest sample older than this is a box gone silent, not a reading (the force
    #: guards read it: 0.2 s is 6 cm of the 0.3 m/s carry)
    max_age: Positive = 0.2
    #: the sensor frame in the flange frame, roll-pitch-yaw (rad), as the adapter mounts it:
    #: the station turns each sample into `base` with it and the arm's pose
    mount_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: samples averaged by bias()
    bias_samples: Annotated[int, Field(ge=1)] = 20
    #: flange to the hand's mounting face through the sensor and its adapter plates (m): the tcp
    #: is that much farther from the flange than the hand alone puts it. No default: measure it
    stack_height: NonNegative | None = None
    #: what hangs below the sensor (hand, fingers, lower adapter plate), kg: each perceive step
    #: zeroes the sensor with it subtracted, so a still hand reads its weight in any orientation;
    #: null zeroes the weight with the offset (exact for turns about the vertical, not for tilts)
    hand_mass: NonNegative | None = None

    @model_validator(mode="after")
    def _units(self) -> NetFTConfig:
        if any(abs(a) > 2 * math.pi for a in self.mount_rpy):
            raise ValueError(f"mount_rpy {list(self.mount_rpy)} is in radians, not degrees")
        if self.max_age < 2.0 / self.rate:
            raise ValueError(
                f"max_age {self.max_age} s is shorter than two samples at rate {self.rate} Hz: every read is stale"
            )
        if self.stack_height is not None and self.stack_height > 0.2:
            raise ValueError(f"stack_height {self.stack_height} m is longer than any F/T stack: it is in metres")
        return self


class RealSenseConfig(_Model):
    """One Intel RealSense camera (robot/real/realsense.py), selected by serial number."""

    name: str
    serial: str | None = None
    #: a recorded file (.db3 / .bag) to play back instead of a live camera (offline runs)
    playback: str | None = None
    width: Annotated[int, Field(ge=16)] = 848
    height: Annotated[int, Field(ge=16)] = 480
    fps: Annotated[int, Field(ge=1)] = 30
    #: seconds to wait for a frame before the camera counts as not answering
    timeout: Positive = 2.0


class PandaConfig(_Model):
    """A Franka Panda through franky-control (robot/real/panda.py)."""

    #: the robot's FCI address; no default: it lives in the station's config file
    host: str | None = None
    #: libfranka's real-time scheduling: true needs a PREEMPT_RT kernel (as on the real station)
    realtime: bool = False
    #: seconds the robot and the hand each have to answer a connection (libfranka's handshake)
    connect_timeout: Positive = 10.0
    #: franky's global relative dynamics factor (velocity, acceleration and jerk), 0-1
    dynamics_factor: Annotated[float, Field(gt=0, le=1)] = 0.2
    #: commanded speeds above this are refused, m/s; each is a fraction of the robot's own
    #: translation limit (franky's: 1.7 m/s, or 3.0 built for libfranka < 0.10), and the arm moves
    #: at most dynamics_factor x that limit. The Panda's Cartesian limit is 1.7 m/s
    max_speed: Annotated[float, Field(gt=0, le=1.7)] = 0.5
    #: the robot's own collision reflex, set above both guards (descent 3 N, carry 8 N)
    collision_force: Positive = 40.0
    collision_torque: Positive = 30.0
    #: commanded tcp positions must lie in this box (base, metres)
    workspace_lo: tuple[float, float, float] = (0.15, -0.50, 0.0)
    workspace_hi: tuple[float, float, float] = (0.85, 0.60, 0.75)
    #: the home posture, joint radians (the simulator's HOME_Q)
    home: tuple[float, float, float, float, float, float, float] = (0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.7853981633974483)
    #: how often a motion's guard is polled, Hz (the wrist sensor's rate)
    guard_rate: Positive = 100.0
    #: the robot's own force reaction fires at this multiple of a guard's threshold: its estimate
    #: of the external force is coarser than the wrist sensor, so it is the backstop
    reaction_margin: Annotated[float, Field(ge=1)] = 2.0
    #: gripper finger speed, m/s (the Franka Hand's, franky's Gripper, goes to 0.1)
    gripper_speed: Annotated[float, Field(gt=0, le=0.1)] = 0.05

    @model_validator(mode="after")
    def _a_workspace_box(self) -> PandaConfig:
        for axis, lo, hi in zip("xyz", self.workspace_lo, self.workspace_hi, strict=True):
            if lo >= hi:  # every target would be refused as outside it
                raise ValueError(
                    f"workspace_lo {list(self.workspace_lo)} is not below workspace_hi "
                    f"{list(self.workspace_hi)} in {axis}: the workspace box is empty"
                )
        return self


class HardwareConfig(_Model):
    """The real station's devices (config/panda.yaml sets the addresses)."""

    panda: PandaConfig = PandaConfig()
    ft: NetFTConfig = NetFTConfig()
    cameras: tuple[RealSenseConfig, ...] = ()

    @model_validator(mode="after")
    def _cameras_apart(self) -> HardwareConfig:
        # the second of two same-named cameras shadowed the first in calibration and faults; one
        # serial twice opened the same device twice
        for what in ("name", "serial"):
            values = [getattr(c, what) for c in self.cameras if getattr(c, what) is not None]
            twice = sorted({v for v in values if values.count(v) > 1})
            if twice:
                raise ValueError(f"cameras: two cameras have the {what} {', '.join(map(repr, twice))}")
        return self


class ServerConfig(_Model):
    """`densepack serve`: the REST API and the 3D view, one process."""

    host: str = "127.0.0.1"
    #: 0 takes any free port (tests)
    port: Annotated[int, Field(ge=0, le=65535)] = 8000
    #: the live 3D view (viser); null: no 3D view, 0: any free port
    viewer_port: Annotated[int, Field(ge=0, le=65535)] | None = 8080
    #: bearer token for the API; null: from DENSEPACK_TOKEN, and none if that is unset
    token: str | None = None
    #: any SQLAlchemy URL; null: from DENSEPACK_DB_URL, else a SQLite file under var/
    db_url: str | None = None
    #: the object set orders pick from
    catalog: str | None = None
    #: which station serves orders: the pybullet Panda, or the real one (config.hardware)
    station: Literal["sim", "real"] = "sim"


class DensepackConfig(_Model):
    container: ContainerConfig = ContainerConfig()
    gripper: GripperConfig = GripperConfig()
    heightmap: HeightmapConfig = HeightmapConfig()
    geometry: GeometryConfig = GeometryConfig()
    objective: ObjectiveConfig = ObjectiveConfig()
    cma: CMAConfig = CMAConfig()
    hm: HMConfig = HMConfig()
    lookahead: LookaheadConfig = LookaheadConfig()
    push: PushConfig = PushConfig()
    execution: ExecutionConfig = ExecutionConfig()
    sim: SimConfig = SimConfig()
    #: the cell: where the container and the staging area stand (sim and real)
    layout: StationLayout = StationLayout()
    perception: PerceptionConfig = PerceptionConfig()
    hardware: HardwareConfig = HardwareConfig()
    server: ServerConfig = ServerConfig()

    @model_validator(mode="after")
    def _cells_finer_than_the_container(self) -> DensepackConfig:
        # a cell or spacing in millimetres (5 for 0.005) passed as positive, and planned nothing
        # (heightmap.cell) or blamed a good catalog entry (geometry.cloud_spacing: "0.0 mm tall")
        limit = min(self.container.inner) / 4
        lengths = {
            "heightmap.cell": self.heightmap.cell,
            "geometry.cloud_spacing": self.geometry.cloud_spacing,
            "geometry.field_cell": self.geometry.field_cell,
            "geometry.insertion_cell": self.geometry.insertion_cell,
            "hm.low.cell": self.hm.low.cell,
            "hm.high.cell": self.hm.high.cell,
        }
        for key, value in lengths.items():
            if value > limit:
                raise ValueError(
                    f"{key} {value:g} m is coarser than a quarter of the container's smallest side "
                    f"({limit:g} m): lengths are in metres"
                )
        return self

    @model_validator(mode="after")
    def _speeds_the_panda_takes(self) -> DensepackConfig:
        # the real arm refuses a Cartesian speed above hardware.panda.max_speed: each such move
        # would fail its placement as an "unreachable pose", order after order
        if self.server.station == "real":
            limit = self.hardware.panda.max_speed
            for key in ("transport_speed", "approach_speed", "descent_speed", "push_speed"):
                speed = getattr(self.execution, key)
                if speed > limit:
                    raise ValueError(
                        f"execution.{key} {speed} m/s is above hardware.panda.max_speed {limit} m/s, "
                        "which the Panda driver refuses: lower the one or raise the other"
                    )
        return self

    @model_validator(mode="after")
    def _the_cell_inside_the_arms_workspace(self) -> DensepackConfig:
        # the driver refuses every tcp target outside the box: a container or staging area
        # measured off it failed each placement as an "unreachable pose", order after order
        if self.server.station != "real":
            return self
        panda, lay = self.hardware.panda, self.layout
        lo, hi = panda.workspace_lo[:2], panda.workspace_hi[:2]
        x, y = lay.ws_origin[:2]
        (cx, cy), (hx, hy) = lay.staging_center, lay.staging_half_size
        areas = {
            "layout.ws_origin (the container)": (x, x + self.container.inner[0], y, y + self.container.inner[1]),
            "layout.staging_center and staging_half_size": (cx - hx, cx + hx, cy - hy, cy + hy),
        }
        for key, (x0, x1, y0, y1) in areas.items():
            if x0 < lo[0] or x1 > hi[0] or y0 < lo[1] or y1 > hi[1]:
                raise ValueError(
                    f"{key}: x {x0:.3f}..{x1:.3f}, y {y0:.3f}..{y1:.3f} m is not inside hardware.panda."
                    f"workspace_lo/hi (x {lo[0]:.3f}..{hi[0]:.3f}, y {lo[1]:.3f}..{hi[1]:.3f} m): the driver "
                    "would refuse every move there"
                )
        return self

    @model_validator(mode="after")
    def _the_reflex_above_the_guards(self) -> DensepackConfig:
        # the robot's collision reflex below a guard's backstop (its own force reaction at
        # reaction_margin x the threshold) faulted the station at every contact the guard is for
        if self.server.station != "real":
            return self
        panda, ex = self.hardware.panda, self.execution
        for key in ("descent_force_threshold", "collision_force_threshold", "push_force_threshold"):
            backstop = getattr(ex, key) * panda.reaction_margin
            if panda.collision_force <= backstop:
                raise ValueError(
                    f"hardware.panda.collision_force {panda.collision_force:g} N is not above execution.{key} "
                    f"{getattr(ex, key):g} N x hardware.panda.reaction_margin {panda.reaction_margin:g}: the "
                    "robot's reflex would fault the station at a contact the guard stops"
                )
        return self


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message names the key."""


#: characters of a bad value a message quotes (a catalog passed as a config quoted all of it)
QUOTED_INPUT = 80


def _section_model(annotation: Any) -> type[BaseModel] | None:
    """The config section a field's annotation holds (through list[...], X | None, Annotated)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in get_args(annotation):
        found = _section_model(arg)
        if found is not None:
            return found
    return None


def _keys_at(loc: tuple[Any, ...]) -> list[str]:
    """The keys the config section at `loc` takes; [] where `loc` is no section."""
    model: type[BaseModel] | None = DensepackConfig
    for part in loc:
        if isinstance(part, int):  # an item of a list of sections (sim.cameras): the item's type
            continue
        field = model.model_fields.get(part) if model is not None else None
        if field is None:
            return []
        model = _section_model(field.annotation)
    return list(model.model_fields) if model is not None else []


def _unknown_key(loc: tuple[Any, ...]) -> str:
    """What to say of a key the section at loc[:-1] does not take."""
    if loc == ("objects",):
        return "a config has no 'objects:': this file is a catalog (give it with --catalog)"
    keys = _keys_at(loc[:-1])
    close = difflib.get_close_matches(str(loc[-1]), keys, n=1, cutoff=0.45)
    if close:
        return f"unknown key; did you mean '{close[0]}'?"
    return f"unknown key; this section takes {', '.join(keys)}" if keys else "unknown key"


def _format_errors(source: str | Callable[[tuple[Any, ...]], str], err: ValidationError) -> str:
    """One line per error; `source` names the file, or says which file a key's value came from."""
    lines = []
    for e in err.errors():
        loc = tuple(e["loc"])
        key = ".".join(str(p) for p in loc) or "<root>"
        where = source(loc) if callable(source) else source
        if e["type"] == "extra_forbidden":
            lines.append(f"{where}: config key '{key}': {_unknown_key(loc)}")
            continue
        # a section's own rule names its keys: the whole section as input only buries the message
        quoted = repr(e.get("input"))
        quoted = quoted if len(quoted) <= QUOTED_INPUT else quoted[: QUOTED_INPUT - 3] + "..."
        got = "" if isinstance(e.get("input"), dict) else f" (got {quoted})"
        lines.append(f"{where}: config key '{key}': {e['msg']}{got}")
    return "\n".join(lines)


def config_from_dict(
    data: dict[str, Any], source: str | Callable[[tuple[Any, ...]], str] = "<dict>"
) -> DensepackConfig:
    """Validate `data`; a ConfigError names each bad key and `source` (see _format_errors)."""
    try:
        return DensepackConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_errors(source, err)) from None


def _read_mapping(path: Path) -> dict[str, Any]:
    try:
        data = read_yaml(path, "config")
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if data is None:  # an empty file: the defaults
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    return data


def _layered(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """`over` on top of `base`, mapping by mapping (a list or a value replaces the base's whole)."""
    merged = dict(base)
    for key, value in over.items():
        below = merged.get(key)
        merged[key] = _layered(below, value) if isinstance(below, dict) and isinstance(value, dict) else value
    return merged


def _sets(data: Any, loc: tuple[Any, ...]) -> bool:
    """Whether the YAML data names the key at `loc` (a validation error's location)."""
    for part in loc:
        listed = isinstance(data, list) and isinstance(part, int) and 0 <= part < len(data)
        if not (listed or (isinstance(data, dict) and part in data)):
            return False
        data = data[part]
    return True


#: a SQLAlchemy SQLite URL with a relative file path (sqlite:///var/x.db; four slashes: absolute)
RELATIVE_SQLITE = re.compile(r"^(sqlite(?:\+\w+)?:///)([^/].*)$")


def _files_beside(data: dict[str, Any], folder: Path) -> dict[str, Any]:
    """`data` with its relative file paths made absolute from `folder` (the config file's)."""

    def beside(value: Any) -> Any:
        if not isinstance(value, str) or not value:
            return value
        given = Path(value).expanduser()
        return str(given if given.is_absolute() else (folder / given).resolve())

    def at(section: Any, key: str) -> None:
        if isinstance(section, dict) and key in section:
            section[key] = beside(section[key])

    data = copy.deepcopy(data)
    at(data.get("server"), "catalog")
    server = data.get("server")
    if isinstance(server, dict) and isinstance(server.get("db_url"), str):
        # a relative SQLite file: from the config's folder too, not from wherever serve was started
        match = RELATIVE_SQLITE.match(server["db_url"])
        if match and not match.group(2).startswith(":memory:"):
            server["db_url"] = match.group(1) + beside(match.group(2))
    at(data.get("sim"), "cache_dir")
    hardware = data.get("hardware")
    for camera in hardware.get("cameras") or [] if isinstance(hardware, dict) else []:
        at(camera, "playback")
    return data


def load_config(path: str | Path | None = None) -> DensepackConfig:
    """Read and validate a YAML config; `None` reads `config/default.yaml`. Another file is laid
    over `config/default.yaml`: what it does not set comes from there (a user's edits of the
    defaults reach `config/panda.yaml` and their own files); an error names the file the key's
    value came from. A relative file path in it (server.catalog, a SQLite server.db_url,
    sim.cache_dir, a camera's playback) is taken from the config file's folder, as a catalog's
    mesh paths are from the catalog's."""
    path = Path(path) if path is not None else DEFAULT_CONFIG_PATH
    data = _files_beside(_read_mapping(path), path.parent)
    if path.resolve() == DEFAULT_CONFIG_PATH or not DEFAULT_CONFIG_PATH.is_file():
        return config_from_dict(data, str(path))
    base = _read_mapping(DEFAULT_CONFIG_PATH)

    def source(loc: tuple[Any, ...]) -> str:
        if _sets(data, loc) or not _sets(base, loc):
            return str(path)
        return f"{DEFAULT_CONFIG_PATH} (under {path})"

    return config_from_dict(_layered(base, data), source)
