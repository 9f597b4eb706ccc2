"""The one place a Config becomes a run's parts: the agent, the env (a picklable factory for env
workers), the schedule, and the trainer holding them with the replay, checkpoints and logger.
Below this module every part takes explicit arguments; nothing else reads the whole config.
(The objectives take the config too, through `methods.Method.build`: each reads its own keys.)

Heavy imports (torch, dm_control) wait for the function that needs them, so importing this
module costs nothing a `--help` would notice.
"""
from __future__ import annotations

import contextlib
import importlib
import inspect
from collections.abc import Iterator
from typing import TYPE_CHECKING

import dm_env

from dreaming_cli import methods
from dreaming_cli.config import Config, EnvConfig, to_dict
from dreaming_cli.envs import registry
from dreaming_cli.envs.factory import EnvFactory
from dreaming_cli.training.run_dir import RunDir
from dreaming_cli.training.schedule import Schedule

if TYPE_CHECKING:
    import torch

    from dreaming_cli.agent.agent import Agent
    from dreaming_cli.training.trainer import Trainer


def build_agent(cfg: Config, *, action_dim: int, device: torch.device | str) -> Agent:
    """The agent: every module's keyword arguments filled from the config, here once."""
    import torch

    from dreaming_cli.agent.agent import Agent
    from dreaming_cli.agent.behavior import Behavior
    from dreaming_cli.agent.networks import Decoder
    from dreaming_cli.agent.rssm import compile_steps
    from dreaming_cli.agent.world_model import WorldModel

    m, b, opt = cfg.model, cfg.behavior, cfg.optim
    method = methods.get(cfg.objective.method)
    world_model = WorldModel(
        action_dim=action_dim, cnn_depth=m.cnn_depth, stoch=m.stoch, deter=m.deter,
        hidden=m.hidden, min_std=m.min_std, reward_units=m.reward_units,
        reward_layers=m.reward_layers)
    if cfg.train.compile:
        compile_steps(world_model.rssm)
    objective = method.build(cfg, world_model=world_model, action_dim=action_dim)
    behavior = Behavior(
        feat_dim=world_model.feat_dim, action_dim=action_dim, actor_units=m.actor_units,
        actor_layers=m.actor_layers, value_units=m.value_units, value_layers=m.value_layers,
        actor_init_std=m.actor_init_std, actor_min_std=m.actor_min_std,
        actor_mean_scale=m.actor_mean_scale, horizon=b.horizon, discount=b.discount,
        lambda_=b.lambda_, actor_entropy=b.actor_entropy, return_norm=b.return_norm,
        return_norm_decay=b.return_norm_decay)
    has_probe = cfg.objective.probe_decoder and method.needs_probe
    probe = Decoder(feat_dim=world_model.feat_dim, depth=m.cnn_depth) if has_probe else None
    agent = Agent(
        world_model=world_model, objective=objective, behavior=behavior, probe=probe,
        model_lr=opt.model_lr, actor_lr=opt.actor_lr, value_lr=opt.value_lr,
        probe_lr=opt.probe_lr, eps=opt.eps, grad_clip=opt.grad_clip,
        expl_noise=cfg.train.expl_noise, amp=cfg.train.amp, eval_action=cfg.train.eval_action,
        update_order=opt.update_order, fused_adam=torch.device(device).type == "cuda",
        capturable=cfg.train.graph)
    return agent.to(device)


def env_factory(cfg: Config) -> EnvFactory:
    info = registry.resolve(cfg.task)
    return EnvFactory(
        info.name, action_repeat=cfg.env.action_repeat, image_size=cfg.render_size,
        time_limit=cfg.env.time_limit, fast_render=cfg.env.fast_render,
        task_kwargs=task_options(info, cfg.env))


def env_from_config(cfg: Config, *, seed: int) -> dm_env.Environment:
    return env_factory(cfg)(seed)


def task_options(info: registry.TaskInfo, env: EnvConfig) -> dict:
    """The config's task options that this task's `make` takes: `env.robot` for the tasks with a
    UR5 arm; nothing for DMC tasks."""
    if info.suite != "custom":
        return {}
    accepted = inspect.signature(importlib.import_module(info.module).make).parameters
    return {"robot": env.robot} if "robot" in accepted else {}


def schedule_from_config(cfg: Config) -> Schedule:
    t = cfg.train
    return Schedule(
        steps=t.steps, prefill=t.prefill, train_every=t.train_every, train_steps=t.train_steps,
        phase_after_episode=t.phase_after_episode,
        pretrain=t.pretrain, actor_warmup=t.actor_warmup,
        probe_every=cfg.objective.probe_every,
        batch_size=t.batch_size, seq_len=t.seq_len, cover_edges=t.cover_edges,
        action_repeat=cfg.env.action_repeat,
        eval_every=t.eval_every, eval_episodes=t.eval_episodes,
        final_eval_episodes=t.final_eval_episodes, checkpoint_every=t.checkpoint_every,
        time_limit=cfg.env.time_limit)


@contextlib.contextmanager
def built_trainer(cfg: Config, run: RunDir) -> Iterator[Trainer]:
    """The run's parts, built from the config, handed to the loop: the device (and the process's
    settings for it), the agent, an env factory, the replay, the checkpoints and the logger,
    which is closed after. The caller holds the run's lock."""
    import torch

    from dreaming_cli.device import configure_process, resolve_device
    from dreaming_cli.envs import gl
    from dreaming_cli.replay import Replay
    from dreaming_cli.training.checkpoint import CheckpointDir
    from dreaming_cli.training.metrics import MetricsLogger
    from dreaming_cli.training.trainer import Trainer

    device = resolve_device(cfg.device)
    if device.type == "cuda":  # before any env renders, so the env workers inherit it too
        gl.follow_cuda_device(device.index if device.index is not None else torch.cuda.current_device())
    configure_process(device, threads=cfg.train.threads,
                      keep_freed_memory=cfg.train.retain_freed_memory, tf32=cfg.train.tf32)
    torch.manual_seed(cfg.seed)
    action_dim = registry.resolve(cfg.task).action_dim
    agent = build_agent(cfg, action_dim=action_dim, device=device)
    run.remove_stale_temp_files()
    with MetricsLogger(run.root) as logger:
        yield Trainer(
            agent=agent, make_env=env_factory(cfg), envs=cfg.train.envs,
            replay=Replay(run.episodes, action_dim=action_dim),
            checkpoints=CheckpointDir(run.checkpoints, keep=cfg.train.keep_checkpoints or None),
            logger=logger, schedule=schedule_from_config(cfg), seed=cfg.seed, graph=cfg.train.graph,
            metadata={"config": to_dict(cfg), "action_dim": action_dim},
            measure=cost_measurer(cfg, device, action_dim))


MEASURE_SEED_OFFSET = 20_000
"""The env that times collection before a run has the run's seed + this: none of the run's own."""


def cost_measurer(cfg: Config, device, action_dim: int):
    """What `Trainer.measure` calls before the first episode: on the CPU, a run with
    `timing.MEASURE_MIN_UPDATES` or more to go times two updates and a few env steps on an agent
    and an env of its own, and prints what the whole of it will cost.

    Why a second agent and env, not the run's own first updates: the estimate is for deciding
    whether to start at all (a `paper` run on a CPU takes days), so it must come before the
    prefill, which alone takes minutes to hours; and timing an update on the run's own agent
    would step its weights and optimiser, and an env of its own would draw from its seeds, so the
    run would no longer be the one its seed names. The throwaway pair costs a few seconds."""
    import dataclasses

    from dreaming_cli.training import cost, timing

    def measure(work: cost.Work, console) -> cost.Rates | None:
        if not timing.should_measure(device, work):
            return None
        t = cfg.train
        console.print(f"{cost.count(work.updates)} updates to go on the CPU: timing two, and "
                      f"{2 * timing.AGENT_STEPS} agent steps ...", highlight=False, soft_wrap=True)
        # A compiled update would time the compilation; the CPU runs faster without it anyway.
        plain = dataclasses.replace(cfg, train=dataclasses.replace(t, compile=False))
        rates = timing.measure(
            lambda: build_agent(plain, action_dim=action_dim, device=device),
            lambda: env_from_config(cfg, seed=cfg.seed + MEASURE_SEED_OFFSET),
            batch_size=t.batch_size, seq_len=t.seq_len, action_repeat=cfg.env.action_repeat)
        for line in cost.describe(work, rates, envs=t.envs):
            console.print(line, highlight=False, soft_wrap=True)  # one line in a log too
        return rates

    return measure
