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


class ObjectiveConfig(_Model):
    weights: Weights = Weights()
    #: frontier term active only while floor occupancy is below this fraction
    frontier_gate: Annotated[float, Field(gt=0, le=1)] = 0.70
    #: hard-cone half angle on the gripper approach axis, radians
    cone_half_angle: Annotated[float, Field(gt=0, lt=3.1416)] = 0.7853981633974483
    #: metres of summed penetration/overflow that score 1.0 before weighting
    feasibility_unit: Positive = 0.001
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


class DensepackConfig(_Model):
    container: ContainerConfig = ContainerConfig()
    gripper: GripperConfig = GripperConfig()
    heightmap: HeightmapConfig = HeightmapConfig()
    geometry: GeometryConfig = GeometryConfig()
    objective: ObjectiveConfig = ObjectiveConfig()
    cma: CMAConfig = CMAConfig()
    hm: HMConfig = HMConfig()
    push: PushConfig = PushConfig()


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
