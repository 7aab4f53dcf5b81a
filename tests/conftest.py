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
def x_display():
    """A real X server (Xvfb); the test is skipped, with the reason, where none starts."""
    from xdisplay import XDisplay

    try:
        display = XDisplay()
    except (RuntimeError, OSError) as e:
        pytest.skip(f"no X server: {e}")
    yield display
    display.close()
