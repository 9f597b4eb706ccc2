"""A fourth objective in one file (toy_objective.py) registers itself and trains on the smoke
preset through the CLI; eval scores it and report gives it its own column, with no other file
of the project touched. It runs in subprocesses only, so this test process's registry keeps
the paper's three methods."""
from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from dreaming_cli.training.checkpoint import load_checkpoint
from dreaming_cli.training.metrics import read_metrics

TESTS = Path(__file__).parent
WITH_TOY = "import toy_objective; from dreaming_cli.cli import main; main()"


def dreaming_with_toy(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(TESTS), os.environ.get("PYTHONPATH")]))}
    return subprocess.run([sys.executable, "-c", WITH_TOY, *args], capture_output=True, text=True,
                          env=env, timeout=300)


def test_a_fourth_objective_registered_in_one_file_trains_through_the_cli(tmp_path):
    run = tmp_path / "run"
    helped = dreaming_with_toy("train", "--help")
    assert helped.returncode == 0 and "next-embedding" in helped.stdout
    done = dreaming_with_toy("train", "cartpole-balance", "--preset", "smoke", "--method", "next-embedding",
                             "--logdir", str(run))
    assert done.returncode == 0, done.stderr
    assert json.loads((run / "config.json").read_text())["objective"]["method"] == "next-embedding"
    trained = [r for r in read_metrics(run / "metrics.jsonl") if "loss/next_embedding" in r]
    assert trained and all(r["loss/next_embedding"] > 0 for r in trained)
    ckpt = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert ckpt["counters"]["finished"] and ckpt["counters"]["step"] == 400
    weight = ckpt["agent"]["objective.predict.weight"]  # its own parameters, trained and saved
    assert weight.shape == (128, 20) and torch.isfinite(weight).all()
    assert any(key.startswith("probe.") for key in ckpt["agent"])  # no decoder of its own
    with np.load(sorted((run / "episodes").glob("*.npz"))[0], allow_pickle=False) as episode:
        assert episode["image"].shape[1:] == (64, 64, 3)  # it does not crop: no larger renders

    scored = dreaming_with_toy("eval", str(run / "checkpoints" / "latest.pt"), "--episodes", "1")
    assert scored.returncode == 0, scored.stderr
    table = dreaming_with_toy("report", str(run), "--format", "csv")
    assert table.returncode == 0, table.stderr
    (row,) = csv.DictReader(io.StringIO(table.stdout))
    assert (row["method"], row["column"], row["task"]) == ("next-embedding", "Next embedding (toy)", "cartpole-balance")
