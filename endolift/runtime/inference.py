"""How the runtime gets its chunks: one planning request at a time, polled once per
control step.

- `ProcessInference` runs the policy in its own process beside the control loop (the
  deployment: the loop keeps 20 Hz, a plan lands whenever it is done). A process, not a
  thread: PyBullet holds the GIL while it steps and renders, which stretched a 70 ms
  chunk to about 900 ms when inference ran in a thread of the same process.
- `ThreadedInference`: the same in a thread, for policies that only live in memory.
- `LockstepInference` runs it inline and releases the result a fixed number of control
  steps after its frame, so closed-loop trials are reproducible on any machine."""

from __future__ import annotations

import multiprocessing as mp
import queue
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from endolift.errors import PolicyError
from twin.processes import stop_serving


@dataclass(frozen=True)
class PlanRequest:
    step: int                       # control step of the frame
    rgb: np.ndarray                 # [H, W, 3] uint8
    instructions: tuple[str, ...]   # planned together, one chunk each (active first)
    prev_action: np.ndarray         # [3] last executed action, motor units
    seed: int
    proprio: np.ndarray | None = None   # [6] the robot's proprioception (`endolift.policy.proprio`), if it uses it
    route: np.ndarray | None = None     # [3] the route cue (`twin.route`), if it uses it


@dataclass
class PlanResult:
    request: PlanRequest | None     # None: the planner died before answering
    chunks: np.ndarray | None       # [len(instructions), H, 3] motor units
    error: str | None               # what went wrong (an exception, non-finite output)
    latency_s: float                # inference wall time


Planner = Callable[[PlanRequest], np.ndarray]


def chunk_planner(policy) -> Planner:
    """All instructions of a request from the same frame, as one batch."""
    def plan(req: PlanRequest) -> np.ndarray:
        n = len(req.instructions)
        return policy.predict(np.stack([req.rgb] * n), list(req.instructions), req.prev_action, seed=req.seed,
                              proprio=req.proprio, route=req.route).motor
    return plan


def run_plan(plan: Planner, req: PlanRequest) -> PlanResult:
    t0 = time.perf_counter()
    try:
        chunks = np.asarray(plan(req), dtype=np.float64)
        error = None if np.all(np.isfinite(chunks)) else "the policy returned non-finite actions"
    except Exception as e:  # noqa: BLE001  (any policy failure is a fault the controller handles)
        chunks, error = None, f"the policy raised {type(e).__name__}: {e}"
    return PlanResult(req, chunks if error is None else None, error, time.perf_counter() - t0)


class ThreadedInference:
    def __init__(self, plan: Planner):
        self._plan = plan
        self._requests: queue.Queue = queue.Queue()
        self._results: queue.Queue = queue.Queue()
        self.busy = False
        self._thread = threading.Thread(target=self._run, name="endolift-inference", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (req := self._requests.get()) is not None:
            self._results.put(run_plan(self._plan, req))

    def submit(self, req: PlanRequest) -> None:
        assert not self.busy, "one planning request at a time"
        self.busy = True
        self._requests.put(req)

    def poll(self, step: int | None = None) -> PlanResult | None:
        try:
            res = self._results.get_nowait()
        except queue.Empty:
            return None
        self.busy = False
        return res

    def close(self) -> None:
        self._requests.put(None)
        self._thread.join(timeout=30)


def _serve(conn, spec: str, threads: int | None) -> None:
    import faulthandler

    import torch

    faulthandler.enable()

    from endolift.policies import load_policy

    if threads:
        torch.set_num_threads(threads)
    try:
        plan = chunk_planner(load_policy(spec))
    except Exception as e:  # noqa: BLE001  (reported to the parent, which raises it)
        conn.send(("error", f"{type(e).__name__}: {e}"))
        return
    conn.send(("ready", None))
    while (req := conn.recv()) is not None:
        conn.send(run_plan(plan, req))


class ProcessInference:
    def __init__(self, spec: str, threads: int | None = 1, start_timeout_s: float = 180.0):
        """`spec`: what `endolift.policies.load_policy` builds the policy from (a folder, module:Class)."""
        ctx = mp.get_context("spawn")        # no fork after PyBullet, EGL and open3d have started threads
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, str(spec), threads),
                                 name="endolift-inference", daemon=True)
        self._proc.start()
        child.close()
        try:
            if not self._conn.poll(start_timeout_s):
                raise PolicyError(f"the inference process did not load {spec} in {start_timeout_s:.0f} s")
            kind, msg = self._conn.recv()
        except (EOFError, OSError):
            kind, msg = "error", f"it exited (code {self._proc.exitcode})"
        except PolicyError:
            self.close()
            raise
        if kind != "ready":
            self.close()
            raise PolicyError(f"the inference process could not load {spec}: {msg}")
        self.busy = False

    def submit(self, req: PlanRequest) -> None:
        assert not self.busy, "one planning request at a time"
        self.busy = True
        try:
            self._conn.send(req)
        except (BrokenPipeError, OSError):    # already dead: the next poll reports it
            pass

    def poll(self, step: int | None = None) -> PlanResult | None:
        if not self.busy:
            return None
        if not self._conn.poll():
            if self._proc.is_alive():
                return None
            self.busy = False
            return PlanResult(None, None, f"the inference process died (exit code {self._proc.exitcode})", 0.0)
        self.busy = False
        try:
            return self._conn.recv()
        except (EOFError, OSError):           # the process died mid-plan: a fault like any other
            self._proc.join(timeout=5)
            return PlanResult(None, None, f"the inference process died (exit code {self._proc.exitcode})", 0.0)

    def close(self) -> None:
        stop_serving(self._proc, self._conn)


class LockstepInference:
    """The plan is computed at submit and handed out by the poll `delay_steps` control
    steps after its frame (0: the same step)."""

    def __init__(self, plan: Planner, delay_steps: int):
        if delay_steps < 0:
            raise ValueError(f"lockstep delay must be >= 0 control steps, got {delay_steps}")
        self._plan, self.delay_steps = plan, delay_steps
        self._pending: PlanResult | None = None
        self.busy = False

    def submit(self, req: PlanRequest) -> None:
        assert not self.busy, "one planning request at a time"
        self.busy = True
        self._pending = run_plan(self._plan, req)

    def poll(self, step: int | None = None) -> PlanResult | None:
        res = self._pending
        if res is None or (step is not None and step < res.request.step + self.delay_steps):
            return None
        self._pending, self.busy = None, False
        return res

    def close(self) -> None:
        self._pending, self.busy = None, False
