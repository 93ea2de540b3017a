"""A scripted placement loop: the station's counterpart in tests of the state machine and API."""

from __future__ import annotations

import threading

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
        return self.failures.get(("perceive", k))

    def plan(self, k, seed, progress):
        self.calls.append(("plan", k, seed))
        if self.gate is not None:
            self.gate.wait(5)
        progress({"generation": 1, "best": 0.5, "sigma": 0.9})
        return PlanOutcome(self.failures.get(("plan", k)) is None, {"k": k, "seed": seed, "terms": {"volume": 0.1}})

    def execute(self, k, phase):
        self.calls.append((phase, k))
        if self.faults.pop((phase, k), None):
            raise StationFault(f"camera 'd455' returned no depth during {phase}")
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
        return {"objects_packed": len(placed), "utilization": 0.5}

    def close(self):
        self.closed = True
