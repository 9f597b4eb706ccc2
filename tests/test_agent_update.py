"""One `Agent.update` per method and ablation on a random smoke batch, and the gradient walls
between its parts: the actor and the probe decoder never train the world model."""
from __future__ import annotations

import math

import pytest
import torch

from dreaming_cli.agent import behavior
from dreaming_cli.agent.agent import NonFiniteLossError, check_finite
from dreaming_cli.agent.batch import Batch
from dreaming_cli.agent.behavior import frozen
from dreaming_cli.parts import build_agent
from dreaming_cli.agent.objectives.terms import image_nll
from dreaming_cli.config import build_config

from benchmarks.update_speed import ACTION_DIM as KIT_ACTION_DIM


ACTION_DIM = 2

VARIANTS = {
    "dreaming": {},
    "dreamer": {"objective.method": "dreamer"},
    "dreamer-nce": {"objective.method": "dreamer-nce"},
    "shared": {"objective.contrast_dynamics": "shared"},
    "augment-none": {"objective.augment": "none"},
    "augment-jitter": {"objective.augment": "jitter"},
    "augment-crop+jitter": {"objective.augment": "crop+jitter"},
    "per-frame-crop": {"objective.per_frame_crop": True},
    "overshoot-0": {"objective.overshoot": 0},
    "overshoot-1": {"objective.overshoot": 1},
}


def make(overrides: dict | None = None, seed: int = 0, action_dim: int = ACTION_DIM):
    torch.manual_seed(seed)
    cfg = build_config("smoke", overrides or {})
    return cfg, build_agent(cfg, action_dim=action_dim, device="cpu")


def smoke_batch(cfg, seed: int = 0, action_dim: int = ACTION_DIM) -> Batch:
    g = torch.Generator().manual_seed(seed)
    b, l, s = cfg.train.batch_size, cfg.train.seq_len, cfg.render_size
    return Batch(
        image=torch.randint(0, 256, (b, l, s, s, 3), dtype=torch.uint8, generator=g),
        action=torch.rand(b, l, action_dim, generator=g) * 2 - 1,
        reward=torch.randn(b, l, generator=g),
    )


def snapshot(*modules) -> list[torch.Tensor]:
    return [p.detach().clone() for m in modules for p in m.parameters()]


def same(before: list[torch.Tensor], *modules) -> bool:
    after = [p for m in modules for p in m.parameters()]
    return len(before) == len(after) and all(torch.equal(a, b) for a, b in zip(before, after))


@pytest.mark.parametrize("name", list(VARIANTS))
def test_one_update_runs_and_reports_finite_metrics(name):
    cfg, agent = make(VARIANTS[name])
    method = cfg.objective.method
    if method == "dreaming":
        with torch.no_grad():
            agent.objective.critic.zero_()
    models = (agent.world_model, agent.objective)
    before = {part: snapshot(*mods) for part, mods in {
        "model": models, "actor": (agent.behavior.actor,), "value": (agent.behavior.value,),
        "probe": (agent.probe,) if agent.probe is not None else (),
    }.items()}
    metrics = agent.update(smoke_batch(cfg))

    for key, value in metrics.items():
        assert value.dim() == 0 and torch.isfinite(value), key
    required = {"loss/reward", "loss/kl_0", "loss/model", "grad/model", "loss/actor", "loss/value",
                "grad/actor", "grad/value", "imagine/return", "imagine/action_std"}
    assert required <= set(metrics)
    B = cfg.train.batch_size
    if method == "dreaming":
        K = cfg.objective.overshoot
        for k in range(K + 1):
            # the metrics are of the loss before the step: zero critic -> log(B(K+1)) exactly
            assert metrics[f"loss/nce_{k}"].item() == pytest.approx(math.log(B * (K + 1)), abs=1e-5)
        for k in range(1, K + 1):
            assert f"loss/kl_{k}" in metrics
        assert f"loss/nce_{K + 1}" not in metrics and f"loss/kl_{K + 1}" not in metrics
    elif method == "dreamer":
        assert "loss/image" in metrics and agent.probe is None and "loss/probe" not in metrics
    else:
        assert "loss/nce" in metrics and "loss/nce_0" not in metrics
    if agent.probe is not None:
        assert "loss/probe" in metrics and "grad/probe" in metrics
    # every part was stepped
    assert not same(before["model"], *models)
    assert not same(before["actor"], agent.behavior.actor)
    assert not same(before["value"], agent.behavior.value)
    if agent.probe is not None:
        assert not same(before["probe"], agent.probe)


def test_render_size_follows_the_crop():
    assert build_config("smoke").render_size == 72
    assert build_config("smoke", {"objective.augment": "jitter"}).render_size == 64
    assert build_config("smoke", {"objective.method": "dreamer"}).render_size == 64


def test_actor_step_changes_no_world_model_or_value_parameter():
    cfg, agent = make()
    batch = smoke_batch(cfg)
    with torch.no_grad():
        _, _, post, _ = agent.objective.loss(agent.world_model, batch)
    frozen_parts = (agent.world_model, agent.objective, agent.behavior.value)
    before_frozen = snapshot(*frozen_parts)
    before_actor = snapshot(agent.behavior.actor)
    start = post.detach().map(lambda x: x.reshape(-1, x.shape[-1]))
    with frozen(agent.world_model, agent.behavior.value):
        loss, *_ = agent.behavior.actor_loss(
            agent.world_model.rssm, agent.world_model.reward, start)
    norm = agent._step("actor", loss)
    assert torch.isfinite(norm) and norm > 0
    for module in frozen_parts:
        for p in module.parameters():
            assert p.grad is None
            assert p.requires_grad  # `frozen` gave the flags back
    assert same(before_frozen, *frozen_parts)
    assert not same(before_actor, agent.behavior.actor)


@pytest.mark.parametrize("order", ["joint", "sequential"])
def test_update_actor_step_leaves_world_model_and_value_without_gradient(monkeypatch, order):
    """The path `update` itself takes: the actor's backward adds no gradient to a world-model,
    objective or value parameter (`frozen` around the imagination). In the joint order those
    hold their own gradients, not yet stepped, at that moment; they must come out unchanged."""
    cfg, agent = make({"optim.update_order": order})
    original = agent._backward
    seen = {}

    def grads(params):
        return [None if p.grad is None else p.grad.clone() for p in params]

    def spy(name, loss):
        watched = [p for m in (agent.world_model, agent.objective, agent.behavior.value)
                   for p in m.parameters()]
        before = grads(watched) if name == "actor" else None
        norm = original(name, loss)
        if name == "actor":
            seen["unchanged"] = all(
                (a is None and b is None) or (a is not None and b is not None and torch.equal(a, b))
                for a, b in zip(before, grads(watched)))
            seen["model_grads"] = sum(g is not None for g in before)
            seen["actor"] = [p.grad for p in agent.behavior.actor.parameters()]
        return norm

    monkeypatch.setattr(agent, "_backward", spy)
    agent.update(smoke_batch(cfg))
    assert seen["unchanged"]
    assert all(g is not None for g in seen["actor"])
    if order == "joint":  # the world model's gradient waits for the common step
        assert seen["model_grads"] > 0


def _after_one_update(order: str, model_lr: float) -> dict:
    cfg, agent = make({"optim.update_order": order, "optim.model_lr": model_lr})
    torch.manual_seed(1)
    agent.update(smoke_batch(cfg))
    return snapshot(agent.behavior.actor, agent.behavior.value)


def test_joint_order_imagines_on_the_world_model_from_before_the_update():
    """Dreamer v1's order: the actor's and the value's steps do not depend on the world
    model's step in the same update (a model learning rate of 0 changes neither); in the
    sequential order they do."""
    joint, joint_still = _after_one_update("joint", 6e-4), _after_one_update("joint", 0.0)
    assert all(torch.equal(a, b) for a, b in zip(joint, joint_still))
    seq, seq_still = _after_one_update("sequential", 6e-4), _after_one_update("sequential", 0.0)
    assert not all(torch.equal(a, b) for a, b in zip(seq, seq_still))
    # with the model unstepped the two orders are the same update
    assert all(torch.equal(a, b) for a, b in zip(joint_still, seq_still))


def test_update_order_by_preset_and_for_configs_that_predate_it(tmp_path):
    from dreaming_cli.commands.train import _check_same_run
    from dreaming_cli.config import from_dict, to_dict
    from dreaming_cli.errors import ConfigError

    assert build_config("paper").optim.update_order == "joint"
    assert build_config("cpu").optim.update_order == "sequential"
    with pytest.raises(ConfigError, match="Unknown optim.update_order 'later'"):
        build_config("smoke", {"optim.update_order": "later"})
    saved = to_dict(build_config("cpu"))
    del saved["optim"]["update_order"]
    assert from_dict(saved).optim.update_order == "sequential"  # the order the run had
    _check_same_run(saved, to_dict(build_config("cpu")), tmp_path)
    with pytest.raises(ConfigError, match=r"different config \(optim\.update_order\)"):
        _check_same_run(saved, to_dict(build_config("cpu", {"optim.update_order": "joint"})), tmp_path)


def test_probe_decoder_gets_no_gradient_into_the_world_model():
    cfg, agent = make()
    assert agent.probe is not None
    batch = smoke_batch(cfg)
    _, _, post, view = agent.objective.loss(agent.world_model, batch)
    before = snapshot(agent.world_model, agent.objective)
    loss = image_nll(agent.probe, post.feat.detach(), view.detach())
    agent._step("probe", loss)
    for module in (agent.world_model, agent.objective, agent.behavior):
        for p in module.parameters():
            assert p.grad is None
    assert all(p.grad is not None for p in agent.probe.parameters())
    assert same(before, agent.world_model, agent.objective)


def test_model_step_touches_only_the_model_optimiser():
    cfg, agent = make()
    loss, *_ = agent.objective.loss(agent.world_model, smoke_batch(cfg))
    behaviour = snapshot(agent.behavior, agent.probe)
    agent._step("model", loss)
    assert same(behaviour, agent.behavior, agent.probe)
    assert all(p.grad is None for p in agent.behavior.parameters())
    owned = {id(p) for g in agent.optimizers["model"].param_groups for p in g["params"]}
    assert owned == {id(p) for m in (agent.world_model, agent.objective) for p in m.parameters()}
    # the critic and the linear dynamics are trained with the model
    assert id(agent.objective.critic) in owned
    assert id(agent.objective.dynamics.w_z.weight) in owned


def test_check_finite_names_the_culprits_of_the_first_bad_update():
    """A phase's losses are checked at once: the terms named are those of the first update with a
    NaN/inf (those after it stepped with it, and are NaN throughout); other metrics aren't losses."""
    good = {"loss/a": torch.tensor(1.0), "loss/b": torch.tensor(-2.0), "grad/a": torch.tensor(float("inf"))}
    check_finite([good, good])
    check_finite([])
    first = {**good, "loss/nce_2": torch.tensor(float("nan")), "loss/kl_1": torch.tensor(float("inf"))}
    after = {k: torch.tensor(float("nan")) for k in good}
    with pytest.raises(NonFiniteLossError) as err:
        check_finite([good, first, after])
    assert err.value.terms == ["loss/nce_2", "loss/kl_1"]
    assert "loss/nce_2" in str(err.value) and "loss/kl_1" in str(err.value)


def test_an_update_with_a_nan_loss_is_named_by_its_phase_check():
    cfg, agent = make()
    batch = smoke_batch(cfg)
    fine = agent.update(batch)
    batch.reward[0, 0] = float("nan")
    with pytest.raises(NonFiniteLossError) as err:
        check_finite([fine, agent.update(batch)])
    assert "loss/reward" in err.value.terms and "loss/kl_0" not in err.value.terms


def test_act_returns_bounded_actions_and_carries_state():
    cfg, agent = make()
    images = smoke_batch(cfg).image[:, 0]
    action, state = agent.act(images.numpy(), None, explore=False)
    assert action.shape == (cfg.train.batch_size, ACTION_DIM)
    assert (abs(action) <= 1).all()
    action2, state2 = agent.act(images.numpy(), state, explore=True)
    assert (abs(action2) <= 1).all()
    assert not torch.equal(state2.latent.deter, state.latent.deter)


def test_the_probe_trains_exactly_when_the_schedule_says():
    """The loop's schedule decides (every `objective.probe_every`-th update of the run's counter,
    test_loop.py); the agent steps the probe when told to and leaves it alone otherwise."""
    cfg, agent = make()
    torch.manual_seed(0)
    b, length, size = 2, 5, cfg.render_size
    batch = Batch(torch.randint(0, 256, (b, length, size, size, 3), dtype=torch.uint8),
                  torch.rand(b, length, ACTION_DIM) * 2 - 1, torch.rand(b, length))
    for flag in (True, False, False, True):
        before = [p.clone() for p in agent.probe.parameters()]
        metrics = agent.update(batch, train_probe=flag)
        changed = any(not torch.equal(a, p) for a, p in zip(before, agent.probe.parameters()))
        assert changed == flag == ("loss/probe" in metrics)


AMP_TOLERANCE = dict(rel=2e-2, abs=2e-3)
"""Of each loss under `train.amp` against float32, one update from the same weights and batch:
bf16 matmul inputs keep ~3 significant digits; the worst seen at the smoke preset is the actor
loss, 1.0e-2 relative (8.6e-4 absolute), the world-model terms within 2e-3."""


@pytest.mark.parametrize("method", ["dreaming", "dreamer", "dreamer-nce"])
def test_bf16_autocast_keeps_returns_discounts_and_losses_float32(method, monkeypatch):
    """`train.amp` (bf16 autocast) on the CPU, whose AVX512-BF16/AMX kernels run it natively
    where present: γ reaches the λ-return exactly and every input and output of it is float32;
    every world-model term, the actor's and the value's losses come out float32 and within
    AMP_TOLERANCE of the float32 update; every part steps."""
    seen = []
    exact = behavior.lambda_return

    def recording(reward, value, discount, bootstrap, lambda_):
        returns = exact(reward, value, discount, bootstrap, lambda_)
        seen.append((reward, value, discount, bootstrap, returns))
        return returns

    monkeypatch.setattr(behavior, "lambda_return", recording)
    cfg, agent = make({"objective.method": method})
    _, amp_agent = make({"objective.method": method, "train.amp": True})
    amp_agent.load_state_dict(agent.state_dict())
    batch = smoke_batch(cfg)
    model, actor = snapshot(amp_agent.world_model), snapshot(amp_agent.behavior.actor)
    with amp_agent._autocast():
        terms = amp_agent.objective.loss(amp_agent.world_model, batch).metrics
    assert {k: v.dtype for k, v in terms.items()} == {k: torch.float32 for k in terms}
    seen.clear()
    torch.manual_seed(1)
    full = agent.update(batch)
    torch.manual_seed(1)
    half = amp_agent.update(batch)
    assert not same(model, amp_agent.world_model) and not same(actor, amp_agent.behavior.actor)
    assert len(seen) == 2
    for tensor in seen[1]:
        assert tensor.dtype == torch.float32
    discount = seen[1][2]
    assert torch.equal(discount, torch.full_like(discount, cfg.behavior.discount))
    losses = [k for k in full if k.startswith("loss/")]
    assert {"loss/model", "loss/reward", "loss/kl_0", "loss/actor", "loss/value"} <= set(losses)
    for key in losses:
        assert half[key].item() == pytest.approx(full[key].item(), **AMP_TOLERANCE), key


def test_actor_warmup_update_leaves_the_actor_and_trains_the_rest():
    cfg, agent = make()
    actor, value = snapshot(agent.behavior.actor), snapshot(agent.behavior.value)
    model = snapshot(agent.world_model)
    metrics = agent.update(smoke_batch(cfg), train_actor=False)
    assert same(actor, agent.behavior.actor)
    assert not same(value, agent.behavior.value) and not same(model, agent.world_model)
    assert "grad/actor" not in metrics and torch.isfinite(metrics["loss/value"])
    agent.update(smoke_batch(cfg, seed=1))
    assert not same(actor, agent.behavior.actor)


def test_compiled_rssm_steps_give_the_eager_update():
    """`train.compile`: the same losses as eager from the same weights and seed (the compiled
    steps draw eager's noise)."""
    cfg, eager = make(action_dim=KIT_ACTION_DIM)
    _, compiled = make({"train.compile": True}, action_dim=KIT_ACTION_DIM)
    assert set(eager.state_dict()) == set(compiled.state_dict())
    compiled.load_state_dict(eager.state_dict())
    batch = smoke_batch(cfg, action_dim=KIT_ACTION_DIM)
    torch.manual_seed(3)
    want = eager.update(batch)
    torch.manual_seed(3)
    got = compiled.update(batch)
    for key in ("loss/model", "loss/kl_0", "loss/reward", "loss/actor", "loss/value"):
        assert got[key].item() == pytest.approx(want[key].item(), rel=1e-4, abs=1e-5), key


def test_eval_action_follows_the_config():
    """`mean` acts with tanh(mean); `sample-mode` with Dreamer v1's likeliest of 100 draws."""
    image = torch.randint(0, 256, (3, 64, 64, 3), dtype=torch.uint8).numpy()
    _, mean_agent = make()
    _, mode_agent = make({"train.eval_action": "sample-mode"})  # same seed: same weights
    torch.manual_seed(1)
    mean_action, state = mean_agent.act(image, None, explore=False)
    torch.manual_seed(1)
    mode_action, _ = mode_agent.act(image, None, explore=False)
    torch.manual_seed(1)
    latent, _ = mean_agent.world_model.rssm.obs_step(
        mean_agent.world_model.rssm.initial(3, "cpu"), torch.zeros(3, ACTION_DIM),
        mean_agent.world_model.encoder(mean_agent.objective.act_view(torch.as_tensor(image))))
    torch.testing.assert_close(torch.as_tensor(mean_action), mean_agent.behavior.actor.mode(latent.feat))
    assert (abs(mode_action) > 0.99).all()  # init std 5: the squashed density's mode is at the edge


def test_unknown_eval_action_is_refused():
    from dreaming_cli.errors import ConfigError

    with pytest.raises(ConfigError, match="eval_action"):
        build_config("smoke", {"train.eval_action": "median"})
