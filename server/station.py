"""The station state machine: perceive, plan, (approve), execute, verify, per object of an order.

No web framework here: the server, the CLI and the benchmarks drive the same machine. The loop
runs in a worker thread and calls a `PlacementLoop` (the physics or the real station) phase by
phase; between phases it passes a checkpoint where operator actions take effect. Every state
change goes through `TRANSITIONS`; an action the current state does not allow raises
`ActionRefused` naming the state (the server answers 409), it is never silently dropped.

Modes: auto runs through; supervised stops in awaiting-approval after every plan (approve, or
reject to replan with a new seed); step stops before every phase until `step`. Pause takes
effect at the next phase boundary (a motion in progress completes its phase); abort ends the
order at the next boundary and asks the loop to stop the robot at once.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from robot.loop import PHASES, PlacementLoop, StationFault


class State(StrEnum):
    IDLE = "idle"
    PERCEIVING = "perceiving"
    PLANNING = "planning"
    AWAITING_APPROVAL = "awaiting_approval"
    EXECUTING = "executing"
    VERIFYING = "verifying"
    DONE = "done"
    FAILED = "failed"
    PAUSED = "paused"
    FAULTED = "faulted"
    ABORTED = "aborted"


class Mode(StrEnum):
    AUTO = "auto"
    SUPERVISED = "supervised"
    STEP = "step"


class Action(StrEnum):
    APPROVE = "approve"
    REJECT = "reject"
    STEP = "step"
    PAUSE = "pause"
    RESUME = "resume"
    ABORT = "abort"


ACTIVE = {State.PERCEIVING, State.PLANNING, State.AWAITING_APPROVAL, State.EXECUTING, State.VERIFYING}
TERMINAL = {State.DONE, State.FAILED, State.ABORTED}

#: every allowed state change; anything else is a bug and raises
TRANSITIONS: dict[State, set[State]] = {
    # an order that was paused or faulted when the console went down comes back paused; one
    # whose every object was already down (a fault after the last release) just ends
    State.IDLE: {State.PERCEIVING, State.PAUSED, State.DONE, State.FAILED, State.ABORTED},
    State.PERCEIVING: {State.PLANNING, State.VERIFYING, State.FAULTED, State.PAUSED, State.ABORTED},
    State.PLANNING: {
        State.AWAITING_APPROVAL,
        State.EXECUTING,
        State.VERIFYING,
        State.FAULTED,
        State.PAUSED,
        State.ABORTED,
    },
    State.AWAITING_APPROVAL: {State.EXECUTING, State.PLANNING, State.PAUSED, State.ABORTED},
    State.EXECUTING: {State.EXECUTING, State.VERIFYING, State.FAULTED, State.PAUSED, State.ABORTED},
    State.VERIFYING: {State.PERCEIVING, State.DONE, State.FAILED, State.FAULTED, State.PAUSED, State.ABORTED},
    State.PAUSED: ACTIVE | {State.IDLE, State.ABORTED},
    # a fault needs the operator: resume re-perceives (the scene may have changed), abort ends;
    # resumed after a fault that came once the last object was let go, the order ends
    State.FAULTED: {State.PERCEIVING, State.DONE, State.FAILED, State.ABORTED},
    State.DONE: set(),
    State.FAILED: set(),
    State.ABORTED: set(),
}

#: where each operator action is allowed (step also needs the machine to be held for it)
ALLOWED: dict[Action, set[State]] = {
    Action.APPROVE: {State.AWAITING_APPROVAL},
    Action.REJECT: {State.AWAITING_APPROVAL},
    Action.STEP: ACTIVE | {State.IDLE},  # in step mode the first step starts the order
    Action.PAUSE: ACTIVE,
    Action.RESUME: {State.PAUSED, State.FAULTED},
    Action.ABORT: ACTIVE | {State.IDLE, State.PAUSED, State.FAULTED},
}


class ActionRefused(RuntimeError):
    """An operator action the current state does not allow."""

    def __init__(self, action: Action, state: State, why: str = "") -> None:
        super().__init__(f"cannot {action.value} while {state.value}" + (f": {why}" if why else ""))
        self.action, self.state = action, state


class Aborted(Exception):
    """Raised inside the worker at the next checkpoint after an abort."""


@dataclass
class Snapshot:
    state: State
    mode: Mode
    k: int
    phase: str | None
    held: bool  # waiting for step / approval
    paused_in: State | None
    fault: str | None
    last_plan: dict[str, Any] | None
    placements: list[dict[str, Any]] = field(default_factory=list)


class Station:
    """The state machine around one order; `run()` blocks (call it from a worker thread)."""

    def __init__(
        self,
        loop: PlacementLoop,
        n_objects: int,
        mode: Mode = Mode.AUTO,
        *,
        seed: int = 0,
        finished: Sequence[dict[str, Any]] = (),
        on_event: Callable[[dict[str, Any]], None] | None = None,
        wait_on_fault: bool = True,
        paused: bool = False,
    ) -> None:
        self.loop, self.n, self.mode, self.seed = loop, n_objects, mode, seed
        # an interrupted order resumes at its first unfinished object; what it finished before
        # counts in its outcome
        self.start = len(finished)
        #: the console waits for the operator after a fault; a headless run ends the order
        self.wait_on_fault = wait_on_fault
        self.on_event = on_event or (lambda e: None)
        self.state = State.IDLE
        self.k = 0
        self.phase: str | None = None
        self.fault: str | None = None
        self.last_plan: dict[str, Any] | None = None
        self.placements: list[dict[str, Any]] = list(finished)
        self._cond = threading.Condition()
        self._held = False  # the worker waits for step (step mode) or approval
        self._step_granted = False
        self._decision: Action | None = None
        self._paused_in: State | None = None
        # `paused`: the order starts held until resume (it was waiting for the operator when the
        # console went down; it must not move the robot by itself when the console is back)
        self._pause_requested = paused
        self._abort_requested = False
        self._interrupted = False
        self._resume_requested = False

    # --- operator side -----------------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        with self._cond:
            return Snapshot(
                self.state,
                self.mode,
                self.k,
                self.phase,
                self._held,
                self._paused_in,
                self.fault,
                self.last_plan,
                list(self.placements),
            )

    def act(self, action: Action | str) -> State:
        """Apply an operator action; ActionRefused when the current state does not allow it."""
        action = Action(action)
        with self._cond:
            state = self.state
            if state not in ALLOWED[action]:
                raise ActionRefused(action, state)
            if self._abort_requested and action in (Action.APPROVE, Action.REJECT, Action.STEP, Action.PAUSE):
                # the order ends at its next boundary: nothing it decides now can happen
                raise ActionRefused(action, state, "the order is aborting")
            if action is Action.STEP:
                if self.mode is not Mode.STEP:
                    raise ActionRefused(action, state, "not in step mode")
                if not self._held or self._step_granted:
                    raise ActionRefused(action, state, "not holding for a step")
            if action in (Action.APPROVE, Action.REJECT):
                if not self._held or self._decision is not None:  # two operators, or a double click
                    decided = self._decision.value if self._decision is not None else "made"
                    raise ActionRefused(action, state, f"the plan is already decided ({decided})")
                self._decision = action
            elif action is Action.STEP:
                self._step_granted = True
            elif action is Action.PAUSE:
                self._pause_requested = True
            elif action is Action.RESUME:
                if self._resume_requested:  # a second click before the worker moved on
                    raise ActionRefused(action, state, "already resuming")
                self._resume_requested = True
            elif action is Action.ABORT:
                self._abort_requested = True
            self._cond.notify_all()
        if action is Action.ABORT and state in ACTIVE:
            self.loop.stop()
        return state

    def interrupt(self) -> None:
        """The console is shutting down: stop the robot and end `run()` as an abort does, but
        without ending the order (no aborted state), so it resumes when the console is back."""
        with self._cond:
            state = self.state
            if state in TERMINAL or self._abort_requested:  # an operator's abort stands
                return
            self._interrupted = self._abort_requested = True
            self._cond.notify_all()
        if state in ACTIVE:
            self.loop.stop()

    # --- worker side -------------------------------------------------------------------------
    def _go(self, to: State, **detail: Any) -> None:
        with self._cond:
            if to not in TRANSITIONS[self.state]:
                raise RuntimeError(f"illegal transition {self.state.value} -> {to.value}")
            previous, self.state = self.state, to
            if previous in (State.PAUSED, State.FAULTED):
                # the resume is spent with the state it got out of, under the same lock, so a
                # stray one cannot carry over into the next pause or fault
                self._resume_requested = False
            self._cond.notify_all()
        self.on_event(
            {"type": "state", "from": previous.value, "to": to.value, "k": self.k, "phase": self.phase, **detail}
        )

    def _wait(self, predicate: Callable[[], bool]) -> None:
        with self._cond:
            self._cond.wait_for(lambda: predicate() or self._abort_requested or self._pause_requested)

    def _checkpoint(self, hold_for_step: bool = True) -> None:
        """Between phases: honour abort, pause (until resume) and, in step mode, wait for step."""
        while True:
            if self._abort_requested:
                raise Aborted
            if self._pause_requested:
                with self._cond:
                    self._pause_requested = False
                    self._paused_in = self.state
                self._go(State.PAUSED)
                with self._cond:
                    self._cond.wait_for(lambda: self._resume_requested or self._abort_requested)
                if self._abort_requested:
                    raise Aborted
                resumed, self._paused_in = self._paused_in, None
                assert resumed is not None
                self._go(resumed, resumed=True)
                continue
            if self.mode is Mode.STEP and hold_for_step:
                with self._cond:
                    self._held = True
                self._wait(lambda: self._step_granted)
                with self._cond:
                    self._held = False
                    granted, self._step_granted = self._step_granted, False
                if not granted:
                    continue  # woken by pause or abort: handle it above
            return

    def _approval(self) -> Action:
        with self._cond:
            self._held, self._decision = True, None  # held before anyone can see the state
        self._go(State.AWAITING_APPROVAL)
        while True:
            self._wait(lambda: self._decision is not None)
            if self._decision is not None:
                with self._cond:
                    self._held = False
                    decision, self._decision = self._decision, None
                return decision
            self._checkpoint(hold_for_step=False)  # pause or abort while waiting

    def _place(self, k: int, *, after_fault: bool = False) -> None:
        self.k, self.phase = k, None
        if not after_fault:
            self._checkpoint()
        self._go(State.PERCEIVING, resumed=after_fault)
        failure = self.loop.perceive(k)
        seed = self.seed * 1000 + k
        while failure is None:
            self._checkpoint()
            self._go(State.PLANNING, seed=seed)
            outcome = self.loop.plan(k, seed, lambda p: self.on_event({"type": "progress", "k": k, **p}))
            self.last_plan = outcome.summary
            self.on_event({"type": "plan", "k": k, "feasible": outcome.feasible, "plan": outcome.summary})
            # an abort or pause while it planned is honoured before the plan is put to the operator
            self._checkpoint(hold_for_step=False)
            if not outcome.feasible:
                failure = outcome.failure or "optimizer-infeasible"
                break
            if self.mode is Mode.SUPERVISED and self._approval() is Action.REJECT:
                seed += 7919  # a new seed: another CMA-ES run, another plan
                continue
            break
        released = False  # the object is down in the container: its record is owed from here on
        try:
            if failure is None:
                for phase in PHASES:
                    self._checkpoint()
                    self.phase = phase
                    self._go(State.EXECUTING)
                    failure = self.loop.execute(k, phase)
                    self.on_event({"type": "phase", "k": k, "phase": phase, "failure": failure})
                    released = released or (phase == "release" and failure is None)
                    if failure is not None:
                        break
            self._checkpoint()
        except Exception as err:
            # the loop attaches the record of a part it let go before the stop (mid-release too)
            record = getattr(err, "record", None)
            if self._abort_requested and (record is not None or released):
                self._record_stopped_after_release(k, record, failure)
            raise
        self.phase = None
        self._go(State.VERIFYING)
        self._keep(k, self.loop.verify(k, failure))

    def _keep(self, k: int, record: dict[str, Any]) -> None:
        """Placement k's record: kept for the summary and sent (the store writes it)."""
        self.placements.append(record)
        self.on_event({"type": "placement", "k": k, "placement": record})

    def _record_stopped_after_release(self, k: int, record: dict[str, Any] | None, failure: str | None) -> None:
        """An abort or a shutdown once the part is let go: it lies in the container, so it is
        recorded (the loop's `record`, else verify with the phases' `failure`) and a resumed
        order goes on after it rather than picking it again."""
        why = "the console shut down" if self._interrupted else "the order was aborted"
        try:
            record = record if record is not None else self.loop.verify(k, failure)
        except Exception as failed:  # the abort stands; say what is not on record
            self.on_event({"type": "warning", "k": k, "detail": f"{why} after the release; no record: {failed}"})
            return
        note = f"{why} after the release: the object stays in the container"
        self._keep(k, {**record, "detail": "; ".join(d for d in (record.get("detail"), note) if d)})

    def run(self) -> State | None:
        """Pack the order; returns the terminal state (done, failed or aborted), or None when
        `interrupt` stopped it short."""
        k, after_fault = self.start, False
        try:
            while k < self.n:
                try:
                    self._place(k, after_fault=after_fault)
                    k, after_fault = k + 1, False
                except Aborted:
                    raise
                except Exception as err:
                    if self._abort_requested:  # the abort cut the loop's motion short: not a fault
                        raise Aborted from None
                    if not isinstance(err, StationFault):
                        raise
                    # recorded already (a part let go, or one perception failed on): kept, and the
                    # order goes on after it. A part down in the container is on record before
                    # anything else (a restart would place it again); one still in the staging area
                    # is held first, so that a restart between the two holds the order at it (it is
                    # perceived again) rather than going on to the next with it still lying there
                    record, perceived = err.record, self.state is State.PERCEIVING
                    if record is not None and not perceived:
                        self._keep(k, record)
                        k += 1
                    self.fault = str(err)
                    self._go(State.FAULTED, fault=self.fault)
                    if record is not None and perceived:
                        self._keep(k, record)
                        k += 1
                    if not self.wait_on_fault:
                        raise Aborted from None
                    with self._cond:
                        self._cond.wait_for(lambda: self._resume_requested or self._abort_requested)
                    if self._abort_requested:
                        raise Aborted from None
                    self.fault, after_fault = None, True  # resume: object k (again, or the next), re-perceived
            if self.state is State.VERIFYING:  # an abort or pause taken while the last object was verified
                self._checkpoint(hold_for_step=False)
        except Aborted:
            if self._interrupted:
                return None
            self._go(State.ABORTED)
            return self.state
        ok = all(p.get("failure") is None for p in self.placements)
        self._go(State.DONE if ok else State.FAILED)
        return self.state
