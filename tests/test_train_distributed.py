"""Data-parallel training: two CPU processes under torchrun (gloo)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from flex2anim.model import load_model
from flex2anim.training.trainer import load_training_state

from _train_helpers import TINY_SETTINGS, tiny_clip_file


@pytest.mark.slow
def test_two_cpu_processes_train_under_torchrun(tmp_path) -> None:
    data = tiny_clip_file(tmp_path / "clips.npz")
    run = tmp_path / "run"
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
        "-m", "flex2anim", "train", "--data", data, "--out", str(run), "--device", "cpu", "--no-progress",
        "--epochs", "2",
    ]
    for item in TINY_SETTINGS:
        command += ["--set", item]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(command, capture_output=True, text=True, timeout=240, env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    state = load_training_state(run / "checkpoint.pt")
    assert json.loads(state["counters"])["step"] == 4
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if r["split"] == "train"] == [1, 2, 3, 4]  # rank 0 alone logs
    assert [r["split"] for r in records].count("val") == 2
    assert load_model(run / "model_last.pt").config.channels == 16
    assert result.stdout.count("trained 4 steps") == 1  # rank 0 alone reports
