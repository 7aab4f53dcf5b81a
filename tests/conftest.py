import os
import tempfile

import pytest

pytest_plugins = ["pytester"]      # the replay plugin's own test runs pytest inside pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
if os.environ.get("PYTEST_XDIST_WORKER"):
    # the two test processes share the two cores: a thread each for torch, BLAS and Mesa's
    # rasteriser, or their spinning and rasterising threads oversubscribe the cores
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "LP_NUM_THREADS"):
        os.environ.setdefault(var, "1")
# one phantom cache for the whole run (and for the subprocesses tests start)
os.environ.setdefault("ENDOLIFT_TWIN_CACHE", os.path.join(tempfile.gettempdir(), "endolift-twin-test-cache"))


def pytest_collection_modifyitems(config, items):
    """What needs an X server, Ray or a training run is slow too: `-m "not slow"` is the fast tier."""
    for item in items:
        if any(item.get_closest_marker(m) for m in ("x11", "ray", "training")):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="module")
def colon_twin():
    """A rendering colon twin for one test module (none lives across modules, so no module
    sees what another left in it)."""
    from twin.sim import Twin

    twin = Twin("colon")
    yield twin
    twin.close()


@pytest.fixture(scope="session")
def train_data(tmp_path_factory):
    """Four short colon episodes, two with a triggered retraction: a folder to train on."""
    from sessions import TRIGGERED, plan, record_short
    from twin.sim import Twin

    d = tmp_path_factory.mktemp("train_data")
    with Twin("colon") as twin:
        record_short(twin, d / "s.h5", [plan(0, 1), plan(1, 2, TRIGGERED, trigger_fraction=0.02),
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
