"""`dreaming video [CKPT]`: a rollout video of the policy, or with --openloop the paper's Fig. 4."""
from __future__ import annotations

import contextlib
import functools
from pathlib import Path

import click

from dreaming_cli.commands import SEED
from dreaming_cli.errors import UserError

MAX_FPS = 1000.0
"""An mp4's frame rate above this is a typo (and NaN or inf a crash in the writer, after rendering)."""

OPENLOOP_ONLY = ("context", "horizon", "fresh", "episodes_from", "every", "sample", "probe_steps")


def _check(episodes: int, size: int, context: int, horizon: int, every: int, probe_steps: int,
           fps: float | None, openloop: bool, fresh: bool, episodes_from: Path | None) -> None:
    ctx = click.get_current_context()
    given = [f"--{name.replace('_', '-')}" for name in OPENLOOP_ONLY
             if ctx.get_parameter_source(name) is not click.core.ParameterSource.DEFAULT]
    if given and not openloop:
        verb = "is" if len(given) == 1 else "are"
        raise UserError(f"{', '.join(given)} {verb} only valid with --openloop")
    for name, value, low in (("--episodes", episodes, 1), ("--size", size, 64), ("--context", context, 1),
                             ("--horizon", horizon, 1), ("--every", every, 1), ("--probe-steps", probe_steps, 1)):
        if value < low:
            raise UserError(f"{name} must be at least {low}, got {value}")
    if fps is not None and not 0 < fps <= MAX_FPS:
        raise UserError(f"--fps must be in (0, {MAX_FPS:g}], got {fps}")
    if fresh and episodes_from is not None:
        raise UserError("--fresh and --episodes-from both choose the episodes: pass one")


@click.command("video")
@click.argument("checkpoint", required=False, type=click.Path(path_type=Path))
@click.option("--episodes", type=int, default=1, show_default=True, help="Episodes in the video.")
@click.option("--size", type=int, default=256, show_default=True, help="Side of each image panel, in pixels.")
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="The .mp4 to write (default <run>/videos/{rollout,openloop}_step<N>.mp4).")
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of the env and of the model's sampling.")
@click.option("--fps", type=float, default=None, help="Frames per second (default: real time; 10 with --openloop).")
@click.option("--device", default="auto", show_default=True, help="cuda, cuda:N, cpu or auto.")
@click.option("--openloop", is_flag=True, help="Open-loop prediction: truth, prediction, error (and a PNG strip).")
@click.option("--context", type=int, default=5, show_default=True,
              help="--openloop: frames filtered with the posterior.")
@click.option("--horizon", type=int, default=45, show_default=True, help="--openloop: frames predicted open loop.")
@click.option("--fresh", is_flag=True,
              help="--openloop: record new episodes of the policy instead of using the run's replay.")
@click.option("--episodes-from", type=click.Path(path_type=Path), default=None,
              help="--openloop: predict the last episodes of this run (of the same task) instead of the "
                   "checkpoint's own, to compare checkpoints on the same frames.")
@click.option("--every", type=int, default=5, show_default=True, help="--openloop: the PNG strip shows every Nth step.")
@click.option("--sample", is_flag=True, help="--openloop: decode sampled latents instead of their means.")
@click.option("--probe-steps", type=int, default=2000, show_default=True,
              help="--openloop: training steps of the probe decoder fitted for a checkpoint without one.")
def video(checkpoint, episodes, size, out, seed, fps, device, openloop, context, horizon, fresh, episodes_from,
          every, sample, probe_steps):
    """Render CHECKPOINT's policy to an mp4 (default: the newest checkpoint under runs/).

    With --openloop: the model's open-loop predictions instead (the paper's Fig. 4), as an mp4
    and a PNG strip beside it: rows truth, prediction, error; context frames marked green.
    """
    _check(episodes, size, context, horizon, every, probe_steps, fps, openloop, fresh, episodes_from)
    from dreaming_cli.config import check_device_name

    check_device_name(device)  # this and --out before importing torch (seconds): a typo answers at once
    if out is not None:
        from dreaming_cli.video.paths import check_output

        check_output(out)
    import torch
    from rich.console import Console

    from dreaming_cli.device import resolve_device
    from dreaming_cli.training.restore import restore_agent
    from dreaming_cli.video import paths

    console = Console(stderr=True, soft_wrap=True)
    path = paths.resolve_checkpoint(checkpoint)
    if checkpoint is None:
        console.print(f"Using {path} (the newest checkpoint under {paths.DEFAULT_RUNS}/)", highlight=False)
    torch.manual_seed(seed)
    restored = restore_agent(path, device=resolve_device(device))
    if restored.cfg.train.threads:
        torch.set_num_threads(restored.cfg.train.threads)
    step = int(restored.checkpoint["counters"]["step"])
    made = None
    if out is None:
        out, made = paths.default_output(path, "openloop" if openloop else "rollout", step)
    try:
        if openloop:
            _openloop(restored, out, console, episodes=episodes, size=size, seed=seed, fps=fps or 10.0,
                      context=context, horizon=horizon, fresh=fresh, episodes_from=episodes_from,
                      every=every, sample=sample, probe_steps=probe_steps)
        else:
            _rollout(restored, out, console, episodes=episodes, size=size, seed=seed, fps=fps)
    except BaseException:
        if made is not None:
            with contextlib.suppress(OSError):
                made.rmdir()  # only if nothing was written into it
        raise


def _env(restored, seed: int):
    from dreaming_cli.envs import gl

    gl.select_gl_backend()
    from dreaming_cli.parts import env_from_config

    return env_from_config(restored.cfg, seed=seed)


def _title(restored) -> tuple[str, str]:
    cfg = restored.cfg
    return cfg.task.upper(), f"{cfg.objective.method} step {restored.checkpoint['counters']['step']}".upper()


def _real_time_fps(env, action_repeat: int) -> float:
    """Agent steps per second of simulated time, within [5, 60]; 25 if the env does not say."""
    control = getattr(env, "control_timestep", None)
    if control is None:
        return 25.0
    return float(min(60.0, max(5.0, round(1.0 / (control() * action_repeat)))))


def _rollout(restored, out: Path, console, *, episodes: int, size: int, seed: int, fps: float | None) -> None:
    from dreaming_cli.envs import registry
    from dreaming_cli.video.rollout import Layout, record
    from dreaming_cli.video.writer import VideoWriter

    cfg = restored.cfg
    env = _env(restored, seed)
    fps = fps or _real_time_fps(env, cfg.env.action_repeat)
    layout = Layout(size=size, cameras=registry.resolve(cfg.task).cameras, title="  ".join(_title(restored)))
    length = -(-cfg.env.time_limit // cfg.env.action_repeat)
    with VideoWriter(out, fps=fps) as writer:
        returns = [record(env, restored.agent, layout, writer.append, episode=i, episodes=episodes,
                          length=length) for i in range(episodes)]
    height, width = writer.shape[:2]
    console.print(f"Wrote {out}: {episodes} episode(s), {writer.frames} frames of {width}x{height} at "
                  f"{fps:g} fps; returns {', '.join(f'{r:.1f}' for r in returns)}", highlight=False)


def _openloop(restored, out: Path, console, *, episodes: int, size: int, seed: int, fps: float, context: int,
              horizon: int, fresh: bool, episodes_from: Path | None, every: int, sample: bool,
              probe_steps: int) -> None:
    from dreaming_cli.video import openloop_frames, sources
    from dreaming_cli.video.decoder import choose_decoder
    from dreaming_cli.video.openloop import predict
    from dreaming_cli.video.paths import run_dir_of
    from dreaming_cli.video.writer import VideoWriter, write_png

    agent, steps = restored.agent, context + horizon
    replay = functools.cache(lambda: sources.load_replay(run_dir_of(restored.path), action_dim=agent.action_dim))

    if fresh:
        recorded = sources.fresh_episodes(agent, _env(restored, seed), episodes, min_frames=steps)
        source = "fresh rollouts"
    elif episodes_from is not None:
        held = sources.other_replay(episodes_from, task=restored.cfg.task, action_dim=agent.action_dim)
        recorded = sources.recorded_episodes(held, episodes, min_frames=steps)
        for episode in recorded:
            episode["image"] = sources.fit_frames(episode["image"], restored.cfg.render_size)
        source = f"{held.directory} ({len(recorded)} most recent episodes)"
    else:
        try:
            held = replay()
        except UserError as exc:
            raise UserError(f"{exc}; pass --fresh to record new episodes") from exc
        recorded = sources.recorded_episodes(held, episodes, min_frames=steps)
        source = f"the replay ({len(recorded)} most recent episodes)"
    if len(recorded) < episodes:
        console.print(f"The replay holds only {len(recorded)} episode(s) of {steps} frames or more; "
                      "using those", highlight=False)
    chosen = choose_decoder(restored, replay=replay, probe_steps=probe_steps, seed=seed, console=console)
    predictions = [predict(agent.world_model, agent.objective, chosen.decoder, e["image"], e["action"],
                           context=context, horizon=horizon, sample=sample) for e in recorded]
    title = _title(restored)
    with VideoWriter(out, fps=fps) as writer:
        for i, prediction in enumerate(predictions):
            header = f"EPISODE {i + 1}/{len(predictions)}"
            for t in range(prediction.steps):
                writer.append(openloop_frames.video_frame(prediction, t, size=size, header=header, title=title))
    png = out.with_suffix(".png")
    write_png(png, openloop_frames.figure(predictions, every=every, title="  ".join(title)))
    console.print(f"Decoded with {chosen.description}", highlight=False)
    console.print(f"Wrote {out} ({writer.frames} frames: {len(predictions)} episode(s) of {context} context + "
                  f"{horizon} predicted, from {source}) and the strip {png}", highlight=False)
