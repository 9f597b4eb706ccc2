"""`dreaming video`: rollout and open-loop (Fig. 4) videos of real smoke checkpoints of every method,
the open-loop math on its own, and the wall that keeps the probe decoder's gradient out of the model."""
from __future__ import annotations

import os
import shutil
import time

import imageio.v2 as imageio
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from dreaming_cli.agent.batch import Batch
from dreaming_cli.parts import build_agent
from dreaming_cli import methods as objectives
from dreaming_cli.agent.objectives.terms import image_nll
from dreaming_cli.cli import main
from dreaming_cli.config import build_config
from dreaming_cli.training.checkpoint import load_checkpoint
from dreaming_cli.video import font, frames
from dreaming_cli.video.openloop import predict

METHODS = objectives.names()
SMOKE_STEPS = 200
"""Env steps of a fixture run: 2 episodes of 50 agent steps, one training phase, one checkpoint."""
FRAMES_PER_EPISODE = 51  # a smoke episode: 100 env steps at action repeat 2, plus the reset frame
NO_PROBE = "objective.probe_decoder=false"


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """`smoke_run(method, *overrides)` -> the run directory of a real smoke training run.

    `dreaming train cartpole-balance --preset smoke --steps 200` in-process, each distinct
    (method, overrides) trained once per module, under `<base>/runs/` (a `runs/` tree as the
    CLI's default run directory would hold). Tests treat the runs as read-only.
    """
    base = tmp_path_factory.mktemp("smoke")
    runs = {}

    def make(method: str = "dreaming", *overrides: str):
        key = (method, *overrides)
        if key not in runs:
            logdir = base / "runs" / "-".join(key).replace("=", "_").replace(".", "_")
            sets = [arg for item in ("train.eval_every=1000", *overrides) for arg in ("--set", item)]
            result = invoke("train", "cartpole-balance", "--preset", "smoke", "--method", method,
                            "--steps", SMOKE_STEPS, "--logdir", logdir, *sets)
            assert result.exit_code == 0, result.output
            runs[key] = logdir
        return runs[key]

    make.base = base
    return make


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def read_video(path) -> list[np.ndarray]:
    with imageio.get_reader(path) as reader:
        return [frame for frame in reader.iter_data()]


def checkpoint(run):
    return run / "checkpoints" / "latest.pt"


# ------------------------------------------------------------------------------ no files
@pytest.mark.parametrize("method", ["dreaming", "dreamer-nce"])
def test_the_probe_loss_trains_the_probe_and_nothing_else(method):
    torch.manual_seed(0)
    cfg = build_config("smoke", {"objective.method": method})
    agent = build_agent(cfg, action_dim=2, device="cpu")
    b, length, s = cfg.train.batch_size, cfg.train.seq_len, cfg.render_size
    batch = Batch(image=torch.randint(0, 256, (b, length, s, s, 3), dtype=torch.uint8),
                  action=torch.rand(b, length, 2) * 2 - 1, reward=torch.randn(b, length))
    _, _, post, view = agent.objective.loss(agent.world_model, batch)  # as Agent.update does
    image_nll(agent.probe, post.feat.detach(), view.detach()).backward()
    for name, param in [*agent.world_model.named_parameters(), *agent.objective.named_parameters()]:
        assert param.grad is None, name
    grads = [p.grad for p in agent.probe.parameters()]
    assert all(g is not None and bool(g.abs().sum() > 0) for g in grads)


def test_open_loop_predictions_see_the_context_and_the_actions_only():
    torch.manual_seed(0)
    cfg = build_config("smoke")
    agent = build_agent(cfg, action_dim=2, device="cpu").eval()
    rng = np.random.default_rng(0)
    context, horizon = 3, 5
    image = rng.integers(0, 256, (context + horizon + 2, 72, 72, 3), dtype=np.uint8)
    action = rng.uniform(-1, 1, (context + horizon + 2, 2)).astype(np.float32)

    def run(image, action):
        torch.manual_seed(1)  # the same draws for the posterior and prior samples
        return predict(agent.world_model, agent.objective, agent.probe, image, action,
                       context=context, horizon=horizon)

    base = run(image, action)
    assert base.truth.shape == base.model.shape == base.error.shape == (context + horizon, 64, 64, 3)
    assert base.truth.dtype == base.model.dtype == np.uint8
    assert np.array_equal(base.truth, image[: context + horizon, 4:68, 4:68])  # the centre crop
    assert np.array_equal(base.error, np.abs(base.truth.astype(int) - base.model.astype(int)))

    later = image.copy()
    later[context:] = 255 - later[context:]
    unseen = run(later, action)
    assert np.array_equal(unseen.model, base.model)  # frames after the context are never filtered
    assert not np.array_equal(unseen.truth, base.truth)

    last = image.copy()
    last[context - 1] = 255 - last[context - 1]
    assert not np.array_equal(run(last, action).model[context:], base.model[context:])

    pushed = action.copy()
    pushed[context] = -pushed[context]  # action[context] led into image[context]: the first prediction
    moved = run(image, pushed)
    assert np.array_equal(moved.model[:context], base.model[:context])
    assert not np.array_equal(moved.model[context], base.model[context])


def test_text_is_drawn_with_the_bitmap_font_and_panels_upscale_exactly():
    image = frames.canvas(20, 80)
    font.draw_text(image, "Return 9.5", 2, 2, color=(255, 0, 0))
    assert (image == (255, 0, 0)).all(-1).sum() > 50
    assert np.array_equal(font.text_mask("abc"), font.text_mask("ABC"))
    assert font.text_size("RETURN", 2) == (14, (6 * 6 - 1) * 2)
    assert font.fit_scale("X" * 20, 119) == 1 and font.fit_scale("X" * 20, 240) == 2
    small = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    assert np.array_equal(frames.upscale(small, 128), small.repeat(2, 0).repeat(2, 1))


# ------------------------------------------------------------------------------ the CLI on real runs
@pytest.mark.parametrize("method", METHODS)
def test_rollout_video_of_every_method(smoke_run, method, tmp_path):
    out = tmp_path / "rollout.mp4"
    result = invoke("video", checkpoint(smoke_run(method)), "--size", 128, "--out", out)
    assert result.exit_code == 0, result.output
    assert f"Wrote {out}" in result.stderr
    video = read_video(out)
    assert len(video) == FRAMES_PER_EPISODE
    # scene 128 + gap + agent input 128, label bar above, three caption lines below, margins,
    # padded up to multiples of 16 for H.264
    assert {f.shape for f in video} == {(208, 272, 3)}
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp file left


@pytest.mark.parametrize("method", METHODS)
def test_openloop_video_and_strip_of_every_method(smoke_run, method, tmp_path):
    out = tmp_path / "openloop.mp4"
    result = invoke("video", checkpoint(smoke_run(method)), "--openloop", "--size", 128,
                    "--context", 3, "--horizon", 7, "--out", out)
    assert result.exit_code == 0, result.output
    decoder = "the model's own decoder" if method == "dreamer" else "the probe decoder trained beside"
    assert decoder in result.stderr
    video = read_video(out)
    assert len(video) == 3 + 7
    assert {f.shape for f in video} == {(496, 192, 3)}  # header, phase, 3 bordered rows, title
    strip = imageio.imread(out.with_suffix(".png"))
    # columns t = 0, 2 (context) | 5 (predicted) of 128 px, row labels, legend above
    assert strip.shape == (512, 520, 3)


def test_openloop_defaults_write_beside_the_run(smoke_run):
    run = smoke_run("dreaming")
    result = invoke("video", checkpoint(run), "--openloop", "--episodes", 2)
    assert result.exit_code == 0, result.output
    out = run / "videos" / "openloop_step200.mp4"
    assert str(out) in result.stderr
    video = read_video(out)
    assert len(video) == 2 * (5 + 45)  # context + horizon frames per episode
    assert {f.shape for f in video} == {(928, 352, 3)}
    strip = imageio.imread(out.with_suffix(".png"))
    assert strip.shape == (1040, 1592, 3)  # 11 columns (t = 0, 4 | 5, 10, ..., 45), 2 episodes


def test_openloop_of_fresh_rollouts(smoke_run, tmp_path):
    out = tmp_path / "fresh.mp4"
    result = invoke("video", checkpoint(smoke_run("dreamer")), "--openloop", "--fresh", "--sample",
                    "--size", 64, "--context", 2, "--horizon", 4, "--out", out)
    assert result.exit_code == 0, result.output
    assert "fresh rollouts" in result.stderr
    assert len(read_video(out)) == 6


def test_openloop_on_another_runs_episodes_compares_methods_on_the_same_frames(smoke_run, tmp_path):
    """A dreamer checkpoint (64² frames) predicts a dreaming run's episode (stored at 72² for its
    crops): the frames are resized to the checkpoint's size, the actions are that episode's."""
    source = smoke_run("dreaming")
    out = tmp_path / "same.mp4"
    result = invoke("video", checkpoint(smoke_run("dreamer")), "--openloop", "--episodes-from", source,
                    "--size", 64, "--context", 2, "--horizon", 4, "--out", out)
    assert result.exit_code == 0, result.output
    assert f"from {source / 'episodes'} (1 most recent episodes)" in " ".join(result.stderr.split())
    assert len(read_video(out)) == 6
    also = invoke("video", checkpoint(smoke_run("dreaming")), "--openloop", "--episodes-from", source / "episodes",
                  "--size", 64, "--context", 2, "--horizon", 4, "--out", tmp_path / "own.mp4")
    assert also.exit_code == 0, also.output


def test_fit_frames_resizes_only_what_differs():
    from dreaming_cli.video.sources import fit_frames

    frames = np.full((3, 72, 72, 3), 200, np.uint8)
    frames[:, :, :36] = 10  # left half dark
    resized = fit_frames(frames, 64)
    assert resized.shape == (3, 64, 64, 3) and resized.dtype == np.uint8
    assert (resized[:, :, :30] == 10).all() and (resized[:, :, 34:] == 200).all()
    assert fit_frames(resized, 64) is resized


def test_episodes_of_another_task_are_refused_in_one_line(smoke_run, tmp_path):
    other = tmp_path / "other-run"
    shutil.copytree(smoke_run("dreaming") / "episodes", other / "episodes")
    (other / "config.json").write_text('{"task": "cup-catch"}')
    ckpt = checkpoint(smoke_run("dreaming"))
    for args, message in (
        (["--episodes-from", other], "is a run of cup-catch; the checkpoint's task is cartpole-balance"),
        (["--episodes-from", tmp_path / "nowhere"], "is not a run directory or a folder of episodes"),
        (["--episodes-from", other, "--fresh"], "--fresh and --episodes-from both choose the episodes"),
        (["--episodes-from", tmp_path], "no readable episode of this task"),
    ):
        result = invoke("video", ckpt, "--openloop", "--out", tmp_path / "x.mp4", *args)
        assert result.exit_code == 2, result.output
        assert message in result.stderr and result.stderr.strip().count("\n") == 0


def test_a_checkpoint_outside_its_run_needs_fresh_episodes(smoke_run, tmp_path):
    loose = tmp_path / "copy.pt"
    shutil.copyfile(checkpoint(smoke_run("dreaming")), loose)
    result = invoke("video", loose, "--openloop", "--out", tmp_path / "x.mp4")
    assert result.exit_code == 2
    assert "No replay episodes" in result.stderr and "pass --fresh" in result.stderr
    assert result.stderr.strip().count("\n") == 0


def test_a_checkpoint_without_probe_gets_one_fitted_saved_and_reused(smoke_run, tmp_path):
    run = smoke_run("dreaming", NO_PROBE)
    ckpt = checkpoint(run)
    assert not any(k.startswith("probe.") for k in load_checkpoint(ckpt)["agent"])
    args = ["video", ckpt, "--openloop", "--size", 64, "--context", 2, "--horizon", 3, "--probe-steps", 4]
    first = invoke(*args, "--out", tmp_path / "a.mp4")
    assert first.exit_code == 0, first.output
    probe = run / "checkpoints" / "step_000000200.probe.pt"  # latest.pt is a link to that step
    saved = load_checkpoint(probe)
    assert saved["steps"] == 4 and saved["checkpoint_step"] == 200 and np.isfinite(saved["loss"])
    assert saved["fitted_on"] == str(ckpt) and any(k.startswith("fc.") for k in saved["probe"])
    assert f"saved to {probe}" in first.stderr
    stamp = probe.stat().st_mtime_ns
    second = invoke(*args, "--out", tmp_path / "b.mp4")
    assert second.exit_code == 0, second.output
    assert "fitted earlier" in second.stderr and "fitting" not in second.stderr
    assert probe.stat().st_mtime_ns == stamp
    assert len(read_video(tmp_path / "b.mp4")) == 5
    # The run's final_ file is the same checkpoint too: it shares the step file's probe.
    third = invoke(*args[:1], run / "checkpoints" / "final_000000200.pt", *args[2:], "--out", tmp_path / "c.mp4")
    assert third.exit_code == 0, third.output
    assert "fitted earlier" in third.stderr and probe.stat().st_mtime_ns == stamp


def test_without_ckpt_the_newest_run_under_runs_is_used(smoke_run, monkeypatch):
    smoke_run("dreamer-nce")  # a second run beside the one that is made the newest
    newer = smoke_run("dreamer")
    step_file = newer / "checkpoints" / "step_000000200.pt"
    later = time.time() + 3600  # newer than any other run of this test run
    os.utime(step_file, (later, later))
    monkeypatch.chdir(smoke_run.base)
    result = invoke("video", "--size", 64)
    assert result.exit_code == 0, result.output
    assert f"Using {os.path.join('runs', newer.name, 'checkpoints', step_file.name)}" in result.stderr
    assert len(read_video(newer / "videos" / "rollout_step200.mp4")) == FRAMES_PER_EPISODE


@pytest.mark.parametrize("args, message", [
    (["--out", "no/such/folder/x.mp4"], "Folder of --out does not exist"),
    (["--out", "video.gif"], "--out must name an .mp4 file"),
    (["--context", "3"], "--context is only valid with --openloop"),
    (["--openloop", "--horizon", "0"], "--horizon must be at least 1"),
])
def test_bad_options_are_one_line_and_exit_code_2(args, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = invoke("video", "some.pt", *args)
    assert result.exit_code == 2
    assert message in result.stderr and result.stderr.strip().count("\n") == 0


def test_a_missing_checkpoint_is_one_line(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = invoke("video")
    assert result.exit_code == 2
    assert "No checkpoint found under runs/" in result.stderr
    assert result.stderr.strip().count("\n") == 0
