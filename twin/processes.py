"""Stopping a helper process that serves requests over a pipe (the pipelined twin's
renderer, the runtime's inference process): ask it to end, then make sure it did."""

from __future__ import annotations


def stop_serving(proc, conn, timeout_s: float = 10.0) -> None:
    """Send the end-of-requests marker (None), wait, kill it if it hangs, close the pipe."""
    try:
        conn.send(None)
    except (BrokenPipeError, OSError):      # already gone
        pass
    proc.join(timeout=timeout_s)
    if proc.is_alive():
        proc.kill()
        proc.join(timeout=5)
    conn.close()
