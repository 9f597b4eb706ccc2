"""`dreaming train` and `dreaming eval` end to end on the smoke preset, and the checkpoint round trip."""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from dreaming_cli import provenance
from dreaming_cli import methods as objectives
from dreaming_cli.cli import main
from dreaming_cli.config import build_config
from dreaming_cli.training.checkpoint import load_checkpoint
from dreaming_cli.training.metrics import read_metrics
from dreaming_cli.training.restore import restore_agent
from dreaming_cli.training.run_dir import RunDir
from dreaming_cli.parts import built_trainer


def dreaming(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dreaming_cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


@pytest.fixture(scope="module")
def smoke_runs(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("runs")
    runs = {}
    for method in objectives.names():
        run = root / method
        done = dreaming("train", "cartpole-balance", "--preset", "smoke", "--method", method,
                        "--logdir", str(run))
        assert done.returncode == 0, done.stderr
        runs[method] = run
    return runs


@pytest.mark.parametrize("method", objectives.names())
def test_smoke_training_writes_the_run_directory(smoke_runs, method):
    run = RunDir(smoke_runs[method])
    config = json.loads(run.config.read_text())
    assert config["objective"]["method"] == method and config["task"] == "cartpole-balance"
    episodes = sorted(run.episodes.glob("*.npz"))
    assert len(episodes) == 4  # 400 env steps / 100 per smoke episode
    with np.load(episodes[0], allow_pickle=False) as ep:
        size = 72 if method == "dreaming" else 64  # stored larger where the objective crops
        assert ep["image"].shape == (51, size, size, 3) and ep["image"].dtype == np.uint8
    assert list(run.root.glob("tensorboard/events.out.tfevents.*"))
    rows = read_metrics(run.metrics)
    assert [r["step"] for r in rows] == sorted(r["step"] for r in rows)
    trained = [r for r in rows if "loss/model" in r]
    assert trained and all(np.isfinite(r["loss/model"]) for r in trained)
    if method == "dreaming":
        assert {"loss/nce_0", "loss/nce_3", "loss/kl_3"} <= set(trained[-1])
    final = load_checkpoint(run.checkpoints / "latest.pt")
    assert final["counters"]["finished"] and final["counters"]["step"] == 400
    assert rows[-1]["final"] == 1.0 and len(rows[-1]["eval/returns"]) == 1
    [entry] = provenance.read(run.root)
    assert entry["event"] == "start" and entry["resumed_from"] is None
    assert entry["device"] == "cpu" and entry["precision"] == "float32" and entry["torch_threads"] >= 1
    assert entry["torch"] == torch.__version__ and entry["mujoco"] and entry["dm_control"]
    head = subprocess.run(["git", "-C", str(provenance.package_root()), "rev-parse", "HEAD"],
                          capture_output=True, text=True)
    if head.returncode == 0:  # an editable install of a checkout: its commit, not just the version
        assert entry["code"]["commit"] == head.stdout.strip() and isinstance(entry["code"]["dirty"], bool)
    assert entry["cpu"]["model"] and entry["cpu"]["cores_usable"] >= 1
    assert entry["gl"]["backend"] in ("egl", "osmesa") and entry["gl"]["renderer"], entry["gl"]


def test_extending_a_finished_run_keeps_the_agent_it_ended_with(smoke_runs, tmp_path):
    """A larger --steps goes on from the finished checkpoint and rotates step files away
    (keep_checkpoints), but the 400-step run's final agent stays as final_000000400.pt. The
    thread count may change on resume (another machine), other settings may not. A final_ link
    a kill kept from being made (between the final save and the link) is made on resume."""
    run = tmp_path / "run"
    shutil.copytree(smoke_runs["dreamer"], run)
    before = load_checkpoint(run / "checkpoints" / "final_000000400.pt")
    made = smoke_runs["dreamer"] / "checkpoints"  # the run's own files (a copy breaks hard links)
    assert os.path.samefile(made / "final_000000400.pt", made / "step_000000400.pt")
    (run / "checkpoints" / "final_000000400.pt").unlink()
    done = dreaming("train", "cartpole-balance", "--preset", "smoke", "--method", "dreamer",
                    "--steps", "1000", "--set", "train.keep_checkpoints=2", "--logdir", str(run))
    assert done.returncode == 2 and "keep_checkpoints" in done.stderr  # not a setting a resume changes
    done = dreaming("train", "cartpole-balance", "--preset", "smoke", "--method", "dreamer",
                    "--steps", "1000", "--set", "train.threads=1", "--logdir", str(run))
    assert done.returncode == 0, done.stderr
    assert json.loads((run / "config.json").read_text())["train"]["threads"] == 1
    ckpts = run / "checkpoints"
    assert sorted(p.name for p in ckpts.glob("step_*.pt")) == [
        "step_000000600.pt", "step_000000800.pt", "step_000001000.pt"]
    assert sorted(p.name for p in ckpts.glob("final_*.pt")) == ["final_000000400.pt", "final_000001000.pt"]
    kept = load_checkpoint(ckpts / "final_000000400.pt")
    assert kept["counters"] == before["counters"] and kept["counters"]["step"] == 400
    assert all(torch.equal(kept["agent"][k], before["agent"][k]) for k in before["agent"])
    assert load_checkpoint(ckpts / "final_000001000.pt")["counters"]["finished"]
    assert [r["step"] for r in read_metrics(run / "metrics.jsonl") if "final" in r] == [400, 1000]
    entries = provenance.read(run)  # the refused resume wrote nothing; the one that ran, its entry
    assert [e["event"] for e in entries] == ["start", "resume"]
    assert entries[1]["torch_threads"] == 1 and entries[1]["resumed_from"].endswith(".pt")


@pytest.mark.parametrize("method", objectives.names())
def test_eval_scores_a_checkpoint_reproducibly(smoke_runs, method, tmp_path):
    ckpt = smoke_runs[method] / "checkpoints" / "latest.pt"
    outs = []
    for name in ("a.json", "b.json"):
        done = dreaming("eval", str(ckpt), "--episodes", "2", "--seed", "7", "--json", str(tmp_path / name))
        assert done.returncode == 0, done.stderr
        assert "mean ± std" in done.stdout
        outs.append(json.loads((tmp_path / name).read_text()))
    assert outs[0]["returns"] == outs[1]["returns"] and len(outs[0]["returns"]) == 2
    assert outs[0]["mean"] == pytest.approx(np.mean(outs[0]["returns"]))
    assert outs[0]["std"] == pytest.approx(np.std(outs[0]["returns"]))


def test_eval_action_picks_the_policy_scored(smoke_runs, tmp_path):
    """--action: the run's own eval action by default; mean and sample-mode are deterministic
    policies of one actor (the same seed scores them the same twice); explore is the training
    episodes' noisy policy, reproducible under the seed too."""
    ckpt = smoke_runs["dreaming"] / "checkpoints" / "latest.pt"
    scores = {}
    for action in ("run", "mean", "sample-mode", "explore", "explore"):
        out = tmp_path / f"{action}.json"
        # in process: the same command without five interpreter starts (the bad choice below
        # goes through the real entry point)
        done = CliRunner().invoke(main, ["eval", str(ckpt), "--episodes", "2", "--seed", "3", "--action", action,
                                         "--json", str(out)])
        assert done.exit_code == 0, done.output
        result = json.loads(out.read_text())
        assert result["action"] == ("mean" if action == "run" else action)  # the smoke preset's eval_action
        scores.setdefault(action, []).append(result["returns"])
    assert scores["run"] == scores["mean"]
    assert scores["explore"][0] == scores["explore"][1]
    bad = dreaming("eval", str(ckpt), "--action", "greedy")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr


@pytest.mark.parametrize("method", objectives.names())
def test_save_load_act_round_trip_gives_identical_actions(method, tmp_path):
    cfg = build_config("smoke", {"objective.method": method, "train.steps": 200})
    with built_trainer(cfg, RunDir(tmp_path)) as trainer:
        trainer.run_training()  # real episodes, real updates, a final checkpoint
    restored = restore_agent(trainer.checkpoints.latest(), device=torch.device("cpu"))
    original = trainer.agent.eval()
    for (name, a), (_, b) in zip(original.state_dict().items(), restored.agent.state_dict().items()):
        assert torch.equal(a, b), name
    images = np.random.default_rng(0).integers(0, 256, (6, 1, cfg.render_size, cfg.render_size, 3), np.uint8)

    def actions(agent):  # the filter samples s_t, so both rollouts draw the same noise
        torch.manual_seed(0)
        state, out = None, []
        for image in images:
            action, state = agent.act(image, state, explore=False)
            out.append(action)
        return np.stack(out)

    np.testing.assert_array_equal(actions(original), actions(restored.agent))


def test_pretrain_replaces_the_first_training_phase_as_in_dreamer_v1(tmp_path):
    """The official code trains `pretrain` updates (model, actor and value) in place of the
    first phase's `train_steps`, then `train_steps` per phase."""
    # smoke: prefill 200, train every 100 env steps for 2 updates; phases at 200, 300 and 400
    cfg = build_config("smoke", {"train.pretrain": 5})
    with built_trainer(cfg, RunDir(tmp_path)) as trainer:
        trainer.run_training()
    final = load_checkpoint(tmp_path / "checkpoints" / "latest.pt")
    assert final["counters"]["updates"] == 5 + 2 * 2


def test_a_long_cpu_run_prints_its_estimate_before_the_first_episode(tmp_path):
    """1 000 updates to go on the CPU: `train` times two and some env steps, prints the wall
    clock, and its progress line has an ETA from the first episode on (not `?`)."""
    run = tmp_path / "run"
    args = ["train", "cartpole-balance", "--preset", "smoke", "--device", "cpu",
            "--set", "train.pretrain=1000", "--set", "train.threads=1", "--logdir", str(run)]
    proc = subprocess.Popen([sys.executable, "-m", "dreaming_cli", *args], text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    lines, episodes_at_estimate = [], None
    try:
        for line in proc.stderr:
            lines.append(line.rstrip("\n"))
            if line.startswith("estimated wall clock: "):
                episodes_at_estimate = list((run / "episodes").glob("*.npz"))
            if line.startswith("step "):
                break
    finally:
        proc.kill()
        proc.wait()
    text = "\n".join(lines)
    assert episodes_at_estimate == [], text
    assert re.search(r"^1 004 updates to go on the CPU: timing two, and 16 agent steps", text, re.M), text
    # 200 + 200 env steps, and 100 for each of 2 periodic evaluations and the final one
    assert re.search(r"^estimated wall clock: .+ = 1 004 updates × [\d.]+ m?s \(measured now\) \+ "
                     r"700 env steps of collection and evaluation \([\d.]+ m?s\)$", text, re.M), text
    assert re.match(r"step 100/400 +\d+ steps/s +eta \d", lines[-1]), text


def test_a_run_at_lowered_cpu_priority_says_so():
    from dreaming_cli.commands.train import niceness_note

    assert niceness_note(0) is None
    assert niceness_note(-5) is None
    note = niceness_note(15)
    assert "nice 15" in note and "\n" not in note
