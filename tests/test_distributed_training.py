"""`train` under torchrun: two CPU processes (gloo), each a half of every batch, give the
one process's losses and weights at the same global batch; rank 0 alone writes the run;
an interrupted two-process run resumes bit for bit. The device each process takes (its
GPU under CUDA: NCCL) is checked for its choice only; CI has no GPU."""

import csv
import shutil
import subprocess
import sys

import pytest
import torch

pytestmark = pytest.mark.training


ARGS = ["--preset", "dummy", "--steps", "10", "--batch-size", "8", "--lr", "1e-3", "--val-every", "5",
        "--ckpt-every", "5", "--loader-workers", "0", "--quiet"]


def _train(train_data, out, processes: int):
    launcher = [] if processes == 1 else ["-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={processes}"]
    r = subprocess.run([sys.executable, *launcher, "-m", "endolift.cli", "train", "--data", str(train_data), "--out",
                        str(out), *ARGS], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def _column(run, name):
    return [float(row[name]) for row in csv.DictReader((run / "metrics.csv").open()) if row[name]]


def _weights(run):
    return torch.load(run / "policy" / "model.pt", weights_only=True)


@pytest.fixture(scope="module")
def runs(train_data, tmp_path_factory):
    root = tmp_path_factory.mktemp("ddp_runs")
    _train(train_data, root / "one", 1)
    _train(train_data, root / "two", 2)
    return root


def test_two_processes_give_the_one_process_result(runs):
    one, two = runs / "one", runs / "two"
    for name in ("loss", "flow", "kl", "val_flow"):
        a, b = _column(one, name), _column(two, name)
        assert len(a) == len(b) and len(a) in (2, 10)
        assert max(abs(x - y) for x, y in zip(a, b)) <= 1e-5, name
    assert _column(two, "step") == list(range(1, 11))                  # one row per step: rank 0 alone writes
    wa, wb = _weights(one), _weights(two)
    assert wa.keys() == wb.keys() and all(torch.allclose(wa[k], wb[k], atol=1e-5, rtol=0) for k in wa)
    assert sorted(p.name for p in (two / "checkpoints").glob("*.pt")) == ["step_000005.pt", "step_000010.pt"]


def test_an_interrupted_two_process_run_resumes_exactly(runs, train_data, tmp_path):
    again = tmp_path / "again"
    shutil.copytree(runs / "two", again)
    (again / "checkpoints" / "step_000010.pt").unlink()
    shutil.rmtree(again / "policy")
    _train(train_data, again, 2)
    wa, wb = _weights(runs / "two"), _weights(again)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert _column(again, "step") == list(range(1, 11))


def test_a_batch_that_does_not_split_is_one_line(train_data, tmp_path):
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node=2",
                        "-m", "endolift.cli", "train", "--data", str(train_data), "--out", str(tmp_path / "r"), *ARGS[:4],
                        "--batch-size", "7", "--quiet"], capture_output=True, text=True, timeout=600)
    assert r.returncode != 0
    assert "error: --batch-size 7 does not split evenly over 2 processes" in r.stderr


def test_each_process_takes_its_own_gpu_where_torch_sees_cuda(monkeypatch):
    from endolift.errors import PolicyError
    from endolift.training.distributed import train_device

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.setenv("LOCAL_RANK", "1")
    assert train_device("auto") == train_device("cuda") == torch.device("cuda", 1)
    assert train_device("cpu") == torch.device("cpu")
    monkeypatch.setenv("LOCAL_RANK", "2")
    with pytest.raises(PolicyError, match=r"process 2 of this node has no GPU of its own \(2 visible\)"):
        train_device("auto")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert train_device("auto") == torch.device("cpu")
    with pytest.raises(PolicyError, match="--device 'gpu' is not one of auto, cpu, cuda"):
        train_device("gpu")


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA GPU")
def test_asking_for_a_gpu_where_there_is_none_is_one_line(train_data, tmp_path):
    r = subprocess.run([sys.executable, "-m", "endolift.cli", "train", "--data", str(train_data), "--out",
                        str(tmp_path / "r"), *ARGS, "--device", "cuda"], capture_output=True, text=True, timeout=600)
    assert r.returncode != 0 and not (tmp_path / "r" / "checkpoints").exists()
    assert r.stderr.strip().splitlines()[-1] == "error: --device cuda: torch sees no CUDA GPU on this machine"
