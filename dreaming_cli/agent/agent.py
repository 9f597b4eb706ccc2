"""The agent: world model + one representation objective + behaviour learner (+ probe decoder).

`act` is the policy; `update` is one gradient step of every part, top to bottom:
world model (objective.loss), probe decoder on detached features, actor, value; the
`update_order` says whether the world model steps before the actor imagines.
"""
from __future__ import annotations

import contextlib
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from dreaming_cli.agent.batch import Batch
from dreaming_cli.agent.behavior import Behavior, frozen
from dreaming_cli.agent.networks import Decoder
from dreaming_cli.agent.objectives.base import Objective
from dreaming_cli.agent.objectives.terms import image_nll
from dreaming_cli.agent.rssm import State
from dreaming_cli.agent.world_model import WorldModel


class NonFiniteLossError(RuntimeError):
    """A loss term became NaN or inf; nothing was stepped with it."""

    def __init__(self, terms: list[str]):
        super().__init__(f"non-finite loss term(s): {', '.join(terms)}")
        self.terms = terms


def check_finite(updates: list[dict[str, torch.Tensor]]) -> None:
    """The loss terms (`loss/...`) of a phase of updates, checked with one device sync: raises
    NonFiniteLossError naming the terms that were NaN/inf in the first update where any was.

    An update does not check its own losses (that would make the host wait for the device twice
    an update), so the updates after a bad one have stepped with it; the caller stops the run
    before anything is saved, and the last good checkpoint stays as it was."""
    if not updates:
        return
    terms = [[k for k in metrics if k.startswith("loss/")] for metrics in updates]
    finite = [torch.isfinite(torch.stack([m[k] for k in keys])) for m, keys in zip(updates, terms)]
    every = torch.stack([f.all() for f in finite])
    if bool(every.all()):
        return
    first = int((~every).nonzero()[0, 0])
    raise NonFiniteLossError([k for k, ok in zip(terms[first], finite[first].tolist()) if not ok])


class PolicyState(NamedTuple):
    latent: State
    action: torch.Tensor


class Agent(nn.Module):
    def __init__(
        self, *, world_model: WorldModel, objective: Objective, behavior: Behavior,
        probe: Decoder | None, model_lr: float, actor_lr: float, value_lr: float,
        probe_lr: float, eps: float, grad_clip: float, expl_noise: float, amp: bool = False,
        eval_action: str = "mean", update_order: str = "joint", fused_adam: bool = False,
        capturable: bool = False,
    ):
        super().__init__()
        self.world_model, self.objective, self.behavior, self.probe = (
            world_model, objective, behavior, probe)
        self.grad_clip, self.expl_noise, self.amp = grad_clip, expl_noise, amp
        self.eval_action, self.update_order = eval_action, update_order
        self.capturable = capturable
        """The update may be captured as a CUDA graph (`train.graph`, agent/graph.py): Adam keeps
        its step counts on the device, autocast keeps no cache of cast weights."""
        model_params = list(world_model.parameters()) + list(objective.parameters())
        # Fused Adam (one kernel for all of a group's parameters) on CUDA; on the CPU, torch's
        # default (foreach) Adam, what every CPU result trained with.
        fused = True if fused_adam else None
        adam = lambda params, lr: torch.optim.Adam(  # noqa: E731
            params, lr=lr, eps=eps, fused=fused, capturable=capturable)
        self.optimizers = {
            "model": adam(model_params, model_lr),
            "actor": adam(behavior.actor.parameters(), actor_lr),
            "value": adam(behavior.value.parameters(), value_lr),
        }
        if probe is not None:
            self.optimizers["probe"] = adam(probe.parameters(), probe_lr)

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    @property
    def action_dim(self) -> int:
        return self.behavior.actor.net[-1].out_features // 2

    # ---- acting -------------------------------------------------------------------------
    @torch.no_grad()
    def act(
        self, image: np.ndarray, state: PolicyState | None, *, explore: bool
    ) -> tuple[np.ndarray, PolicyState]:
        """image uint8 (N, H, W, 3) -> action (N, A) in [-1, 1]; mean action unless exploring."""
        obs = torch.as_tensor(np.ascontiguousarray(image), device=self.device)
        if state is None:
            latent = self.world_model.rssm.initial(obs.shape[0], self.device)
            state = PolicyState(latent, torch.zeros(obs.shape[0], self.action_dim, device=self.device))
        embed = self.world_model.encoder(self.objective.act_view(obs))
        latent, _ = self.world_model.rssm.obs_step(state.latent, state.action, embed)
        if explore:
            action = self.behavior.actor(latent.feat).sample()
            action = (action + self.expl_noise * torch.randn_like(action)).clamp(-1, 1)
        elif self.eval_action == "sample-mode":
            action = self.behavior.actor.sample_mode(latent.feat)
        else:
            action = self.behavior.actor.mode(latent.feat)
        return action.cpu().numpy(), PolicyState(latent, action)

    # ---- learning -----------------------------------------------------------------------
    def _autocast(self):
        """bf16 autocast of the update's matmuls and convolutions when `amp` is on; what is
        carried or summed stays float32 (docs/method.md §9), as do the optimisers. On CPU it pays
        only where the cores have bf16 instructions, AMX or AVX512-BF16; without them oneDNN
        emulates bf16, far slower (docs/performance.md, speeds measured before §9's rules)."""
        if self.amp:
            return torch.autocast(self.device.type, dtype=torch.bfloat16, cache_enabled=not self.capturable)
        return contextlib.nullcontext()

    def _backward(self, name: str, loss: torch.Tensor) -> torch.Tensor:
        """The clipped gradient of `loss` in the parameters of optimiser `name`; its norm."""
        opt = self.optimizers[name]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        params = [p for group in opt.param_groups for p in group["params"]]
        return nn.utils.clip_grad_norm_(params, self.grad_clip)

    def _step(self, name: str, loss: torch.Tensor) -> torch.Tensor:
        norm = self._backward(name, loss)
        self.optimizers[name].step()
        return norm

    def update(
        self, batch: Batch, *, train_actor: bool = True, train_probe: bool = True,
    ) -> dict[str, torch.Tensor]:
        """One step of every part. The caller's schedule says which: with `train_actor=False`
        (the actor warm-up) the actor is left as it is and imagination runs without a graph,
        but the value still learns; with `train_probe=False` the probe decoder is left out.
        With `update_order="joint"` (Dreamer v1's) the world model, actor and value step together
        at the end, so imagination sees the world model from before this update; with
        "sequential" each steps as soon as its gradient is in.

        Nothing here waits for the device (no `.item()`, no check of the losses): the caller
        checks a phase's losses at once (`check_finite`), so on CUDA the host queues the next
        update while this one runs."""
        joint = self.update_order == "joint"
        step = self._backward if joint else self._step
        with self._autocast():
            model_loss, metrics, post, view = self.objective.loss(self.world_model, batch)
        metrics["grad/model"] = step("model", model_loss)
        if self.probe is not None and train_probe:
            with self._autocast():
                probe_loss = image_nll(self.probe, post.feat.detach(), view.detach())
            metrics["loss/probe"] = probe_loss.detach()
            metrics["grad/probe"] = self._step("probe", probe_loss)
        start = post.detach().map(lambda x: x.reshape(-1, x.shape[-1]))
        graph = torch.enable_grad() if train_actor else torch.no_grad()
        with frozen(self.world_model, self.behavior.value), self._autocast(), graph:
            imagined = self.behavior.actor_loss(
                self.world_model.rssm, self.world_model.reward, start)
        actor_loss, feat, returns, weight = imagined[:4]
        with self._autocast():
            value_loss = self.behavior.value_loss(feat, returns, weight)
        if train_actor:
            metrics["grad/actor"] = step("actor", actor_loss)
        metrics["grad/value"] = step("value", value_loss)
        if joint:
            for name in ("model", "actor", "value") if train_actor else ("model", "value"):
                self.optimizers[name].step()
        metrics.update({
            "loss/actor": actor_loss, "loss/value": value_loss,
            "imagine/return": returns.mean(), "imagine/action_std": self._action_std(feat),
            **imagined.metrics,
        })
        return {k: v.detach().float() for k, v in metrics.items()}

    def _action_std(self, feat: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.behavior.actor._params(feat[0].detach())[1].mean()

    # ---- persistence --------------------------------------------------------------------
    def optimizer_state(self) -> dict:
        return {name: opt.state_dict() for name, opt in self.optimizers.items()}

    def load_optimizer_state(self, state: dict) -> None:
        for name, opt in self.optimizers.items():
            opt.load_state_dict(state[name])

