"""The agent from the config: every module's keyword arguments filled once, here."""
from __future__ import annotations

import torch

from dreaming_cli.agent.agent import Agent
from dreaming_cli.agent.behavior import Behavior
from dreaming_cli.agent.networks import Decoder
from dreaming_cli import methods as registry
from dreaming_cli.agent.rssm import compile_steps
from dreaming_cli.agent.world_model import WorldModel
from dreaming_cli.config import Config


def build_agent(cfg: Config, *, action_dim: int, device: torch.device | str) -> Agent:
    m, b, opt = cfg.model, cfg.behavior, cfg.optim
    method = registry.get(cfg.objective.method)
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
