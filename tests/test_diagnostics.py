"""The diagnostic scripts under benchmarks/ whose figures docs/results.md quotes: the parts their
conclusions rest on, against the real physics and hand computations."""

import numpy as np
import pytest
import torch
from dm_control import suite

from benchmarks.actor_only import agent_from_checkpoint
from benchmarks.model_ranking import copy_scene, spearman, true_return
from benchmarks.reacher_targets import ridge_r2, target_offset
from dreaming_cli.agent.build import build_agent
from dreaming_cli.config import build_config


@pytest.mark.parametrize("domain,task", [("reacher", "easy"), ("cartpole", "balance"), ("ball_in_cup", "catch")])
def test_a_copied_scene_plays_out_as_the_source_does(domain, task):
    """model_ranking's env returns come from a second env made the first's: the same state, the
    same per-episode target (reacher's lives in the model), so the same rewards step for step."""
    source = suite.load(domain, task, task_kwargs={"random": 1})
    probe = suite.load(domain, task, task_kwargs={"random": 2})  # another target, another start
    rng = np.random.default_rng(0)
    spec = source.action_spec()
    source.reset()
    for _ in range(7):
        source.step(rng.uniform(spec.minimum, spec.maximum))
    probe.reset()
    copy_scene(source, probe)
    actions = rng.uniform(spec.minimum, spec.maximum, (12, *spec.shape))
    # true_return plays on a copy as well; its discounted sum must be the source's own rewards
    repeat, gamma = 2, 0.9
    want_from_copy = true_return(source, probe, actions, repeat, gamma)
    rewards = [sum(source.step(a).reward or 0.0 for _ in range(repeat)) for a in actions]
    assert want_from_copy == pytest.approx(sum(gamma ** k * r for k, r in enumerate(rewards)), abs=1e-9)
    if domain == "reacher":
        np.testing.assert_array_equal(probe.physics.named.model.geom_pos["target"],
                                      source.physics.named.model.geom_pos["target"])


def test_spearman_is_the_rank_correlation():
    a = np.array([1.0, 5.0, 2.0, 9.0])
    assert spearman(a, a * 3 + 1) == pytest.approx(1.0)
    assert spearman(a, -a) == pytest.approx(-1.0)
    # ranks (0, 2, 1, 3) against (1, 0, 2, 3): d = (-1, 2, -1, 0), 1 - 6·Σd²/(n(n²-1)) = 1 - 36/60
    assert spearman(a, np.array([2.0, 1.0, 3.0, 4.0])) == pytest.approx(0.4)


def test_target_offset_finds_the_red_disc():
    image = np.full((64, 64, 3), 40, np.uint8)
    image[8:12, 44:48] = (220, 30, 30)  # a red square up and to the right of the centre
    x, y = target_offset(image)
    assert x == pytest.approx((46 - 32) / 32) and y == pytest.approx((32 - 10) / 32)
    assert target_offset(np.full((64, 64, 3), 40, np.uint8)) is None


def test_ridge_r2_is_one_for_a_linear_target_and_near_zero_for_noise():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, 5))
    y = x @ rng.normal(size=(5, 2))
    assert ridge_r2(x[:200], y[:200], x[200:], y[200:], alpha=1e-3) == pytest.approx(1.0, abs=1e-4)
    noise = rng.normal(size=(400, 2))
    assert abs(ridge_r2(x[:200], noise[:200], x[200:], noise[200:])) < 0.1


@pytest.mark.parametrize("keep_actor", [False, True])
def test_actor_only_keeps_the_world_model_and_the_actor_only_if_asked(keep_actor):
    """`benchmarks.actor_only --keep-actor` trains the checkpoint's own actor; without it a
    fresh one, on the checkpoint's world model and value either way."""
    cfg = build_config("smoke")
    torch.manual_seed(1)
    trained = build_agent(cfg, action_dim=1, device="cpu")
    ckpt = {"action_dim": 1, "agent": trained.state_dict()}
    torch.manual_seed(2)
    agent = agent_from_checkpoint(ckpt, cfg, keep_actor=keep_actor)
    mine, theirs = agent.state_dict(), ckpt["agent"]
    assert all(torch.equal(mine[k], theirs[k]) for k in theirs
               if k.startswith(("world_model.", "behavior.value.")))
    same_actor = [torch.equal(mine[k], theirs[k]) for k in theirs
                  if k.startswith("behavior.actor.") and k.endswith("weight")]
    assert same_actor and all(same_actor) == keep_actor and any(same_actor) == keep_actor
