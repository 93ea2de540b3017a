"""The station state machine, driven by a scripted placement loop."""

from __future__ import annotations

import threading
import time

import pytest

from robot.base import MotionStopped
from server.station import PHASES, TRANSITIONS, Action, ActionRefused, Mode, State, Station
from tests.server.scripted import ScriptedLoop


def _start(station: Station) -> threading.Thread:
    t = threading.Thread(target=station.run, daemon=True)
    t.start()
    return t


def _until(station: Station, state: State, held: bool | None = None, timeout: float = 5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        snap = station.snapshot()
        if snap.state is state and (held is None or snap.held == held):
            return snap
        time.sleep(0.002)
    raise AssertionError(f"station never reached {state} (held={held}); it is {station.snapshot()}")


def _step_until_held_after(station: Station, loop: ScriptedLoop, call: tuple, timeout: float = 5.0) -> None:
    """Step a STEP-mode station until it holds with `call` among the loop's calls."""
    deadline = time.monotonic() + timeout
    while not (station.snapshot().held and call in loop.calls):
        if station.snapshot().held:
            station.act("step")
        assert time.monotonic() < deadline, f"never held after {call}; calls {loop.calls}"
        time.sleep(0.002)


def test_auto_mode_runs_every_phase_in_order_and_ends_done():
    events = []
    loop = ScriptedLoop()
    station = Station(loop, 2, Mode.AUTO, on_event=events.append)
    assert station.run() is State.DONE
    states = [e["to"] for e in events if e["type"] == "state"]
    one = ["perceiving", "planning", *["executing"] * len(PHASES), "verifying"]
    assert states == one + one + ["done"]
    assert [c[0] for c in loop.calls[:7]] == ["perceive", "plan", *PHASES, "verify"]
    assert [e["type"] for e in events if e["type"] in ("progress", "plan", "placement")].count("placement") == 2
    for a, b in zip(["idle", *states], states, strict=False):
        assert State(b) in TRANSITIONS[State(a)]


def test_a_failed_placement_is_recorded_and_the_order_ends_failed():
    loop = ScriptedLoop(
        failures={
            ("perceive", 0): "unrecognised object",
            ("plan", 1): "optimizer-infeasible",
            ("descend", 2): "insertion abort",
            ("plan", 3): "unreachable pose",  # feasible poses the arm cannot make: the loop says which
        }
    )
    station = Station(loop, 4)
    assert station.run() is State.FAILED
    assert [p["failure"] for p in station.placements] == [
        "unrecognised object",
        "optimizer-infeasible",
        "insertion abort",
        "unreachable pose",
    ]
    assert ("pick", 3) not in loop.calls
    assert ("plan", 0, 0) not in loop.calls and ("release", 2) not in loop.calls  # nothing after a failure


def test_actions_the_state_does_not_allow_are_refused_naming_it():
    station = Station(ScriptedLoop(), 1, Mode.AUTO)
    with pytest.raises(ActionRefused, match="cannot approve while idle"):
        station.act("approve")
    with pytest.raises(ActionRefused, match="cannot resume while idle"):
        station.act(Action.RESUME)
    station.run()
    with pytest.raises(ActionRefused, match="cannot abort while done"):
        station.act("abort")
    with pytest.raises(ValueError):
        station.act("dance")


def test_supervised_mode_waits_for_approval_and_a_rejection_replans_with_a_new_seed():
    loop = ScriptedLoop()
    station = Station(loop, 1, Mode.SUPERVISED, seed=3)
    worker = _start(station)
    snap = _until(station, State.AWAITING_APPROVAL, held=True)
    assert snap.last_plan["seed"] == 3000 and not any(c[0] == "pick" for c in loop.calls)
    with pytest.raises(ActionRefused, match="cannot step while awaiting_approval: not in step mode"):
        station.act("step")
    station.act("reject")
    deadline = time.monotonic() + 5
    while sum(c[0] == "plan" for c in loop.calls) < 2 and time.monotonic() < deadline:
        time.sleep(0.002)
    _until(station, State.AWAITING_APPROVAL, held=True)
    seeds = [c[2] for c in loop.calls if c[0] == "plan"]
    assert len(seeds) == 2 and seeds[1] != seeds[0]
    station.act("approve")
    worker.join(5)
    assert station.state is State.DONE and station.last_plan["seed"] == seeds[1]


def test_step_mode_holds_before_every_phase_until_step():
    loop = ScriptedLoop()
    station = Station(loop, 1, Mode.STEP)
    worker = _start(station)
    steps = 0
    while worker.is_alive():
        try:
            _until(station, station.snapshot().state, held=True, timeout=0.5)
            station.act("step")
            steps += 1
        except (AssertionError, ActionRefused):
            pass
    # before perceiving, planning, each of the four phases and verifying
    assert steps == 7 and station.state is State.DONE


def test_pause_takes_effect_at_the_next_boundary_and_resume_continues_where_it_was():
    gate = threading.Event()
    loop = ScriptedLoop(gate=gate)
    events = []
    station = Station(loop, 1, on_event=events.append)
    worker = _start(station)
    _until(station, State.PLANNING)
    station.act("pause")
    gate.set()  # the plan finishes; the pause lands before the first phase
    snap = _until(station, State.PAUSED)
    assert snap.paused_in is State.PLANNING and not any(c[0] == "pick" for c in loop.calls)
    with pytest.raises(ActionRefused, match="cannot pause while paused"):
        station.act("pause")
    station.act("resume")
    worker.join(5)
    assert station.state is State.DONE
    assert [e["to"] for e in events if e["type"] == "state"][2:4] == ["paused", "planning"]


def test_abort_stops_the_robot_and_ends_the_order():
    gate = threading.Event()
    loop = ScriptedLoop(gate=gate)
    station = Station(loop, 3)
    worker = _start(station)
    _until(station, State.PLANNING)
    station.act("abort")
    assert loop.stopped == 1  # at once, not at the boundary
    gate.set()
    worker.join(5)
    assert station.state is State.ABORTED and not any(c[0] == "pick" for c in loop.calls)


def test_an_abort_while_it_plans_never_puts_the_plan_to_the_operator():
    # the plan went to awaiting-approval after the accepted abort, and an approve there got a 200
    gate, events = threading.Event(), []
    station = Station(ScriptedLoop(gate=gate), 2, Mode.SUPERVISED, on_event=events.append)
    worker = _start(station)
    _until(station, State.PLANNING)
    assert station.act("abort") is State.PLANNING
    with pytest.raises(ActionRefused, match="cannot pause while planning: the order is aborting"):
        station.act("pause")
    gate.set()
    worker.join(5)
    assert station.state is State.ABORTED
    assert "awaiting_approval" not in [e["to"] for e in events if e["type"] == "state"]


class _VerifyGated(ScriptedLoop):
    """A loop whose verify waits for `verified`."""

    def __init__(self) -> None:
        super().__init__()
        self.verified = threading.Event()

    def verify(self, k, failure):
        self.verified.wait(5)
        return super().verify(k, failure)


@pytest.mark.parametrize("action", ["abort", "pause"])
def test_an_abort_or_pause_while_the_last_object_is_verified_is_honoured(action):
    # accepted ("was": "verifying"), then dropped: the order ended done
    loop = _VerifyGated()
    station = Station(loop, 1)
    worker = _start(station)
    _until(station, State.VERIFYING)
    station.act(action)
    loop.verified.set()
    if action == "pause":
        _until(station, State.PAUSED)
        assert station.snapshot().paused_in is State.VERIFYING
        station.act("resume")
    worker.join(5)
    assert station.state is (State.ABORTED if action == "abort" else State.DONE)
    assert len(station.placements) == 1  # verified before the abort: on record


def test_a_station_fault_waits_for_the_operator_and_resume_re_perceives_the_same_object():
    loop = ScriptedLoop(faults={("release", 0): True})
    station = Station(loop, 2)
    worker = _start(station)
    snap = _until(station, State.FAULTED)
    assert "camera 'd455' returned no depth during release" in snap.fault
    with pytest.raises(ActionRefused, match="cannot approve while faulted"):
        station.act("approve")
    station.act("resume")
    worker.join(5)
    assert station.state is State.DONE
    assert [c for c in loop.calls if c[0] == "perceive"] == [("perceive", 0), ("perceive", 0), ("perceive", 1)]
    assert len(station.placements) == 2


def test_a_fault_after_the_release_keeps_the_placement_and_resume_goes_on_with_the_next_object():
    # a reflex during the push: the object lies in the container, so it must not be asked for
    # again (before, resume re-perceived it and told the operator to stage it a second time)
    events = []
    loop = ScriptedLoop(faults={("push", 0): {"k": 0, "failure": None, "detail": "released, then a reflex"}})
    station = Station(loop, 2, on_event=events.append)
    worker = _start(station)
    snap = _until(station, State.FAULTED)
    assert [p["k"] for p in snap.placements] == [0] and snap.k == 0
    station.act("resume")
    worker.join(5)
    assert station.state is State.DONE
    assert [c for c in loop.calls if c[0] in ("perceive", "verify")] == [
        ("perceive", 0),
        ("perceive", 1),
        ("verify", 1),
    ]
    assert [p["k"] for p in station.placements] == [0, 1]
    assert [e["k"] for e in events if e["type"] == "placement"] == [0, 1]


def test_a_part_perception_failed_on_is_held_before_it_is_recorded_and_one_let_go_after():
    # on record first, a restart between the two writes went on to the next object unattended,
    # with the failed part still in the staging area; a part down in the container must be on
    # record first, or a restart would place it again
    events = []
    loop = ScriptedLoop(
        faults={("perceive", 0): {"k": 0, "failure": "misidentified"}, ("push", 1): {"k": 1, "failure": None}}
    )
    station = Station(loop, 3, on_event=events.append)
    worker = _start(station)
    for kept in (1, 2):  # held at the misidentified part, then at the push's fault
        deadline = time.monotonic() + 5
        while len(station.placements) < kept and time.monotonic() < deadline:
            time.sleep(0.002)
        _until(station, State.FAULTED)
        station.act("resume")
    worker.join(5)
    order = [
        (e["type"], e.get("to") or e.get("k")) for e in events if e["type"] == "placement" or e.get("to") == "faulted"
    ]
    assert order == [("state", "faulted"), ("placement", 0), ("placement", 1), ("state", "faulted"), ("placement", 2)]
    assert [p["k"] for p in station.placements] == [0, 1, 2]


def test_a_fault_after_the_last_release_ends_the_order_on_resume_or_on_a_restart():
    # the last object lay in the container when the reflex came: resume went faulted -> done,
    # an illegal transition, and the packed order was stored as a station error; so did a
    # restart of the console with every object finished (idle -> done)
    record = {"k": 1, "failure": None, "detail": "released, then a reflex"}
    loop = ScriptedLoop(faults={("push", 1): record})
    station = Station(loop, 2)
    worker = _start(station)
    _until(station, State.FAULTED)
    station.act("resume")
    worker.join(5)
    assert station.state is State.DONE and [p["k"] for p in station.placements] == [0, 1]
    assert [c for c in loop.calls if c[0] == "perceive"] == [("perceive", 0), ("perceive", 1)]
    restarted = Station(ScriptedLoop(), 2, finished=[{"k": 0, "failure": None}, record])
    assert restarted.run() is State.DONE
    failed = Station(ScriptedLoop(), 2, finished=[{"k": 0, "failure": "insertion abort"}, record])
    assert failed.run() is State.FAILED


def test_a_second_resume_is_refused_and_the_next_fault_still_waits_for_the_operator():
    loop = ScriptedLoop(faults={("release", 0): True, ("release", 1): True})
    station = Station(loop, 2)
    worker = _start(station)
    _until(station, State.FAULTED)
    with station._cond:  # a double click, both before the worker can move on
        station.act("resume")
        with pytest.raises(ActionRefused, match="cannot resume while faulted: already resuming"):
            station.act("resume")
    _until(station, State.FAULTED)
    time.sleep(0.2)
    assert station.snapshot().state is State.FAULTED and station.k == 1
    station.act("resume")
    worker.join(5)
    assert station.state is State.DONE and len(station.placements) == 2


def test_an_order_resumed_after_a_failed_object_ends_failed():
    finished = [{"k": 0, "failure": "optimizer-infeasible"}]
    station = Station(ScriptedLoop(), 2, finished=finished)
    assert station.run() is State.FAILED
    assert [p["k"] for p in station.placements] == [0, 1]


def test_a_plan_takes_one_decision_and_a_second_is_refused():
    loop = ScriptedLoop()
    station = Station(loop, 1, Mode.SUPERVISED, seed=3)
    worker = _start(station)
    _until(station, State.AWAITING_APPROVAL, held=True)
    # two operators at once: the worker cannot take the first decision before the second
    # arrives (it waits on the lock the actions take)
    with station._cond:
        station.act("reject")
        with pytest.raises(
            ActionRefused, match=r"cannot approve while awaiting_approval: the plan is already decided \(reject\)"
        ):
            station.act("approve")
    deadline = time.monotonic() + 5
    while sum(c[0] == "plan" for c in loop.calls) < 2 and time.monotonic() < deadline:
        time.sleep(0.002)
    _until(station, State.AWAITING_APPROVAL, held=True)
    assert [c[2] for c in loop.calls if c[0] == "plan"] == [3000, 3000 + 7919]  # the reject stood: replanned
    station.act("approve")
    worker.join(5)
    assert station.state is State.DONE


def test_a_station_started_paused_moves_nothing_until_resume():
    events = []
    loop = ScriptedLoop()
    station = Station(loop, 2, finished=[{"k": 0, "failure": None}], paused=True, on_event=events.append)
    worker = _start(station)
    snap = _until(station, State.PAUSED)
    time.sleep(0.05)
    assert loop.calls == [] and snap.k == 1
    with pytest.raises(ActionRefused, match="cannot step while paused"):
        station.act("step")
    station.act("resume")
    worker.join(5)
    assert station.state is State.DONE and loop.calls[0] == ("perceive", 1)
    assert [(e["from"], e["to"]) for e in events if e["type"] == "state"][:3] == [
        ("idle", "paused"),
        ("paused", "idle"),
        ("idle", "perceiving"),
    ]


def test_an_interrupt_stops_the_robot_and_leaves_the_order_unended():
    gate = threading.Event()
    events = []
    loop = ScriptedLoop(gate=gate)
    station = Station(loop, 3, on_event=events.append)
    ended = []
    worker = threading.Thread(target=lambda: ended.append(station.run()), daemon=True)
    worker.start()
    _until(station, State.PLANNING)
    station.interrupt()
    assert loop.stopped == 1  # at once, as an abort
    gate.set()
    worker.join(5)
    assert ended == [None] and not any(c[0] == "pick" for c in loop.calls)
    assert "aborted" not in [e["to"] for e in events if e["type"] == "state"]
    # an operator's abort before the shutdown stands
    station = Station(ScriptedLoop(gate=threading.Event()), 1)
    ended = []
    worker = threading.Thread(target=lambda: ended.append(station.run()), daemon=True)
    worker.start()
    _until(station, State.PLANNING)
    station.act("abort")
    station.interrupt()
    station.loop.gate.set()
    worker.join(5)
    assert ended == [State.ABORTED]


@pytest.mark.parametrize("how", ["abort", "interrupt"])
def test_an_object_let_go_before_an_abort_or_a_shutdown_is_recorded_not_picked_again(how):
    # the abort (or the console's shutdown) came between the release and verify: the part lay in
    # the container with no record, and the resumed order picked and placed it a second time
    events = []
    loop = ScriptedLoop()
    station = Station(loop, 3, Mode.STEP, on_event=events.append)
    ended = []
    worker = threading.Thread(target=lambda: ended.append(station.run()), daemon=True)
    worker.start()
    _step_until_held_after(station, loop, ("release", 0))
    assert station.snapshot().phase == "release"  # held before the push
    station.act("abort") if how == "abort" else station.interrupt()
    worker.join(5)
    assert ended == ([State.ABORTED] if how == "abort" else [None])
    assert ("push", 0) not in loop.calls and ("verify", 0) in loop.calls
    (placement,) = [e["placement"] for e in events if e["type"] == "placement"]
    why = "the order was aborted" if how == "abort" else "the console shut down"
    detail = f"{why} after the release: the object stays in the container"
    assert placement == {"k": 0, "failure": None, "detail": detail}
    assert station.placements == [placement]


def test_an_abort_before_the_release_records_nothing():
    events = []
    loop = ScriptedLoop()
    station = Station(loop, 3, Mode.STEP, on_event=events.append)
    worker = _start(station)
    _step_until_held_after(station, loop, ("descend", 0))
    station.act("abort")
    worker.join(5)
    assert station.state is State.ABORTED and ("verify", 0) not in loop.calls
    assert not [e for e in events if e["type"] == "placement"]


class _StoppedMidRelease(ScriptedLoop):
    """The hand opened, then the abort stopped the retract: the loop hands back the part's record."""

    def __init__(self) -> None:
        super().__init__()
        self.stop_event = threading.Event()

    def execute(self, k, phase):
        if phase != "release":
            return super().execute(k, phase)
        self.calls.append((phase, k))
        self.stop_event.wait(5)
        stopped = MotionStopped("Panda at 127.0.0.1: stopped by an abort")
        stopped.record = {"k": k, "failure": None, "released": True}
        raise stopped

    def stop(self):
        super().stop()
        self.stop_event.set()


@pytest.mark.parametrize("how", ["abort", "interrupt"])
def test_a_part_let_go_mid_release_keeps_the_record_the_loop_made(how):
    # the stop cut the retract short: the release phase never returned, and the part had no record
    events = []
    loop = _StoppedMidRelease()
    station = Station(loop, 2, on_event=events.append)
    worker = _start(station)
    while ("release", 0) not in loop.calls:
        time.sleep(0.002)
    station.act("abort") if how == "abort" else station.interrupt()
    worker.join(5)
    (placement,) = [e["placement"] for e in events if e["type"] == "placement"]
    assert placement["released"] and ("verify", 0) not in loop.calls  # the loop's record, made once
    assert placement["detail"].endswith("after the release: the object stays in the container")


def test_a_failure_before_an_abort_after_the_release_stays_the_placements_failure():
    # held at the step before verify, a push that failed was recorded as a success
    events = []
    loop = ScriptedLoop(failures={("push", 0): "unreachable pose"})
    station = Station(loop, 2, Mode.STEP, on_event=events.append)
    worker = _start(station)
    _step_until_held_after(station, loop, ("push", 0))
    station.act("abort")
    worker.join(5)
    (placement,) = [e["placement"] for e in events if e["type"] == "placement"]
    assert placement["failure"] == "unreachable pose"
