import os
import tempfile

import pytest

pytest_plugins = ["pytester"]      # the replay plugin's own test runs pytest inside pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
# one phantom cache for the whole run (and for the subprocesses tests start)
os.environ.setdefault("ENDOLIFT_TWIN_CACHE", os.path.join(tempfile.gettempdir(), "endolift-twin-test-cache"))


@pytest.fixture(scope="session")
def colon_twin():
    from twin.sim import Twin

    twin = Twin("colon")
    yield twin
    twin.close()


@pytest.fixture(scope="session")
def train_data(colon_twin, tmp_path_factory):
    """Four short colon episodes, two with a triggered retraction: a folder to train on."""
    from sessions import TRIGGERED, plan, record_short

    d = tmp_path_factory.mktemp("train_data")
    record_short(colon_twin, d / "s.h5", [plan(0, 1), plan(1, 2, TRIGGERED, trigger_fraction=0.02),
                                         plan(2, 3), plan(3, 4, TRIGGERED, trigger_fraction=0.02)], max_steps=24)
    return d


@pytest.fixture(scope="session")
def x_display():
    """A real X server (Xvfb); the test is skipped, with the reason, where none starts."""
    from xdisplay import XDisplay

    try:
        display = XDisplay()
    except (RuntimeError, OSError) as e:
        pytest.skip(f"no X server: {e}")
    yield display
    display.close()



SWMR_WRITER = """
import sys, time, h5py
f = h5py.File(sys.argv[1], "w", libver="latest")
d = f.create_dataset("x", (0, 4), maxshape=(None, 4), chunks=(16, 4), dtype="f4")
f.swmr_mode = True
for i in range(50):
    d.resize((i + 1, 4)); d[i] = i; d.flush()
print("flushed", flush=True)
time.sleep(120)
"""


@pytest.fixture
def live_h5_writer(tmp_path):
    """A process writing tmp_path/killed.h5 in SWMR mode, 50 rows (x[i] = i) flushed: (path, process)."""
    import subprocess
    import sys

    path = tmp_path / "killed.h5"
    proc = subprocess.Popen([sys.executable, "-c", SWMR_WRITER, str(path)], stdout=subprocess.PIPE)
    assert proc.stdout.readline().strip() == b"flushed"
    yield path, proc
    proc.kill()
    proc.wait()


@pytest.fixture
def crash_left_h5(live_h5_writer):
    """The same file after its writer was killed with SIGKILL."""
    path, proc = live_h5_writer
    proc.kill()
    proc.wait()
    return path
