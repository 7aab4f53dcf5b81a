"""Helper processes: stopping one that serves requests over a pipe (the pipelined twin's
renderer, the runtime's inference process), and keeping a worker's C output off stdout."""

from __future__ import annotations

import os


def silence_stdout() -> None:
    """This process says nothing on stdout (fd 1): PyBullet and Mesa print banners from C at
    odd frames and as they close, and the parent's stdout may be --json. Errors go to stderr."""
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    os.close(null)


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
