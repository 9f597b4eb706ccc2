"""The diagnostic scripts under diagnostics/ whose figures docs/results.md quotes: the parts their
conclusions rest on, against the real physics and hand computations."""

import numpy as np
import pytest
import torch
from dm_control import suite

from diagnostics.actor_only import agent_from_checkpoint
from diagnostics.connector_play import play_episode, scripted_policy
from diagnostics.model_ranking import copy_scene, spearman, true_return
from diagnostics.reacher_targets import ridge_r2, target_offset
from diagnostics.state_probe import (
    component_names, episodes_per_render_size, features, fit_cnn, fit_mlp, parse_where, pixel_pairs, play, probe,
    state_vector)
from dreaming_cli.parts import build_agent
from dreaming_cli.agent.rssm import State
from dreaming_cli.config import build_config
from dreaming_cli.envs import gl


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
    """`diagnostics.actor_only --keep-actor` trains the checkpoint's own actor; without it a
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


def test_state_probe_reads_the_tasks_own_observation_step_for_step():
    """The probe's targets are the dm_control task's low-dimensional observation at each frame
    of the played episode: cartpole's five, the last one the pole's angular velocity."""
    gl.select_gl_backend()
    from dreaming_cli.parts import env_from_config

    cfg = build_config("smoke", task="cartpole-balance")
    env = env_from_config(cfg, seed=3)
    assert component_names(env) == ["position[0]", "position[1]", "position[2]", "velocity[0]", "velocity[1]"]
    (episode,) = play(env, 1, [0.5], seed=0)
    assert len(episode["state"]) == len(episode["image"]) == len(episode["action"])
    np.testing.assert_array_equal(episode["state"][-1], state_vector(env))  # the last frame's physics
    cos, sin = episode["state"][:, 1], episode["state"][:, 2]
    np.testing.assert_allclose(cos ** 2 + sin ** 2, 1.0, atol=1e-9)
    assert np.all(np.abs(episode["action"][1:]) <= 0.5) and not episode["action"][0].any()


def test_state_probe_renders_each_frame_size_once_over_the_same_physics():
    """A cropping method's checkpoint is probed on its larger frames, a non-cropping one on 64 × 64,
    both over the same episodes: one play per size, not per checkpoint, the states equal."""
    gl.select_gl_backend()
    cfgs = [build_config("smoke", task="cartpole-balance", overrides={"objective.method": method})
            for method in ("dreaming", "dreamer", "dreaming")]
    assert cfgs[0].render_size == 72 and cfgs[1].render_size == 64
    episodes_at, env = episodes_per_render_size(cfgs, episodes=2, scales=[1.0], seed=0)
    assert sorted(episodes_at) == [64, 72]
    for size, episodes in episodes_at.items():
        assert all(e["image"].shape[1:] == (size, size, 3) for e in episodes)
    for a, b in zip(episodes_at[64], episodes_at[72]):
        np.testing.assert_array_equal(a["state"], b["state"])
        np.testing.assert_array_equal(a["action"], b["action"])
    assert component_names(env)[0] == "position[0]"


def test_state_probe_pairs_the_imagined_latent_with_the_state_k_steps_on():
    """Horizon k: the prior rolled k steps from the posterior at t with the actions that led into
    t+1..t+k, beside the true state at t+k; k = 0 is the posterior itself."""
    cfg = build_config("smoke")
    torch.manual_seed(0)
    agent = build_agent(cfg, action_dim=2, device="cpu").eval()
    rng = np.random.default_rng(0)
    length, context = 12, 3
    episodes = [{"image": rng.integers(0, 255, (length, 64, 64, 3), dtype=np.uint8),
                 "action": rng.uniform(-1, 1, (length, 2)).astype(np.float32),
                 "state": np.arange(length, dtype=np.float64)[:, None] + 100 * i} for i in range(2)]
    pairs = features(agent, episodes, [0, 1, 4], context)
    for k in (0, 1, 4):
        for i, (feat, state) in enumerate(pairs[k]):
            np.testing.assert_array_equal(state[:, 0], np.arange(context + k, length) + 100 * i)
            assert feat.shape == (len(state), agent.world_model.rssm.feat_dim)
    # one prior step from the posterior at t = context + j, with the action that led into t + 1:
    # its deterministic part follows from the k = 0 features alone
    stoch_size = agent.world_model.rssm.stoch_size
    post_feat, next_feat = torch.as_tensor(pairs[0][1][0]), torch.as_tensor(pairs[1][1][0])
    j = 2
    prev = State(*(torch.zeros(1, stoch_size),) * 2, post_feat[j:j + 1, :stoch_size], post_feat[j:j + 1, stoch_size:])
    with torch.no_grad():
        step = agent.world_model.rssm.img_step(prev, torch.as_tensor(episodes[1]["action"][context + j + 1][None]))
    np.testing.assert_allclose(next_feat[j, stoch_size:].numpy(), step.deter[0].numpy(), rtol=1e-5, atol=1e-6)


def test_state_probe_scores_a_linear_code_near_one_and_imagined_noise_no_better_than_a_constant():
    """The readout is fitted on the k = 0 features only: applied to latents that have lost the
    state (noise at k = 3), it does worse than predicting the mean (R² < 0)."""
    rng = np.random.default_rng(1)
    mix = rng.normal(size=(2, 6))
    states = [rng.normal(size=(300, 2)) for _ in range(8)]
    coded = {0: [(s @ mix, s) for s in states], 3: [(rng.normal(size=(300, 6)), s) for s in states]}
    scores = probe(coded, scales=2)
    assert np.all(scores[0] > 0.95) and np.all(scores[3] < 0)


def test_state_probe_mlp_reads_a_nonlinear_code_the_ridge_cannot_and_where_picks_frames():
    rng = np.random.default_rng(2)
    states = [rng.uniform(-1, 1, size=(200, 2)) for _ in range(8)]
    squared = {0: [(np.c_[s[:, :1] ** 2, s[:, 1:] ** 2, rng.normal(size=(200, 2))], s ** 2) for s in states]}
    signs = {0: [(np.c_[np.abs(s), rng.normal(size=(200, 2))], s) for s in states]}  # sign lost
    assert np.all(probe(squared, scales=1, readout=lambda x, y: fit_mlp(x, y, updates=500))[0] > 0.9)
    assert np.all(probe(signs, scales=1, readout="ridge")[0] < 0.1)
    # only frames with state[0] > 0: there |x| = x, so the first component becomes readable
    where = parse_where("position[0]>0", ["position[0]", "position[1]"])
    assert where == (0, ">", 0.0)
    kept = probe(signs, scales=1, readout="ridge", where=where)[0]
    assert kept[0] > 0.75 and kept[1] < 0.1
    with pytest.raises(ValueError, match="NAME>VALUE"):
        parse_where("velocity>1", ["position[0]"])


def test_state_probe_pixel_control_reads_what_the_frames_show():
    """The CNN control on two 16 × 16 frames: a bright column whose place is the state's first
    component, and a second component readable only as the change between the frames."""
    rng = np.random.default_rng(3)
    episodes = []
    for _ in range(8):
        cols = rng.integers(0, 16, 41)
        image = np.zeros((41, 16, 16, 3), np.uint8)
        image[np.arange(41), :, cols] = 255
        state = np.c_[cols, np.r_[0, np.diff(cols)]].astype(np.float64)
        episodes.append({"image": image, "state": state})
    pairs = pixel_pairs(episodes, context=1)
    assert pairs[0][0][0].shape == (40, 2 * 16 * 16 * 3) and pairs[0][0][1][0, 0] == episodes[0]["state"][1, 0]
    scores = probe(pairs, scales=1, readout=lambda x, y: fit_cnn(x, y, updates=300))[0]
    assert scores[0] > 0.8 and scores[1] > 0.5


def test_connector_play_oracle_scaled_by_the_repeat_inserts_where_random_does_not():
    """connector_play's ceiling: the expert told the repeat, through the run's pipeline at action
    repeat 8, aligns and fully inserts within 400 env steps; the report reads the physics."""
    gl.select_gl_backend()
    from dreaming_cli.parts import env_from_config

    cfg = build_config("smoke", task="connector-insert", overrides={"env.action_repeat": 8, "env.time_limit": 400})
    env = env_from_config(cfg, seed=5)
    oracle = play_episode(env, scripted_policy("oracle", env, 5, 8), seed=5)
    assert oracle.min_misalignment_mm < 0.1 and oracle.final_misalignment_mm < 0.1
    assert oracle.max_depth_mm == pytest.approx(4.0, abs=0.2)  # on the hole's floor
    assert 0.5 < oracle.inserted_share < 1.0  # in after the descent, and from then on
    # the offset is the socket body's place drawn by the task (the plug starts over the origin)
    assert oracle.socket_offset_mm == pytest.approx(np.linalg.norm(env.physics.named.model.body_pos["socket", :2]) * 1000)
    env = env_from_config(cfg, seed=5)
    random = play_episode(env, scripted_policy("random", env, 5, 8), seed=5)
    assert random.socket_offset_mm == pytest.approx(oracle.socket_offset_mm)  # the same socket
    assert random.inserted_share == 0.0 and random.score < oracle.score
    # never within the clearance of the hole's axis, so no depth in the hole is counted for it
    assert random.min_misalignment_mm > 0.55 and np.isnan(random.max_depth_mm)
