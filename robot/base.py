"""Driver protocols and typed state shared by the simulated and the real station.

Every pose is a (4, 4) homogeneous transform in the robot `base` frame, metres. A device has
one lifecycle (connect, disconnect, is_connected, `with` use) from `Device`; the skills in
robot/skills.py are written against the protocols only, so sim and real run the same code.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar, runtime_checkable

import numpy as np


class DeviceError(RuntimeError):
    """A device that cannot do what was asked (not connected, not answering, faulted)."""


class NotConnectedError(DeviceError):
    pass


class CameraFault(DeviceError):
    """A camera that gives no usable image (no depth, no frames)."""


class MotionStopped(DeviceError):
    """A motion refused or cut short because the arm was stopped (an operator's abort)."""


class UnreachablePoseError(DeviceError):
    """A commanded pose that the arm cannot reach (IK failure, joint limits, workspace bounds)."""


@dataclass(frozen=True)
class Wrench:
    """Force (N) and torque (N m) in `base`, at time t (s, the device's clock)."""

    force: np.ndarray  # (3,)
    torque: np.ndarray  # (3,)
    t: float

    def __sub__(self, other: Wrench) -> Wrench:
        return Wrench(self.force - other.force, self.torque - other.torque, self.t)

    @staticmethod
    def mean(samples: list[Wrench]) -> Wrench:
        if not samples:
            raise ValueError("cannot average an empty list of wrench samples")
        return Wrench(
            np.mean([s.force for s in samples], axis=0),
            np.mean([s.torque for s in samples], axis=0),
            samples[-1].t,
        )


@dataclass(frozen=True)
class MotionResult:
    """How a motion ended: reached its goal, or stopped early by its guard."""

    reached: bool
    stopped_by_guard: bool
    T_base_tcp: np.ndarray  # (4, 4) measured tcp pose at the end
    duration: float  # seconds of device time


#: a guard is polled at the sensor rate during a motion; True stops the motion
Guard = Callable[[], bool]

F = TypeVar("F", bound=Callable[..., Any])


def requires_connection(method: F) -> F:
    """Refuse to talk to a device that is not connected, naming it."""

    @functools.wraps(method)
    def guarded(self: Device, *args: Any, **kwargs: Any) -> Any:
        if not self.is_connected:
            raise NotConnectedError(f"{self.name} is not connected; call connect() first")
        return method(self, *args, **kwargs)

    return guarded  # type: ignore[return-value]


class Device:
    """Connection lifecycle for every driver: connect/disconnect, and `with` use."""

    name = "device"

    def __init__(self) -> None:
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    def __enter__(self) -> Device:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()


@runtime_checkable
class Arm(Protocol):
    name: str

    @property
    def is_connected(self) -> bool: ...

    def tcp_pose(self) -> np.ndarray:
        """Measured T_base_tcp (4, 4)."""
        ...

    def move_linear(self, T_base_tcp: np.ndarray, speed: float, guard: Guard | None = None) -> MotionResult:
        """Cartesian-linear move of the tcp to T_base_tcp (position on a line, rotation slerped)
        at `speed` m/s; polls `guard` at the sensor rate and stops when it returns True.
        Raises UnreachablePoseError before moving when any point of the line is unreachable."""
        ...

    def move_to(
        self, T_base_tcp: np.ndarray, speed: float, guard: Guard | None = None, *, then: Sequence[np.ndarray] = ()
    ) -> MotionResult:
        """Free-space move (joint interpolation, like a PTP planner) to T_base_tcp; `speed` is a
        fraction (0-1] of the joint velocity limits. For transport above everything.
        `then`: the poses the caller goes on to in straight lines (a descent); a driver that
        chooses the arm's posture chooses one from which those lines stay within the joint
        limits, where one exists."""
        ...

    def home(self, speed: float) -> MotionResult:
        """Free-space move to the configured home configuration (above the table, hand down):
        a known starting point for every placement and the recovery after a failure."""
        ...

    def reachable(self, T_base_tcp: np.ndarray) -> bool:
        """Whether the arm can put its tcp at T_base_tcp (inverse kinematics within joint limits)."""
        ...

    def reaches(self, poses: Sequence[np.ndarray]) -> bool:
        """Whether the arm can stand at poses[0] in a posture from which straight lines through the
        rest stay within the joint limits: what `move_to(poses[0], then=poses[1:])` and the
        move_linear calls after it ask. Checked before anything moves (a plan's descent)."""
        ...

    def stop(self) -> None:
        """Abort: stop the motion in progress at once (callable from any thread) and refuse every
        further motion with MotionStopped until `clear_stop()`."""
        ...

    def clear_stop(self) -> None:
        """Allow motions again after a stop (the operator has looked)."""
        ...


#: how far (m) the jaws may stop from the grasp's width, either way, for the grasp to hold
GRASP_EPSILON = 0.01


@runtime_checkable
class Gripper(Protocol):
    name: str

    @property
    def is_connected(self) -> bool: ...

    def open(self, width: float) -> None:
        """Move the jaws to `width` metres apart."""
        ...

    def grasp(self, width: float, force: float) -> bool:
        """Close towards `width` with at most `force` N; True when the jaws stop within
        GRASP_EPSILON of it on something (the Panda hand's grasp: a jaw stalled wider or narrower,
        on the table say, or on nothing, holds nothing)."""
        ...

    def is_holding(self) -> bool: ...

    def width(self) -> float: ...


@runtime_checkable
class ForceTorqueSensor(Protocol):
    name: str
    rate: float  # Hz

    @property
    def is_connected(self) -> bool: ...

    def read(self) -> Wrench:
        """The latest sample, bias removed."""
        ...

    def samples(self, count: int) -> list[Wrench]:
        """The next `count` samples of the stream (blocks for count / rate seconds)."""
        ...

    def bias(self) -> None:
        """Zero the sensor at the current load."""
        ...


@dataclass(frozen=True)
class CameraFrame:
    """One RGB-D capture: colour (H, W, 3) uint8, depth (H, W) metres (0 = no return), depth
    aligned to colour; a stream not asked for is None."""

    color: np.ndarray | None
    depth: np.ndarray | None
    K: np.ndarray  # (3, 3) intrinsics
    t: float


@runtime_checkable
class Camera(Protocol):
    name: str

    @property
    def is_connected(self) -> bool: ...

    def capture(self, *, color: bool = True, depth: bool = True) -> CameraFrame: ...

    def captures(self, count: int, *, color: bool = True, depth: bool = True) -> Iterator[CameraFrame]:
        """`count` consecutive captures."""
        ...
