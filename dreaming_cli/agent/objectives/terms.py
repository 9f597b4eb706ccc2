"""The loss terms the objectives share: KL with free nats, latent overshooting and its KLs, the
reward likelihood every method keeps, and the image likelihood (the `dreamer` objective's and
the probe decoder's)."""
from __future__ import annotations

import torch
from torch import nn

from dreaming_cli.agent.networks import unit_gaussian_nll
from dreaming_cli.agent.rssm import RSSM, State, gaussian_kl


def free_nats_kl(
    post: State, prior: State, free_nats: float, balance: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(loss, raw KL): the batch-mean KL, clamped below at `free_nats` as in Dreamer v1.

    With `balance` α (DreamerV2's KL balancing) the loss is α·KL[sg(q) ‖ p] + (1−α)·KL[q ‖ sg(p)],
    each side clamped alike: the prior moves towards the posterior α / (1−α) times as fast as the
    posterior towards the prior. 0: the plain KL, whose gradient reaches both sides in full.
    """
    if not balance:
        kl = gaussian_kl(post, prior).mean()
        return torch.clamp(kl, min=free_nats), kl
    to_prior = gaussian_kl(post.detach(), prior).mean()  # the KL's value, the prior's gradient
    to_post = gaussian_kl(post, prior.detach()).mean()
    loss = (balance * torch.clamp(to_prior, min=free_nats)
            + (1 - balance) * torch.clamp(to_post, min=free_nats))
    return loss, to_prior


def latent_overshooting(
    rssm: RSSM, post: State, actions: torch.Tensor, overshoot: int
) -> list[State]:
    """Prior rolled open-loop k = 1..K steps from every posterior (PlaNet's overshooting).

    Entry k-1 has shape (B, L-k): element t is p_k(s_{t+k} | z_t, a_{t+1..t+k}). Gradients flow
    into the starting posteriors; the targets' stop-gradient is applied by the caller.
    """
    length = actions.shape[1]
    state, rollouts = post, []
    for k in range(1, overshoot + 1):
        prev = state.map(lambda x: x[:, : length - k])
        flat = prev.map(lambda x: x.reshape(-1, x.shape[-1]))
        step = rssm.img_step(flat, actions[:, k:].reshape(-1, actions.shape[-1]))
        state = step.map(lambda x: x.reshape(actions.shape[0], length - k, -1))
        rollouts.append(state)
    return rollouts


def overshooting_kls(
    post: State, rollouts: list[State], free_nats: float, *, first_distance: int = 1
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """J_KL_k for k ≥ 1: KL[sg(q(s_{t+d})) ‖ p_d(s_{t+d})], each with its own free nats
    (docs/method.md §3.7, §8.5).

    `rollouts[i]` is the d-step prediction with d = first_distance + i.
    """
    losses, raws = [], []
    for k, prior_k in enumerate(rollouts, start=first_distance):
        target = post.map(lambda x: x[:, k:]).detach()
        loss, raw = free_nats_kl(target, prior_k, free_nats)
        losses.append(loss)
        raws.append(raw)
    return losses, raws


def reward_nll(reward_head: nn.Module, post: State, reward: torch.Tensor) -> torch.Tensor:
    """−log p(r_t | z_t), the reward likelihood every method keeps."""
    return unit_gaussian_nll(reward_head(post.feat), reward).mean()


def image_nll(decoder: nn.Module, feat: torch.Tensor, images: torch.Tensor) -> torch.Tensor:
    """−log p(x | z) summed over pixels, mean over (B, L): the `dreamer` objective's image term
    and the probe decoder's loss."""
    return unit_gaussian_nll(decoder(feat).float(), images).sum(dim=(-3, -2, -1)).mean()
