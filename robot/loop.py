"""The placement loop: what a station (simulated or real) offers the state machine in server/.

One object k of an order at a time: perceive, plan, the execution phases, verify. A phase that
fails returns its failure category (the placement ends, recorded); a station that cannot go on
raises StationFault (a blind camera, a failed calibration, a physics blow-up, a robot reflex).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

#: execution phases, in order
PHASES = ("pick", "descend", "release", "push")


class StationFault(Exception):
    """The station cannot go on until someone looks (the operator resumes, or the order aborts)."""


@dataclass
class PlanOutcome:
    feasible: bool
    summary: dict[str, Any]  # what the console shows: pose, score, per-term breakdown


class PlacementLoop(Protocol):
    def perceive(self, k: int) -> str | None:
        """Perceive for object k; a recorded failure's category (nothing placed), or None."""
        ...

    def plan(self, k: int, seed: int, progress: Callable[[dict[str, Any]], None]) -> PlanOutcome: ...

    def execute(self, k: int, phase: str) -> str | None:
        """Run one execution phase; a failure category ends the placement early, or None."""
        ...

    def verify(self, k: int, failure: str | None) -> dict[str, Any]:
        """Judge and record placement k (its failure so far, if any); the placement record."""
        ...

    def stop(self) -> None:
        """Stop the robot at once (abort)."""
        ...
