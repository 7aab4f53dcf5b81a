"""PyBullet and its EGL plugin print banners from C straight to the process's stdout,
which would corrupt `--json` output. `c_output_silenced()` points file descriptors 1
and 2 at /dev/null for the duration."""

from __future__ import annotations

import contextlib
import os
import sys


@contextlib.contextmanager
def c_output_silenced():
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved + [null]:
            os.close(fd)


with c_output_silenced():
    import pybullet  # noqa: E402,F401  (the import prints the build banner)
