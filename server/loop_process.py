"""A station's placement loop in its own process.

Physics, rendering, perception and planning hold the GIL for long stretches; in the API's process
they would stall every request behind them. The state machine stays in the server; each call it
makes (perceive, plan, execute, verify, scene, summary) goes over a pipe to a child process that
owns the loop, and the planner's per-generation progress comes back over the same pipe while
`plan` runs. `stop()` (abort) does not wait for the call in flight: it sets an event that a
thread in the child turns into `loop.stop()` at once. A child whose server dies stops the loop
the same way, within 50 ms, then finds the pipe closed, closes the loop and exits.
"""

from __future__ import annotations

import multiprocessing as mp
import pickle
import signal
import threading
import warnings
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from core.catalog import CatalogWarning
from robot.loop import PlanOutcome, SceneView, StationFault

#: seconds to wait for the child to build its loop (imports, simulator, catalog)
START_TIMEOUT = 120.0


def _portable(err: BaseException) -> BaseException:
    """The exception itself if it pickles, else a RuntimeError that says what it was."""
    try:
        pickle.loads(pickle.dumps(err))
        return err
    except Exception:
        return RuntimeError(f"{type(err).__name__}: {err}")


def _child(conn: Connection, stop: Any, make: Callable[[], Any]) -> None:
    # the console warned about its catalog when it loaded it: not again in every order's log
    warnings.simplefilter("ignore", CatalogWarning)
    # Ctrl-C in a terminal reaches the whole process group: here a KeyboardInterrupt would end the
    # call in flight wherever it stood (a real motion's polling loop included) before the server's
    # shutdown, which stops the loop through `stop` and then closes it, could do so in order
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        loop = make()
    except BaseException as err:
        conn.send(("raise", _portable(err)))
        return
    conn.send(("ready", None))
    closing = threading.Event()
    server = mp.parent_process()

    def watch_stop() -> None:
        while not closing.is_set():
            if stop.wait(0.05):
                stop.clear()
                loop.stop()
            elif server is not None and not server.is_alive():
                # the server was killed (SIGKILL, out of memory): nothing supervises the arm any
                # more, so it stops now, not at the end of the motion in flight; the call then
                # finds the pipe closed and the loop is closed (the robot let go of)
                loop.stop()
                return

    threading.Thread(target=watch_stop, name="densepack-stop", daemon=True).start()
    closed = False
    try:
        while True:
            try:
                name, args = conn.recv()
            except (EOFError, OSError):
                break  # the server is gone
            try:
                if name == "plan":
                    k, seed = args
                    result = loop.plan(k, seed, lambda p: conn.send(("progress", p)))
                else:
                    result = getattr(loop, name)(*args)
                reply: tuple[str, Any] = ("ok", result)
            except (BrokenPipeError, EOFError, OSError):
                break
            except BaseException as err:  # a motion the dead server's stop cut short raises too
                reply = ("raise", _portable(err))
            closed = name == "close"
            try:
                conn.send(reply)
            except (BrokenPipeError, EOFError, OSError):
                break
            if closed:
                return
    finally:
        closing.set()
        if not closed:  # the server is gone or the loop failed: the devices are let go of all the same
            loop.close()


class LoopProcess:
    """An OrderLoop (see server.runner) served from a child process; same methods, same results.
    `make` must pickle (a module-level function, or a functools.partial of one)."""

    def __init__(self, make: Callable[[], Any]) -> None:
        ctx = mp.get_context("spawn")  # a clean interpreter: no copied threads or simulator state
        self._conn, child = ctx.Pipe()
        self._stop = ctx.Event()
        self._process = ctx.Process(target=_child, args=(child, self._stop, make), name="densepack-loop", daemon=True)
        self._process.start()
        child.close()
        self._closed = False
        if not self._conn.poll(START_TIMEOUT):
            self._process.kill()
            raise StationFault(f"the station process did not start within {START_TIMEOUT:.0f} s")
        self._receive(None)

    def _receive(self, progress: Callable[[dict[str, Any]], None] | None) -> Any:
        while True:
            try:
                kind, value = self._conn.recv()
            except (EOFError, OSError):
                self._process.join(timeout=5)  # for its exit code
                code = self._process.exitcode
                raise StationFault(f"the station process died (exit code {code})") from None
            if kind == "progress":
                if progress is not None:
                    progress(value)
                continue
            if kind == "raise":
                raise value
            return value

    def _call(self, name: str, *args: Any, progress: Callable[[dict[str, Any]], None] | None = None) -> Any:
        self._conn.send((name, args))
        return self._receive(progress)

    def perceive(self, k: int) -> str | None:
        return self._call("perceive", k)

    def plan(self, k: int, seed: int, progress: Callable[[dict[str, Any]], None]) -> PlanOutcome:
        return self._call("plan", k, seed, progress=progress)

    def execute(self, k: int, phase: str) -> str | None:
        return self._call("execute", k, phase)

    def verify(self, k: int, failure: str | None) -> dict[str, Any]:
        return self._call("verify", k, failure)

    def scene(self) -> SceneView:
        return self._call("scene")

    def summary(self) -> dict[str, Any]:
        return self._call("summary")

    def stop(self) -> None:
        """Abort: the child stops the robot now, whatever call is in flight."""
        self._stop.set()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self._process.is_alive():
                self._call("close")
        except (StationFault, BrokenPipeError, OSError):
            pass
        finally:
            self._conn.close()
            self._process.join(timeout=30)
            if self._process.is_alive():
                self._process.kill()
