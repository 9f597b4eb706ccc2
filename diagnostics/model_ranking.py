"""Does a checkpoint's world model rank action sequences as the real env does?

    python -m diagnostics.model_ranking CKPT [--episodes 2] [--every 4] [--until 24] [--seed 321]

Along episodes of the checkpoint's own policy (mean action), every `--every` agent steps the
physics state is copied into a second env of the task and six open-loop sequences of H agent
steps (constant −1, 0, +1, three uniform random) are played there; the model rolls the same
sequences from its posterior at that step (prior + reward head). Both returns are discounted
with the run's γ. A model that can guide an actor ranks the sequences as the env does; the
Spearman correlation per state and how often the model's best is the env's best say whether it
does; the reward head on the visited posterior states, against the rewards the env gave, says
whether the model sees reward where there is none. A diagnostic of docs/results.md (the cartpole-balance and reacher-easy failures).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from dm_control.rl import control

from dreaming_cli.agent.agent import PolicyState
from dreaming_cli.envs import gl
from dreaming_cli.parts import env_from_config
from dreaming_cli.training.restore import restore_agent

SEQUENCES = ("-1", "0", "+1", "random0", "random1", "random2")


def bare(env) -> control.Environment:
    """The dm_control environment under the project's wrappers."""
    while not isinstance(env, control.Environment):
        env = env._env
    return env


def sequences(horizon: int, action_dim: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    out = {"-1": -np.ones((horizon, action_dim)), "0": np.zeros((horizon, action_dim)),
           "+1": np.ones((horizon, action_dim))}
    for i in range(3):
        out[f"random{i}"] = rng.uniform(-1, 1, (horizon, action_dim))
    return out


MODEL_FIELDS = ("body_pos", "body_quat", "geom_pos", "geom_quat", "site_pos", "site_quat")
"""What tasks randomise in the model itself at reset (reacher's target, ...), copied with the state."""


def copy_scene(source, probe) -> None:
    """The probe env's physics made the source's: the state, the mocap bodies, and the model
    fields a task's reset may have moved."""
    src, dst = bare(source).physics, bare(probe).physics
    for name in MODEL_FIELDS:
        getattr(dst.model, name)[:] = getattr(src.model, name)
    with dst.reset_context():
        dst.set_state(src.get_state())
        dst.data.mocap_pos[:] = src.data.mocap_pos
        dst.data.mocap_quat[:] = src.data.mocap_quat


def true_return(env, probe, actions: np.ndarray, repeat: int, gamma: float) -> float:
    probe.reset()
    copy_scene(env, probe)
    raw = bare(probe)
    total = 0.0
    for k, action in enumerate(actions):
        total += gamma ** k * sum((raw.step(action).reward or 0.0) for _ in range(repeat))
    return total


@torch.no_grad()
def model_return(agent, latent, actions: np.ndarray, gamma: float) -> float:
    rssm, reward = agent.world_model.rssm, agent.world_model.reward
    state, total = latent, 0.0
    for k, action in enumerate(actions):
        state = rssm.img_step(state, torch.as_tensor(action[None], dtype=torch.float32))
        total += gamma ** k * float(reward(state.feat))
    return total


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--every", type=int, default=4, help="agent steps between probed states")
    parser.add_argument("--until", type=int, default=24, help="last agent step probed")
    parser.add_argument("--seed", type=int, default=321)
    args = parser.parse_args()
    gl.select_gl_backend()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)  # the posterior samples s_t
    restored = restore_agent(args.checkpoint, device=torch.device("cpu"))
    cfg, agent = restored.cfg, restored.agent
    horizon, gamma, repeat = cfg.behavior.horizon, cfg.behavior.discount, cfg.env.action_repeat
    env, probe = env_from_config(cfg, seed=args.seed), env_from_config(cfg, seed=args.seed + 1)
    action_dim = env.action_spec().shape[0]
    plays = sequences(horizon, action_dim, np.random.default_rng(0))
    truths, models, rewards = [], [], []
    for episode in range(args.episodes):
        time_step, state, t = env.reset(), None, 0
        while not time_step.last() and t <= args.until:
            image = torch.as_tensor(np.ascontiguousarray(time_step.observation["image"][None]))
            with torch.no_grad():
                if state is None:
                    state = PolicyState(agent.world_model.rssm.initial(1, "cpu"), torch.zeros(1, action_dim))
                embed = agent.world_model.encoder(agent.objective.act_view(image))
                latent, _ = agent.world_model.rssm.obs_step(state.latent, state.action, embed)
                action = agent.behavior.actor.mode(latent.feat)
                if t > 0:  # the reward head where the last step led, beside the reward it got
                    rewards.append((float(agent.world_model.reward(latent.feat)), float(time_step.reward)))
            if t % args.every == 0:
                truth = [true_return(env, probe, a, repeat, gamma) for a in plays.values()]
                model = [model_return(agent, latent, a, gamma) for a in plays.values()]
                truths.append(truth)
                models.append(model)
                print(f"episode {episode} step {t:3d}  env " + " ".join(f"{n}:{v:6.1f}" for n, v in zip(plays, truth))
                      + "  | model " + " ".join(f"{v:6.1f}" for v in model), flush=True)
            state = PolicyState(latent, action)
            time_step = env.step(action.numpy()[0])
            t += 1
    truth, model = np.array(truths), np.array(models)
    predicted, actual = np.array(rewards).T
    print(f"reward head on the visited posterior states: mean {predicted.mean():.2f} per agent step, "
          f"the env's {actual.mean():.2f} (mean |error| {np.abs(predicted - actual).mean():.2f})")
    rho = [spearman(a, b) for a, b in zip(truth, model)]
    print(f"states probed: {len(rho)}; Spearman rank correlation, model vs env, mean {np.nanmean(rho):.2f} "
          f"(per state {np.round(rho, 2).tolist()}); the model's best is the env's best in "
          f"{np.mean(truth.argmax(1) == model.argmax(1)):.0%}; mean |model − env| {np.abs(truth - model).mean():.1f}")


if __name__ == "__main__":
    main()
