"""Configuration schema: the one source of truth for every tunable value.

`config/default.yaml` holds the defaults; `load_config(path)` validates a YAML file into a
frozen `DensepackConfig` and raises `ConfigError` naming the offending key.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

DEFAULT_CONFIG_PATH = Path(__file__).resolve().parents[1] / "config" / "default.yaml"

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ContainerConfig(_Model):
    #: inner size (x, y, z), metres; the workspace origin is the inner corner
    inner: tuple[Positive, Positive, Positive] = (0.1524, 0.3048, 0.1016)
    #: objects must lie below this height (metres) to count as placed (the vase height)
    height_limit: Positive = 0.105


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
    gripper_clearance: NonNegative = 0.0
    #: distance-field grid spacing, metres
    field_cell: Positive = 0.0025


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
    #: stability (beyond the paper): hull points within this of the heightmap below them support
    #: the object; its centroid must lie this far inside their xy box; `stability_required`
    #: makes it a hard rule like collision and bounds
    stability_contact: Positive = 0.002
    stability_margin: NonNegative = 0.005
    stability_required: bool = True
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
    #: initial step size in the normalised search space
    sigma0: Positive = 1.0
    #: generations without improvement before a restart stops
    patience: Annotated[int, Field(ge=1)] = 50
    restarts: Annotated[int, Field(ge=1)] = 3
    #: improvements smaller than this do not reset patience
    improvement_tol: NonNegative = 1e-2
    #: stop a restart once the median of its population scores within this of its best (0: off)
    tol_fun: NonNegative = 1e-3
    #: extra rounds of `restarts` instances, fresh seeds, when a round finds nothing feasible
    infeasible_retries: Annotated[int, Field(ge=0)] = 1
    seed: int = 0
    device: Literal["cpu", "cuda"] = "cpu"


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
    #: metres: the gripper footprint behind the object during a push
    pusher_width: Positive = 0.02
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


class SimConfig(_Model):
    """The pybullet station (robot/sim)."""

    #: physics step, seconds
    time_step: Positive = 1.0 / 240.0
    solver_iterations: Annotated[int, Field(ge=1)] = 50
    #: open a pybullet GUI window instead of running headless
    gui: bool = False
    #: lateral friction of the fin-ray pads (pybullet multiplies it with the object's)
    finger_friction: Positive = 1.5
    #: torsional friction of the pads (pybullet spinning friction): a fin-ray finger wraps the
    #: object, so a held object does not swing about the jaw axis
    finger_spinning_friction: NonNegative = 0.05
    #: wrist F/T sample rate (Hz) and white noise standard deviation (N, N m)
    ft_rate: Positive = 100.0
    ft_force_noise: NonNegative = 0.05
    ft_torque_noise: NonNegative = 0.003
    #: oracle perception: noise on the staged object's pose (metres, radians of yaw)
    perception_position_noise: NonNegative = 0.001
    perception_yaw_noise: NonNegative = 0.005
    #: convex decomposition cache; null = ~/.cache/densepack/vhacd
    cache_dir: str | None = None
    #: objects whose volume is below this fraction of their convex hull are decomposed (vhacd)
    convex_ratio: Annotated[float, Field(gt=0, le=1)] = 0.92
    layout: StationLayout = StationLayout()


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
    #: the descent continues at most this far below the planned height, metres
    descent_overshoot: Positive = 0.015
    #: a descent that stops more than this above the planned height is an insertion abort, metres
    insertion_abort_margin: Positive = 0.015
    #: extra jaw opening at release, metres
    release_opening: NonNegative = 0.012
    #: stop a push when the horizontal force changes by more than this, newtons
    push_force_threshold: Positive = 3.0
    #: a push goes at most this far past where C_k says the object touches something, metres
    push_overshoot: NonNegative = 0.003
    #: fingertip gap to the object's side before a push, metres
    push_standoff: Positive = 0.006
    #: push contact height as a fraction of the object's height (low pushes, high tips)
    push_height_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.3
    #: a placed object that moves or tilts more than this is disturbed (metres, radians)
    disturbance_distance: Positive = 0.010
    disturbance_angle: Positive = 0.17453292519943295
    #: object z must rise at least this fraction of the lift for the grasp to count as holding
    hold_fraction: Annotated[float, Field(gt=0, le=1)] = 0.8


class DensepackConfig(_Model):
    container: ContainerConfig = ContainerConfig()
    gripper: GripperConfig = GripperConfig()
    heightmap: HeightmapConfig = HeightmapConfig()
    geometry: GeometryConfig = GeometryConfig()
    objective: ObjectiveConfig = ObjectiveConfig()
    cma: CMAConfig = CMAConfig()
    hm: HMConfig = HMConfig()
    push: PushConfig = PushConfig()
    execution: ExecutionConfig = ExecutionConfig()
    sim: SimConfig = SimConfig()


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message names the key."""


def _format_errors(source: str, err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"]) or "<root>"
        lines.append(f"{source}: config key '{key}': {e['msg']} (got {e.get('input')!r})")
    return "\n".join(lines)


def config_from_dict(data: dict[str, Any], source: str = "<dict>") -> DensepackConfig:
    try:
        return DensepackConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_errors(source, err)) from None


def load_config(path: str | Path | None = None) -> DensepackConfig:
    """Read and validate a YAML config; `None` reads `config/default.yaml`."""
    path = Path(path) if path is not None else DEFAULT_CONFIG_PATH
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    return config_from_dict(data, str(path))
