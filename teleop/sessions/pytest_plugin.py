"""pytest plugin: every session file in the configured folders becomes one replay test.

    # pyproject.toml
    [tool.pytest.ini_options]
    replay_sessions = ["recordings", "my_suite/sessions"]
    replay_tolerance_mm = "0"          # optional; bend tolerance: replay_bend_tolerance_deg
    replay_frame_tolerance = "0"       # optional: grey levels a replayed frame's pixel may differ by

or `pytest --replay-sessions path/to/folder`. Sessions with frames are replayed with
the frames compared too. A failure names the episode, the first
step and the quantity that drifted, e.g.

    episode 1, step 137: tip position drifted 0.412 mm from the recording (tolerance 0 mm)

A real-robot session (`teleop.real_session`) is driven through the twin as `compare`
does, with its recorded latency and scales (attribute `regression_drive`), and fails
when the twin's mean frame similarity falls below the floor it was stored with
(attribute `regression_ssim_min`):

    colon_real.h5: the twin's mean SSIM against the real frames is 0.41, below its floor 0.95

Installed with endolift-twin (entry point `pytest11`), inactive until configured."""

from __future__ import annotations

from pathlib import Path

import pytest


def pytest_addoption(parser):
    parser.addini("replay_sessions", "folders whose *.h5 session files are replayed as tests", type="paths",
                  default=[])
    parser.addini("replay_tolerance_mm", "tip deviation (mm) a replay may reach", default="0")
    parser.addini("replay_bend_tolerance_deg", "bend deviation (deg) a replay may reach", default="0")
    parser.addini("replay_frame_tolerance", "grey levels a replayed frame's pixel may differ by (frames recorded "
                  "on another CPU type)", default="0")
    parser.addoption("--replay-sessions", action="append", default=[], metavar="DIR",
                     help="replay every session file (*.h5) under DIR as a test")


def _folders(config) -> list[Path]:
    return [Path(p).resolve() for p in config.getini("replay_sessions")] + \
           [Path(p).resolve() for p in config.getoption("replay_sessions")]


def pytest_collect_file(file_path: Path, parent):
    if file_path.suffix != ".h5":
        return None
    p = file_path.resolve()
    if any(folder == p.parent or folder in p.parents for folder in _folders(parent.config)):
        return SessionFile.from_parent(parent, path=file_path)
    return None


class ReplayDrift(Exception):
    pass


class SessionFile(pytest.File):
    def collect(self):
        yield ReplayItem.from_parent(self, name="replay")


class ReplayItem(pytest.Item):
    def runtest(self):
        from teleop.real.regression import is_real_session, replay_real

        if is_real_session(self.path):
            result = replay_real(self.path)
            self.user_properties.append(("ssim_mean", result.ssim_mean))
            if not result.ok:
                raise ReplayDrift(result.describe())
            return
        from teleop.sessions.replay import replay_session

        cfg = self.config
        report = replay_session(self.path, tolerance_mm=float(cfg.getini("replay_tolerance_mm")),
                                bend_tolerance_deg=float(cfg.getini("replay_bend_tolerance_deg")), frames=None,
                                frame_tolerance=float(cfg.getini("replay_frame_tolerance")))
        if not report.ok:
            raise ReplayDrift(report.first_drift.describe())
        self.user_properties.append(("max_tip_dev_mm", report.max_tip_dev_mm))

    def repr_failure(self, excinfo):
        from twin.errors import TwinError

        if isinstance(excinfo.value, ReplayDrift):
            return f"{self.path.name}: {excinfo.value}"
        if isinstance(excinfo.value, TwinError):
            return f"{self.path.name}: cannot be replayed: {excinfo.value}"
        return super().repr_failure(excinfo)

    def reportinfo(self):
        return self.path, None, f"replay {self.path.name}"
