"""`record --ray auto` and `eval closed-loop --ray auto` on a local Ray instance of 2 CPUs
(started as a user starts one, `ray start --head`) give what the local worker pool
gives: the same summary, the same recorded actions, the same trial outcomes."""

import json
import os
import secrets
import subprocess
import sys

import h5py
import numpy as np
import pytest

pytestmark = [pytest.mark.ray, pytest.mark.xdist_group("ray")]   # one Ray instance at a time

pytest.importorskip("ray", reason="the optional extra .[ray] is not installed")

# Ray since 2.61 starts a cluster only with an authentication token, which every node and
# client shares; the instance and our CLI get one through the environment (older Ray ignores it)
ENV = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_TOKEN": secrets.token_hex(32)}


def _cli(*args, ok=(0,)):
    r = subprocess.run([sys.executable, "-m", "endolift.cli", *args], capture_output=True, text=True, timeout=900,
                       env=ENV)
    assert r.returncode in ok, r.stderr[-3000:]
    return r


@pytest.fixture(scope="module")
def cluster():
    ray = [sys.executable, "-m", "ray.scripts.scripts"]
    r = subprocess.run([*ray, "start", "--head", "--num-cpus", "2", "--include-dashboard", "false",
                        "--disable-usage-stats"], capture_output=True, text=True, timeout=180, env=ENV)
    assert r.returncode == 0, r.stderr[-2000:]
    yield
    subprocess.run([*ray, "stop", "--force"], capture_output=True, timeout=120, env=ENV)


def _summary(folder):
    s = json.loads(next(folder.glob("*_summary.json")).read_text())
    s.pop("sheet")
    return s


def test_record_on_ray_gives_the_local_recording(cluster, tmp_path):
    args = ["record", "--phantom", "colon", "--episodes", "3", "--max-steps", "60", "--json", "--quiet"]
    # exit status 1: not every episode reached its end in 60 steps (a result, the same both ways)
    a = _cli(*args, "--out", str(tmp_path / "local"), ok=(0, 1))
    b = _cli(*args, "--out", str(tmp_path / "ray"), "--ray", "auto", ok=(0, 1))
    assert a.returncode == b.returncode and a.stdout.replace("local", "ray") == b.stdout
    local, remote = _summary(tmp_path / "local"), _summary(tmp_path / "ray")
    assert local == remote and len(local["episodes"]) == 3 and len(local["files"]) == 2
    for name in local["files"]:
        with h5py.File(tmp_path / "local" / name) as a, h5py.File(tmp_path / "ray" / name) as b:
            assert a["steps/action"].shape[0] > 0
            assert np.array_equal(a["steps/action"][:], b["steps/action"][:])
            assert np.array_equal(a["steps/tip_pos"][:], b["steps/tip_pos"][:])


def test_closed_loop_on_ray_gives_the_local_outcomes(cluster, tmp_path):
    args = ["eval", "closed-loop", "--phantoms", "colon", "--trials", "1", "--json", "--quiet"]
    local = json.loads(_cli(*args, "--out", str(tmp_path / "local")).stdout)
    remote = json.loads(_cli(*args, "--out", str(tmp_path / "ray"), "--ray", "auto").stdout)
    assert local["cells"] == remote["cells"] and local["overall"] == remote["overall"]
    timing = {"wall_s", "inference_ms_median", "session"}
    assert len(local["trials"]) == 2
    for a, b in zip(local["trials"], remote["trials"]):
        assert {k: v for k, v in a.items() if k not in timing} == {k: v for k, v in b.items() if k not in timing}
        assert os.path.exists(b["session"]) and b["session"].startswith(str(tmp_path / "ray"))


def test_without_ray_the_flag_is_one_line(monkeypatch):
    from teleop.errors import SessionError
    from teleop.ray_tasks import connect

    monkeypatch.setitem(sys.modules, "ray", None)          # as on a machine without the extra
    with pytest.raises(SessionError, match=r'--ray needs Ray, the optional extra: pip install -e "\.\[ray\]"'):
        connect("auto")
