"""Bad input and untrusted files, through the real CLI in a subprocess (real exit codes, real stderr).

Every case is one line `Error: ...` on stderr, exit code 2, no traceback (`--debug` adds it).
A checkpoint or an episode file someone sent you is read as data only: code hidden in its pickle
never runs.
"""
from __future__ import annotations

import hashlib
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


# A run small enough for a fixture: one random-action episode, then the final eval and checkpoint.
TRAIN = ("train", "cartpole-balance", "--preset", "smoke", "--steps", "100", "--set", "train.threads=1")

# `dreaming` with both headless GL probes failing and MUJOCO_GL unset, as on a machine without GL.
NO_GL = (
    "import dreaming_cli.envs.gl as gl\n"
    "gl.probe_egl = gl.probe_osmesa = lambda: False\n"
    "from dreaming_cli.cli import main\n"
    "main(prog_name='dreaming')\n"
)


def dreaming(*args: str, no_gl: bool = False, timeout: float = 120) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    if no_gl:
        env.pop("MUJOCO_GL", None)
        env.pop("PYOPENGL_PLATFORM", None)
    launcher = ["-c", NO_GL] if no_gl else ["-m", "dreaming_cli"]
    return subprocess.run([sys.executable, *launcher, *args], capture_output=True, text=True,
                          env=env, timeout=timeout, check=False)


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class _Armed:
    """Unpickling this creates `marker`: what a hostile file would do with something worse."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """A trained smoke run and the bad files made from its checkpoint."""
    tmp = tmp_path_factory.mktemp("bad_input")
    run = tmp / "run"
    result = dreaming(*TRAIN, "--logdir", str(run))
    assert result.returncode == 0, result.stderr
    ckpt = run / "checkpoints" / "latest.pt"
    data = ckpt.read_bytes()
    (tmp / "truncated.pt").write_bytes(data[: len(data) // 2])
    torch.save({"model": torch.zeros(3)}, tmp / "foreign.pt")
    (tmp / "random.pt").write_bytes(np.random.default_rng(0).bytes(4096))
    document = torch.load(ckpt, weights_only=True)
    torch.save({**document, "format_version": 99}, tmp / "v99.pt")
    agent = dict(document["agent"])
    agent.pop(next(iter(agent)))
    torch.save({**document, "agent": agent}, tmp / "mismatch.pt")
    torch.save({k: v for k, v in document.items() if k != "counters"}, tmp / "no_counters.pt")
    torch.save({**document, "config": {**document["config"], "nosuch": {"a": 1}}}, tmp / "config_section.pt")
    (tmp / "a_file").write_text("not a folder\n")
    for name, config in (("config_list", "[]"), ("config_prefill", '"abc"'), ("config_huge", "1e400")):
        folder = tmp / name
        folder.mkdir()
        (folder / "metrics.jsonl").write_bytes((run / "metrics.jsonl").read_bytes())
        if config != "[]":  # a run config whose train.prefill is no number, or too big for one
            config = (run / "config.json").read_text().replace('"prefill": 200', f'"prefill": {config}')
            assert '"prefill": 200' not in config
        (folder / "config.json").write_text(config)
    garbled = tmp / "metrics_garbage"
    garbled.mkdir()
    (garbled / "config.json").write_text((run / "config.json").read_text())
    (garbled / "metrics.jsonl").write_bytes(np.random.default_rng(2).bytes(512).replace(b"\n", b" "))
    (tmp / "garbage.toml").write_bytes(np.random.default_rng(1).bytes(256))
    torn = tmp / "run_torn_config"
    shutil.copytree(run, torn)
    (torn / "config.json").write_text((run / "config.json").read_text()[:40])
    return {"tmp": tmp, "run": run, "ckpt": ckpt}


NEEDS_NO_CUDA = pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is present here")

# (id, argv with {placeholders} from `files`, regex the one stderr line must match after "Error: ")
CASES = [
    ("unknown task", ["train", "cartpole-balanse"],
     r"Unknown task 'cartpole-balanse'\. Did you mean: cartpole-balance\b.*See 'dreaming tasks list'; "
     r"a task of your own: 'dreaming --tasks-from FILE\.py \.\.\.' \(docs/tasks\.md\)\.$"),
    ("unknown method", ["train", "cup-catch", "--method", "dreamr"],
     (r"Invalid value for '--method': 'dreamr' is not one of 'dreaming', 'dreamer', 'dreamer-nce'\. "
      r"See 'dreaming train --help'\.")),
    ("unknown preset", ["train", "cup-catch", "--preset", "tiny"], r"Invalid value for '--preset': 'tiny'"),
    ("unknown --set key", ["train", "cup-catch", "--set", "train.batchsize=8"],
     r"Unknown config key 'train\.batchsize'\. Did you mean: train\.batch_size\? Every key: `dreaming config show`$"),
    ("--set wrong type", ["train", "cup-catch", "--set", "train.batch_size=eight"],
     r"Config key 'train\.batch_size' expects int, got 'eight'$"),
    ("--set not a bool", ["train", "cup-catch", "--set", "train.amp=maybe"],
     r"Config key 'train\.amp' expects true/false, got 'maybe'$"),
    ("the graph option on the CPU", ["train", "cup-catch", "--device", "cpu", "--set", "train.graph=true"],
     r"train\.graph replays each update as a CUDA graph and needs a CUDA device; this run's is cpu$"),
    ("the graph option with compile", ["train", "cup-catch", "--set", "train.graph=true", "--set", "train.compile=true"],
     r"train\.graph and train\.compile exclude each other: .*; pick one$"),
    ("--set without =", ["train", "cup-catch", "--set", "train.batch_size"],
     r"--set expects key=value, got 'train\.batch_size'$"),
    ("--set out of range", ["train", "cup-catch", "--set", "train.batch_size=0"],
     r"train\.batch_size must be positive$"),
    ("zero steps", ["train", "cup-catch", "--steps", "0"], r"--steps must be positive, got 0$"),
    ("negative steps", ["train", "cup-catch", "--steps", "-5"], r"--steps must be positive, got -5$"),
    ("steps not a number", ["train", "cup-catch", "--steps", "many"],
     r"Invalid value for '--steps': 'many' is not a valid integer\. See 'dreaming train --help'\.$"),
    ("unknown option", ["train", "cup-catch", "--fast"],
     r"No such option '--fast'\..* See 'dreaming train --help'\.$"),
    ("missing task", ["train"], r"Missing argument 'TASK'\. See 'dreaming train --help'\.$"),
    ("unknown command", ["trian"], r"No such command 'trian'\. Did you mean 'train'\? See 'dreaming --help'\.$"),
    ("unknown device", ["train", "cup-catch", "--device", "tpu"], r"Unknown device 'tpu'\. Use cpu, cuda, cuda:N or auto$"),
    pytest.param("no CUDA", ["train", "cup-catch", "--device", "cuda", "--logdir", "{tmp}/cuda_run"],
                 r"--device cuda was asked for but no CUDA device is available$", marks=NEEDS_NO_CUDA),
    ("logdir through a file", ["train", "cup-catch", "--logdir", "{tmp}/a_file/run"],
     r"Run directory .*/a_file/run is not writable: Not a directory$"),
    ("resume with another config", [*TRAIN, "--logdir", "{run}", "--set", "train.batch_size=8"],
     (r"/run holds a run with a different config \(train\.batch_size\); pass another --logdir or the "
      r"same options to resume it$")),
    ("no GL backend", ["train", "cup-catch", "--preset", "smoke", "--logdir", "{tmp}/nogl_run"],
     r"No headless OpenGL for MuJoCo rendering: neither EGL nor OSMesa works\. Install `libegl1 libgl1`"),
    ("negative seed", ["train", "cup-catch", "--seed", "-1"],
     r"Invalid value for '--seed': -1 is not in the range 0<=x<=2147483647\. See 'dreaming train --help'\.$"),
    ("negative seed by --set", ["train", "cup-catch", "--set", "seed=-1"], r"seed must be in \[0, 2147483647\], got -1$"),
    ("zero eval episodes", ["eval", "{ckpt}", "--episodes", "0"], r"--episodes must be positive, got 0$"),
    ("zero random repeat", ["tasks", "random", "cartpole-balance", "--action-repeat", "0"],
     r"--action-repeat must be positive, got 0$"),
    ("zero score repeat", ["tasks", "score", "ur5-reach", "--policy", "oracle", "--action-repeat", "0"],
     r"--action-repeat must be positive, got 0$"),
    ("eval --json folder missing", ["eval", "{ckpt}", "--json", "/nonexistent/dir/x.json"],
     r"Folder of --json does not exist: /nonexistent/dir$"),
    ("missing checkpoint", ["eval", "{tmp}/nope.pt"], r"Checkpoint not found: .*/nope\.pt$"),
    ("checkpoint is a folder", ["eval", "{run}/checkpoints"], r"/checkpoints is a directory; pass a checkpoint file"),
    ("truncated checkpoint", ["eval", "{tmp}/truncated.pt"],
     r"truncated\.pt is not a readable checkpoint \(truncated or corrupt\): "),
    ("another program's torch file", ["eval", "{tmp}/foreign.pt"], r"foreign\.pt is not a dreaming checkpoint$"),
    ("random bytes", ["eval", "{tmp}/random.pt"], r"random\.pt is not a dreaming checkpoint$"),
    ("checkpoint format 99", ["eval", "{tmp}/v99.pt"],
     r"v99\.pt was written by checkpoint format 99 \(dreaming \d[^)]*\); this dreaming reads format 1$"),
    ("agent of another version", ["eval", "{tmp}/mismatch.pt"],
     (r"mismatch\.pt \(written by dreaming \d.*\) does not match this version's agent \(dreaming \d.*\): "
      r".*Missing key\(s\) in state_dict")),
    ("video folder missing", ["video", "{ckpt}", "--out", "/nonexistent/dir/x.mp4"],
     r"Folder of --out does not exist: /nonexistent/dir$"),
    ("eval unknown device", ["eval", "{ckpt}", "--device", "foo"], r"Unknown device 'foo'\. Use cpu, cuda, cuda:N or auto$"),
    ("eval --json is a folder", ["eval", "{ckpt}", "--json", "{tmp}"], r"--json is a directory: "),
    ("report --out is a folder", ["report", "{run}", "--out", "{tmp}"], r"--out is a directory: "),
    ("plot --out cannot be written", ["plot", "{run}", "--out", "/proc/curves.png"],
     r"Cannot write --out /proc/curves\.png: "),
    ("video --out cannot be written", ["video", "{ckpt}", "--out", "/proc/x.mp4"], r"Cannot write --out /proc/x\.mp4: "),
    ("report of a config that is a list", ["report", "{tmp}/config_list"],
     r"config_list/config\.json is not a dreaming run config \(TypeError: a JSON list, not an object\)$"),
    ("report of a config with a bad prefill", ["report", "{tmp}/config_prefill"],
     r"config_prefill/config\.json is not a dreaming run config \(ValueError: "),
    ("report of a config with a prefill too big for a float", ["report", "{tmp}/config_huge"],
     r"config_huge/config\.json is not a dreaming run config \(OverflowError: "),
    ("report of a metrics file of random bytes", ["report", "{tmp}/metrics_garbage"],
     r"None of the run directories could be read: skipped .*metrics_garbage/metrics\.jsonl holds no readable row"),
    ("sweep file of random bytes", ["sweep", "{tmp}/garbage.toml", "--dry-run"], r"garbage\.toml is not a text file"),
    ("resume over a torn config", [*TRAIN, "--logdir", "{tmp}/run_torn_config"],
     r"run_torn_config/config\.json cannot be read \(.*\), so the run there cannot be checked or resumed"),
    ("model size zero", ["train", "cup-catch", "--set", "model.cnn_depth=0"], r"model\.cnn_depth must be positive, got 0$"),
    ("negative learning rate", ["train", "cup-catch", "--set", "optim.model_lr=-1"],
     r"optim\.model_lr, actor_lr, value_lr and probe_lr must be ≥ 0 \(0 holds that part still\)$"),
    ("zero Adam epsilon", ["train", "cup-catch", "--set", "optim.eps=0"], r"optim\.eps and grad_clip must be positive$"),
    ("NaN by --set", ["train", "cup-catch", "--set", "behavior.discount=nan"],
     r"behavior\.discount must be a finite number, got nan$"),
    ("zero horizon", ["train", "cup-catch", "--set", "behavior.horizon=0"], r"behavior\.horizon must be positive, got 0$"),
    ("empty --logdir", ["train", "cup-catch", "--logdir", ""], r"--logdir is empty; name the run directory"),
    ("video --fps nan", ["video", "{ckpt}", "--fps", "nan"], r"--fps must be in \(0, 1000\], got nan$"),
    ("checkpoint without counters", ["eval", "{tmp}/no_counters.pt", "--episodes", "1"],
     r"no_counters\.pt \(written by dreaming .*\) does not match this version's agent .*'counters'$"),
    ("checkpoint config with an unknown section", ["eval", "{tmp}/config_section.pt", "--episodes", "1"],
     r"config_section\.pt \(written by .*\) does not match .*: Unknown config key 'nosuch'\."),
    ("negative threads", ["train", "cup-catch", "--set", "train.threads=-1"], r"train\.threads must be ≥ 0"),
]


@pytest.mark.parametrize(("case", "argv", "message"), CASES, ids=[
    c.values[0] if hasattr(c, "values") else c[0] for c in CASES])
def test_bad_input_is_one_line_and_exit_code_2(files, case, argv, message):
    args = [arg.format(**files) for arg in argv]
    result = dreaming(*args, no_gl=case == "no GL backend")
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("Error: ")
    assert re.search(message, lines[0][len("Error: "):]), lines[0]
    if case in ("no CUDA", "no GL backend"):  # refused before anything is written
        assert not Path(args[args.index("--logdir") + 1]).exists()


# What each command's arguments alone decide, checked before torch is imported (seconds on a
# small machine), so that a mistyped path or name answers at once.
NO_TORCH = (
    "import atexit, sys\n"
    "atexit.register(lambda: print('torch imported' if 'torch' in sys.modules else 'torch not imported'))\n"
    "from dreaming_cli.cli import main\n"
    "main(prog_name='dreaming')\n"
)


@pytest.mark.parametrize("args", [
    ["eval", "{tmp}/missing.pt"],
    ["eval", "{tmp}"],
    ["eval", "{tmp}/missing.pt", "--device", "gpu"],
    ["eval", "{tmp}/missing.pt", "--json", "{tmp}/no/such/folder/scores.json"],
    ["video", "{tmp}/missing.pt", "--out", "{tmp}/no/such/folder/a.mp4"],
    ["video", "--device", "tpu"],
], ids=["missing checkpoint", "a folder", "unknown device", "--json folder missing", "video --out", "video --device"])
def test_argument_errors_answer_before_torch_is_imported(args, tmp_path):
    args = [a.format(tmp=tmp_path) for a in args]
    done = subprocess.run([sys.executable, "-c", NO_TORCH, *args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and done.stderr.startswith("Error: ") and len(done.stderr.splitlines()) == 1, done.stderr
    assert done.stdout.strip() == "torch not imported"


def test_debug_shows_the_traceback(files):
    result = dreaming("--debug", "eval", str(files["tmp"] / "nope.pt"))
    assert result.returncode == 2
    assert "Traceback (most recent call last)" in result.stderr
    assert "CheckpointError" in result.stderr
    assert result.stderr.splitlines()[-1] == f"Error: Checkpoint not found: {files['tmp'] / 'nope.pt'}"


# ------------------------------------------------------------------------------- untrusted files
def test_crafted_checkpoint_is_refused_and_runs_nothing(files, tmp_path):
    marker = tmp_path / "pwned"
    crafted = tmp_path / "crafted.pt"
    document = torch.load(files["ckpt"], weights_only=True)
    torch.save({**document, "agent": _Armed(marker)}, crafted)
    torch.load(crafted, weights_only=False)  # the file really is armed: an unsafe load runs it
    assert marker.exists()
    marker.unlink()

    result = dreaming("eval", str(crafted))
    assert result.returncode == 2, result.stderr
    assert result.stderr == (f"Error: {crafted} contains objects that are not plain tensors/metadata; "
                             "refusing to load untrusted pickle\n")
    assert not marker.exists()


def test_episode_file_holding_a_pickle_is_skipped_and_kept(files, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(files["run"], run)
    marker = tmp_path / "pwned"
    hostile = run / "episodes" / "000001-50.npz"  # the next index: where resume looks next
    np.savez(hostile, image=np.array([_Armed(marker)], dtype=object), action=np.zeros((51, 1)),
             reward=np.zeros(51), discount=np.ones(51))
    np.load(hostile, allow_pickle=True)["image"]  # armed
    assert marker.exists()
    marker.unlink()
    digest = sha256(hostile)

    result = dreaming(*TRAIN[:4], "--steps", "200", *TRAIN[6:], "--logdir", str(run))  # resume, one more episode
    assert result.returncode == 0, result.stderr
    assert f"Skipping unreadable episode file {hostile}: Object arrays cannot be loaded when allow_pickle=False" \
        in " ".join(result.stderr.split())
    assert not marker.exists()
    assert sha256(hostile) == digest  # kept for the user to inspect, not overwritten
    names = sorted(p.name for p in (run / "episodes").iterdir())
    assert names == ["000000-50.npz", "000001-50.npz", "000002-50.npz"]


def test_a_start_that_wrote_only_its_config_is_taken_over_by_the_next(tmp_path):
    """A run directory holding config.json and nothing else (a start that failed before its first
    episode) has nothing to resume: the next command, with another config, starts there."""
    from dreaming_cli.config import build_config, to_dict

    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(to_dict(build_config("smoke", task="walker-walk", seed=3))))
    result = dreaming(*TRAIN, "--logdir", str(run))
    assert result.returncode == 0, result.stderr
    assert '"cartpole-balance"' in (run / "config.json").read_text()


def test_a_folder_holding_another_programs_config_json_is_not_written_over(tmp_path):
    """A config.json that no dreaming start wrote is the user's own file: refused, kept as it was,
    and nothing written beside it; an empty --logdir (the current folder) is refused as well."""
    folder = tmp_path / "project"
    folder.mkdir()
    (folder / "config.json").write_text('{"my": "precious settings"}')
    result = dreaming(*TRAIN, "--logdir", str(folder))
    assert result.returncode == 2 and result.stderr.splitlines() == [
        f"Error: {folder / 'config.json'} is not a dreaming run's config, and a run would write over it; "
        "pass another --logdir"]
    assert (folder / "config.json").read_text() == '{"my": "precious settings"}'
    assert sorted(p.name for p in folder.iterdir() if not p.name.startswith(".")) == ["config.json"]
    empty = subprocess.run([sys.executable, "-m", "dreaming_cli", *TRAIN, "--logdir", ""], cwd=folder,
                           capture_output=True, text=True, timeout=120)
    assert empty.returncode == 2 and "--logdir is empty" in empty.stderr and len(empty.stderr.splitlines()) == 1
    assert (folder / "config.json").read_text() == '{"my": "precious settings"}'


def test_a_failed_video_leaves_no_empty_videos_folder(files, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(files["run"], run, ignore=shutil.ignore_patterns("videos"))
    result = dreaming("video", str(run / "checkpoints" / "latest.pt"), "--openloop", "--context", "5",
                      "--horizon", "100")  # longer than the smoke run's episodes
    assert result.returncode == 2 and len(result.stderr.splitlines()) == 1, result.stderr
    assert not (run / "videos").exists()
