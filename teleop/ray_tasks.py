"""Episodes and trials as Ray tasks, for `record --ray` and `eval closed-loop --ray`
(the optional extra: `pip install -e ".[ray]"`).

Each task is what a local worker process would run (a part file of recording, a
closed-loop trial), in a Ray worker process that keeps its twin between tasks; the
results come back in the order they were asked for, so a run gives what the local pool
gives. Tasks write into the output folder themselves: on a cluster it must be storage
every node sees, and every node needs this package installed."""

from __future__ import annotations

from typing import Callable, Sequence

from teleop.errors import SessionError


def connect(address: str):
    """Ray, connected to the cluster at `address` ("auto": the one this machine belongs to)."""
    try:
        import ray
    except ImportError:
        raise SessionError("--ray needs Ray, the optional extra: pip install -e \".[ray]\"") from None
    if not ray.is_initialized():
        try:
            # the workers' own output (PyBullet's banners, their bars) stays in Ray's logs
            ray.init(address=address, log_to_driver=False)
        except ConnectionError as e:
            raise SessionError(f"no Ray cluster at {address!r}: {e}") from None
    return ray


def run_tasks(fn: Callable, calls: Sequence[tuple], address: str, *, progress=None,
              on_done: Callable | None = None) -> list:
    """`fn(*args)` for each `args` in `calls` as Ray tasks of one CPU each; returns their
    results in the order of `calls`. With `progress`, each task gets a queue as its last
    argument and what it puts there reaches `progress.put`; `on_done(result)` is called
    as each task finishes."""
    ray = connect(address)
    from ray.util.queue import Empty, Queue

    queue = Queue() if progress is not None else None
    task = ray.remote(num_cpus=1)(fn)
    refs = [task.remote(*args, *((queue,) if queue is not None else ())) for args in calls]
    results, pending = {}, list(refs)

    def drain():
        while queue is not None:
            try:
                progress.put(queue.get_nowait())
            except Empty:
                return

    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            drain()
            for ref in done:
                results[ref] = ray.get(ref)
                if on_done is not None:
                    on_done(results[ref])
        drain()
    finally:
        for ref in pending:             # a task failed: the others are not waited for
            ray.cancel(ref)
        if queue is not None:
            queue.shutdown()
    return [results[ref] for ref in refs]
