"""The station in its own process: calls, progress, faults, a dead child and an abort in flight."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from robot.loop import StationFault
from server.loop_process import LoopProcess
from tests.server.scripted import SlowLoop


@pytest.fixture
def loop():
    process = LoopProcess(SlowLoop)
    yield process
    process.close()


def test_calls_run_in_the_child_and_progress_comes_back_while_planning(loop):
    assert loop.perceive(0) is None
    progress: list[dict] = []
    outcome = loop.plan(0, 42, progress.append)
    assert outcome.feasible and outcome.summary == {"k": 0, "seed": 42}
    assert [p["generation"] for p in progress] == [1, 2, 3]
    record = loop.verify(0, None)
    assert record["k"] == 0 and record["pid"] != os.getpid()
    assert loop.scene().container == (0.1524, 0.3048, 0.1016)


def test_a_fault_in_the_child_is_raised_in_the_server(loop):
    with pytest.raises(StationFault, match="camera 'd415' returned no depth"):
        loop.perceive(9)
    assert loop.perceive(0) is None  # and the station process goes on


def test_an_abort_reaches_the_child_while_a_call_is_in_flight(loop):
    result: list = []
    call = threading.Thread(target=lambda: result.append(loop.execute(0, "descend")))
    call.start()
    time.sleep(0.3)
    loop.stop()
    call.join(5)
    # "stopped" only comes back if the stop reached the child: unstopped, the call blocks 10 s
    assert result == ["stopped"]


def test_ctrl_c_in_the_terminal_leaves_the_call_in_flight_to_the_servers_shutdown(loop):
    # the terminal sends SIGINT to the whole process group: the child's KeyboardInterrupt ended a
    # real motion's polling loop before the server's shutdown could stop the arm in order
    result: list = []
    call = threading.Thread(target=lambda: result.append(loop.execute(0, "descend")))
    call.start()
    time.sleep(0.3)
    os.kill(loop._process.pid, signal.SIGINT)
    time.sleep(0.3)
    assert call.is_alive() and loop._process.is_alive()
    loop.stop()  # what the server's shutdown does
    call.join(5)
    assert result == ["stopped"]


def test_a_station_process_that_dies_is_a_station_fault(loop):
    with pytest.raises(StationFault, match=r"the station process died \(exit code 3\)"):
        loop.perceive(7)


SERVER = """
import functools, sys, threading
from server.loop_process import LoopProcess
from tests.server.scripted import SlowLoop
loop = LoopProcess(functools.partial(SlowLoop, sys.argv[1], sys.argv[2] == "raise"))
threading.Thread(target=loop.execute, args=(0, "descend"), daemon=True).start()
print(loop._process.pid, flush=True)
threading.Event().wait()
"""


def _exited(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")  # a zombie has exited
    except FileNotFoundError:
        return True


@pytest.mark.parametrize("stopped_motion", ["returns", "raise"])
def test_a_killed_server_stops_the_motion_in_flight_at_once_and_the_station_process_exits(tmp_path, stopped_motion):
    # before, the child ran the call in flight to its end (a real motion to its goal, here 10 s)
    # with nothing left to supervise it, and only then found the server gone. A stopped real
    # motion raises MotionStopped: sending that to the dead server broke the pipe out of the
    # handler, and the loop (the robot's connection) was never closed
    log = tmp_path / "loop.log"
    argv = [sys.executable, "-c", SERVER, str(log), stopped_motion]
    with subprocess.Popen(argv, stdout=subprocess.PIPE, text=True) as server:
        child = int(server.stdout.readline())
        try:
            deadline = time.monotonic() + 30
            while not (log.exists() and "execute" in log.read_text()) and time.monotonic() < deadline:
                time.sleep(0.02)  # until the call is in flight in the child
            killed = time.monotonic()
            server.kill()
            deadline = killed + 5
            while not (log.exists() and "close" in log.read_text()) and time.monotonic() < deadline:
                time.sleep(0.02)
            lines = [line.split() for line in log.read_text().splitlines()] if log.exists() else []
            assert [what for what, _ in lines] == ["execute", "stop", "close"], lines
            assert float(lines[1][1]) - killed < 1.0  # stopped within a second, not at the motion's end
            while not _exited(child) and time.monotonic() < deadline:
                time.sleep(0.02)
            assert _exited(child)
        finally:
            if not _exited(child):
                os.kill(child, signal.SIGKILL)
