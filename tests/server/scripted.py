"""A scripted placement loop: the station's counterpart in tests of the state machine and API."""

from __future__ import annotations

import os
import threading
import time

from robot.base import MotionStopped
from robot.loop import PlanOutcome, SceneView, StationFault


class ScriptedLoop:
    """Records every call; `failures` scripts what a phase returns, `faults` what raises."""

    def __init__(self, failures=None, faults=None, gate: threading.Event | None = None) -> None:
        self.calls: list[tuple] = []
        self.failures = failures or {}
        self.faults = dict(faults or {})
        self.gate = gate
        self.stopped = 0

    def perceive(self, k):
        self.calls.append(("perceive", k))
        fault = self.faults.pop(("perceive", k), None)
        if fault:  # True, or the record of a part perception failed on (it stays in the staging area)
            raise StationFault(
                "misidentified: take it out of the staging area", record=fault if isinstance(fault, dict) else None
            )
        return self.failures.get(("perceive", k))

    def plan(self, k, seed, progress):
        self.calls.append(("plan", k, seed))
        if self.gate is not None:
            self.gate.wait(5)
        progress({"generation": 1, "best": 0.5, "sigma": 0.9})
        failure = self.failures.get(("plan", k))
        return PlanOutcome(failure is None, {"k": k, "seed": seed, "terms": {"volume": 0.1}}, failure)

    def execute(self, k, phase):
        self.calls.append((phase, k))
        fault = self.faults.pop((phase, k), None)
        if fault:  # True, or the record of an object already let go
            record = fault if isinstance(fault, dict) else None
            raise StationFault(f"camera 'd455' returned no depth during {phase}", record=record)
        return self.failures.get((phase, k))

    def verify(self, k, failure):
        self.calls.append(("verify", k))
        return {"k": k, "failure": failure}

    def stop(self):
        self.stopped += 1

    def scene(self):
        return SceneView(container=(0.1524, 0.3048, 0.1016), cell=0.005)

    def summary(self):
        placed = [c for c in self.calls if c[0] == "verify"]
        return {"objects_packed": len(placed), "utilization": 0.25 * len(placed)}  # it grows with each placement

    def close(self):
        self.closed = True


class SlowLoop:
    """A loop for the station process: `execute` blocks until stop() (or 10 s); perceive(7)
    kills its process, perceive(9) faults; plan reports three generations. With `log`,
    execute(), stop() and close() append a line to that file (what a test outside the processes can read);
    with `raise_on_stop`, a stopped execute raises MotionStopped, as a real loop's motion does."""

    def __init__(self, log: str | None = None, raise_on_stop: bool = False) -> None:
        self.stopped = threading.Event()
        self.log = log
        self.raise_on_stop = raise_on_stop

    def _note(self, what: str) -> None:
        if self.log is not None:
            with open(self.log, "a") as f:
                f.write(f"{what} {time.monotonic():.3f}\n")

    def perceive(self, k):
        if k == 7:
            os._exit(3)
        if k == 9:
            raise StationFault("camera 'd415' returned no depth")
        return None

    def plan(self, k, seed, progress):
        for g in range(1, 4):
            progress({"generation": g, "best": 1.0 / g, "sigma": 0.5})
        return PlanOutcome(True, {"k": k, "seed": seed})

    def execute(self, k, phase):
        self._note("execute")
        stopped = self.stopped.wait(10)
        if stopped and self.raise_on_stop:
            raise MotionStopped("the arm was stopped")
        return "stopped" if stopped else None

    def verify(self, k, failure):
        return {"k": k, "failure": failure, "pid": os.getpid()}

    def stop(self):
        self._note("stop")  # before the call it ends can go on to close
        self.stopped.set()

    def scene(self):
        return SceneView(container=(0.1524, 0.3048, 0.1016), cell=0.005)

    def summary(self):
        return {"objects_packed": 0}

    def close(self):
        self._note("close")


def stored_status(store, order_id: int, wanted: set[str], timeout: float = 10.0) -> str:
    """The order's status in the store once it is one of `wanted` (a runner without an API)."""
    deadline = time.monotonic() + timeout
    while (status := store.order(order_id).status) not in wanted:
        assert time.monotonic() < deadline, f"order {order_id} stayed {status}"
        time.sleep(0.01)
    return status
