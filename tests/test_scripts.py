"""The scripts: no script writes into the shipped checkpoints but through its `--ship`
step, and the research probes (`scripts/research/`) still run, on small inputs."""

import json
import re
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p for p in (ROOT / "scripts").rglob("*") if p.suffix in (".sh", ".py"))


def _run(*args, timeout=600):
    return subprocess.run(list(args), capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def test_only_a_ship_step_touches_the_shipped_checkpoints():
    shipping = []
    for path in SCRIPTS:
        lines = path.read_text().splitlines()
        in_ship = False
        for n, line in enumerate(lines, 1):
            code = line.split("#", 1)[0]
            if re.match(r"\s*if \(\(SHIP\)\); then", code):
                in_ship = True
            elif in_ship and code.strip() == "fi":
                in_ship = False
            writes = re.search(r"\b(cp|mv|rm|mkdir|tee)\b|>", code)
            if "endolift/checkpoints" in code:
                assert re.match(r"\s*(SHIPPED|TEACHER)=", code) or not writes, f"{path.name}:{n}: {line}"
            if "$SHIPPED" in code or "${SHIPPED}" in code:
                assert in_ship or not writes, f"{path.name}:{n} writes the shipped checkpoint outside --ship"
                shipping.append(path.name)
    assert sorted(set(shipping)) == ["distill_realtime.sh", "train_baselines.sh", "train_recipe.sh"]


@pytest.mark.parametrize("script", ["train_recipe.sh", "distill_realtime.sh"])
def test_a_recipe_refuses_an_unknown_option_before_doing_anything(script):
    r = _run("bash", f"scripts/{script}", "--shipp")
    assert r.returncode == 2 and r.stderr.strip().endswith("unknown option --shipp (the only one is --ship)")
    assert r.stdout == ""


@pytest.mark.slow
def test_the_language_probe_runs(tmp_path):
    r = _run(sys.executable, "scripts/research/probe_language.py", "--steps", "2", "--batch", "4", "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert out["steps"] == 2 and 0.0 <= out["heldout"]["all"] <= 1.0


@pytest.mark.slow
def test_the_stomach_turn_probe_runs(tmp_path):
    png, report = tmp_path / "turn.png", tmp_path / "turn.json"
    r = _run(sys.executable, "scripts/research/probe_stomach_turn.py", "--max-steps", "40", "--at-mm", "5,20",
             "--out", str(png), "--json", str(report))
    assert r.returncode == 0, r.stderr[-2000:]
    assert cv2.imread(str(png)).shape == (240, 480, 3)
    assert "policy" in json.loads(report.read_text())


@pytest.mark.slow
def test_the_trial_frames_tool_runs(tmp_path):
    png = tmp_path / "frames.png"
    r = _run(sys.executable, "scripts/research/trial_frames.py", "recordings/lung_seed1_part0.h5", "--steps", "0,30",
             "--out", str(png))
    assert r.returncode == 0, r.stderr[-2000:]
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert [row["step"] for row in rows] == [0, 30] and cv2.imread(str(png)).shape == (240, 480, 3)
