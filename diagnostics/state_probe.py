"""How much of the physical state a checkpoint's latent holds, filtered and imagined.

    python -m diagnostics.state_probe CKPT [CKPT ...] [--episodes 32] [--scales 1.0 0.3]
        [--horizons 0 1 3 7 15] [--context 5] [--readout ridge|mlp] [--where 'position[1]>0.8'] [--pixels]

A linear probe of the representation. Episodes of the checkpoints' task are played with uniform
random actions in [−s, s] for each `--scales` s (the same episodes for every checkpoint, so
methods are compared on the same states; small s keeps cartpole's pole up longer), and at every
agent step the task's own low-dimensional observation is read off the physics (cartpole:
cart position, cos and sin of the pole angle, cart and pole velocities). Per checkpoint, a ridge
regression from the posterior features (from frame `--context` on) to each component is fitted
on half of the episodes and scored (R²) on the other half, both ways round. Horizon k > 0
applies the same readout to the prior rolled k agent steps open loop from the posterior, with
the actions the episode took, against the state k steps later: where R² falls to 0 or below
(worse than guessing the mean) the imagined latent no longer says where the system is, so the
actor's imagined returns over that horizon are guesses. Ridge α = 100 on standardised features;
the frames of one episode are far from independent, so a few dozen episodes are needed before
held-out R² means much (16 gave 0.17 for cartpole's sin θ where 48 gave 0.28). `--readout mlp`
fits a small MLP instead (is the state there at all, not only linearly); `--where` keeps the
frames whose state passes a condition (cartpole near upright: `'position[1]>0.8'`, cos θ);
`--pixels` adds the control: a small CNN trained on the frames (t − 1, t) themselves, the same
folds, so that what the latents lack can be told apart from what the images never showed. A diagnostic of docs/results.md (why the baselines learn cartpole-balance
more slowly).
"""
from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from dreaming_cli.envs import gl
from dreaming_cli.errors import UserError
from dreaming_cli.training.restore import restore_agent

from diagnostics.model_ranking import bare
from diagnostics.reacher_targets import fit_ridge


def state_vector(env) -> np.ndarray:
    """The task's own observation (what a state-based agent would get), flattened."""
    raw = bare(env)
    obs = raw.task.get_observation(raw.physics)
    return np.concatenate([np.asarray(v, np.float64).ravel() for v in obs.values()])


def component_names(env) -> list[str]:
    raw = bare(env)
    names = []
    for key, value in raw.task.get_observation(raw.physics).items():
        size = np.asarray(value).size
        names += [key] if size == 1 else [f"{key}[{i}]" for i in range(size)]
    return names


def play(env, episodes: int, scales: list[float], seed: int) -> list[dict[str, np.ndarray]]:
    """Random-action episodes: frames, the actions that led into them, the state at each."""
    rng = np.random.default_rng(seed)
    action_dim = env.action_spec().shape[0]
    out = []
    for i in range(episodes):
        scale = scales[i % len(scales)]
        time_step = env.reset()
        images, actions, states = [time_step.observation["image"]], [np.zeros(action_dim)], [state_vector(env)]
        while not time_step.last():
            action = rng.uniform(-scale, scale, action_dim)
            time_step = env.step(action)
            images.append(time_step.observation["image"])
            actions.append(action)
            states.append(state_vector(env))
        out.append({"image": np.stack(images), "action": np.stack(actions).astype(np.float32),
                    "state": np.stack(states)})
    return out


@torch.no_grad()
def features(agent, episodes, horizons: list[int], context: int) -> dict[int, list[tuple[np.ndarray, np.ndarray]]]:
    """Per horizon k, per episode: (latent features at t + k imagined from t, true state at t + k)."""
    wm = agent.world_model
    image = torch.as_tensor(np.stack([e["image"] for e in episodes]))
    action = torch.as_tensor(np.stack([e["action"] for e in episodes]))
    post, _ = wm.rssm.observe(wm.encoder(agent.objective.act_view(image)), action)
    length = image.shape[1]
    out = {}
    for k in horizons:
        starts = length - k - context
        state = post.map(lambda x: x[:, context:context + starts].reshape(-1, x.shape[-1]))
        for j in range(1, k + 1):
            step_action = action[:, context + j:context + j + starts].reshape(-1, action.shape[-1])
            state = wm.rssm.img_step(state, step_action)
        feat = state.feat.reshape(len(episodes), starts, -1).numpy()
        out[k] = [(feat[i], e["state"][context + k:context + k + starts]) for i, e in enumerate(episodes)]
    return out


def train_readout(make_net: Callable[[int], torch.nn.Module], inputs: Callable[[np.ndarray], torch.Tensor],
                  x_train: np.ndarray, y_train: np.ndarray, seed: int, updates: int, batch_size: int,
                  weight_decay: float = 0.0, chunk: int | None = None) -> Callable[[np.ndarray], np.ndarray]:
    """Fit `make_net(targets)` to standardised targets by Adam (lr 1e-3) on seeded minibatches
    of `inputs(rows)`; returns a predictor in the targets' own units. The net is built under
    its own seed without touching the global generator; `chunk` bounds the rows per forward
    pass when predicting (None: all at once)."""
    generator = torch.Generator().manual_seed(seed)
    y_mu, y_sd = y_train.mean(0), y_train.std(0) + 1e-6
    y = torch.as_tensor((y_train - y_mu) / y_sd, dtype=torch.float32)
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        net = make_net(y.shape[1])
    optimiser = torch.optim.Adam(net.parameters(), 1e-3, weight_decay=weight_decay)
    for _ in range(updates):
        batch = torch.randint(0, len(x_train), (batch_size,), generator=generator).numpy()
        loss = ((net(inputs(x_train[batch])) - y[batch]) ** 2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()

    def predict(x: np.ndarray) -> np.ndarray:
        step = chunk or max(len(x), 1)
        with torch.no_grad():
            out = torch.cat([net(inputs(x[i:i + step])) for i in range(0, len(x), step)]).numpy()
        return out * y_sd + y_mu

    return predict


def fit_mlp(x_train, y_train, seed: int = 0, updates: int = 1500):
    """A two-layer MLP readout (256 units, ELU), standardised inputs and targets, as a predictor:
    what neither it nor the ridge can read off the latent, the latent hardly holds."""
    mu, sd = x_train.mean(0), x_train.std(0) + 1e-6

    def make_net(targets: int) -> torch.nn.Module:
        return torch.nn.Sequential(torch.nn.Linear(x_train.shape[1], 256), torch.nn.ELU(),
                                   torch.nn.Linear(256, 256), torch.nn.ELU(), torch.nn.Linear(256, targets))

    def inputs(x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor((x - mu) / sd, dtype=torch.float32)

    return train_readout(make_net, inputs, x_train, y_train, seed, updates, batch_size=256, weight_decay=1e-4)


def fit_cnn(x_train, y_train, seed: int = 0, updates: int = 1000):
    """The control: a small CNN (four 4×4 stride-2 convs) trained on the pixels themselves.
    Rows of `x_train` are two frames (t − 1, t) flattened from uint8 (2, S, S, 3), so that
    velocities are readable too. What it reads and the latent's readouts do not is in the
    images and lost by the representation."""
    size = int(round((x_train.shape[1] / 6) ** 0.5))

    def make_net(targets: int) -> torch.nn.Module:
        layers, depth = [], 6
        for out in (16, 32, 64, 64):
            layers += [torch.nn.Conv2d(depth, out, 4, 2, padding=1), torch.nn.ReLU()]
            depth = out
        return torch.nn.Sequential(*layers, torch.nn.Flatten(), torch.nn.Linear(64 * (size // 16) ** 2, targets))

    def inputs(x: np.ndarray) -> torch.Tensor:
        frames = torch.as_tensor(x.reshape(len(x), 2, size, size, 3))
        return (frames.permute(0, 1, 4, 2, 3).reshape(len(x), 6, size, size).float() / 255) - 0.5

    return train_readout(make_net, inputs, x_train, y_train, seed, updates, batch_size=64, chunk=256)


def pixel_pairs(episodes, context: int) -> dict[int, list[tuple[np.ndarray, np.ndarray]]]:
    """Horizon 0 only: frames (t − 1, t) flattened, beside the state at t, from `context` on."""
    pairs = []
    for e in episodes:
        frames = np.stack([e["image"][context - 1:-1], e["image"][context:]], 1)
        pairs.append((frames.reshape(len(frames), -1), e["state"][context:]))
    return {0: pairs}


READOUTS = {"ridge": lambda x, y: fit_ridge(x, y, alpha=100.0), "mlp": fit_mlp, "cnn": fit_cnn}


def parse_where(condition: str, names: list[str]) -> tuple[int, str, float]:
    """`"position[1]>0.8"` -> (component index, ">", 0.8)."""
    for op in (">", "<"):
        name, sep, value = condition.partition(op)
        if sep and name.strip() in names:
            return names.index(name.strip()), op, float(value)
    raise ValueError(f"--where {condition!r}: expected NAME>VALUE or NAME<VALUE, NAME one of {names}")


def probe(per_horizon, scales: int, readout: str | Callable = "ridge",
          where: tuple[int, str, float] | None = None) -> dict[int, np.ndarray]:
    """R² per component and horizon, the readout fitted on the posterior (k = 0) features of
    one half of the episodes and scored on the other half, both ways round. Episode i was
    played at scale i mod `scales`, so the halves alternate in runs of `scales`: each holds
    every scale. `where` keeps only the frames whose state passes it, in fitting and scoring.
    `readout` names one of READOUTS, or is a fit function (x, y) -> predictor."""

    def stack(pairs, episodes):
        x = np.concatenate([pairs[i][0] for i in episodes])
        y = np.concatenate([pairs[i][1] for i in episodes])
        if where is not None:
            index, op, value = where
            keep = y[:, index] > value if op == ">" else y[:, index] < value
            x, y = x[keep], y[keep]
        return x, y

    n = len(per_horizon[0])
    folds = [[i for i in range(n) if (i // scales) % 2 == f] for f in (0, 1)]
    scores = {k: 0.0 for k in per_horizon}
    for train, test in (folds, folds[::-1]):
        fit = READOUTS[readout] if isinstance(readout, str) else readout
        predict = fit(*stack(per_horizon[0], train))
        for k, pairs in per_horizon.items():
            x, y = stack(pairs, test)
            scores[k] += (1 - ((predict(x) - y) ** 2).sum(0) / ((y - y.mean(0)) ** 2).sum(0)) / 2
    return scores


def episodes_per_render_size(cfgs, episodes: int, scales: list[float], seed: int):
    """The same random-action episodes rendered once per frame size among `cfgs`: the methods
    that crop render larger frames (docs/method.md), and each checkpoint is probed on frames
    as it was trained, with the same actions and so the same physics states (checked). Returns
    {render size: episodes} and the last env built (for its observation's names)."""
    from dreaming_cli.parts import env_from_config

    episodes_at: dict[int, list] = {}
    for cfg in cfgs:
        if cfg.render_size not in episodes_at:
            env = env_from_config(cfg, seed=seed)
            episodes_at[cfg.render_size] = play(env, episodes, scales, seed)
    first = next(iter(episodes_at.values()))
    for size, other in episodes_at.items():
        if not all(np.array_equal(a["state"], b["state"]) for a, b in zip(first, other)):
            raise RuntimeError(f"the episodes rendered at {size} × {size} took other physics states")
    return episodes_at, env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoints", type=Path, nargs="+")
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0, 0.3])
    parser.add_argument("--horizons", type=int, nargs="+", default=[0, 1, 3, 7, 15])
    parser.add_argument("--context", type=int, default=5, help="filtered frames before the first probed one")
    parser.add_argument("--readout", choices=("mlp", "ridge"), default="ridge")
    parser.add_argument("--pixels", action="store_true", help="also the control: a CNN on the frames themselves")
    parser.add_argument("--where", default=None, help="only frames whose state passes, e.g. 'position[1]>0.8'")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.episodes < 2 * len(args.scales) or 0 not in args.horizons:
        parser.error("needs ≥ 2 episodes per scale and horizon 0 (the readout is fitted there)")
    gl.select_gl_backend()
    torch.set_num_threads(1)
    try:
        restored = [restore_agent(path, device=torch.device("cpu")) for path in args.checkpoints]
    except UserError as exc:
        parser.error(str(exc))
    cfg = restored[0].cfg
    for r in restored[1:]:
        if (r.cfg.task, r.cfg.env) != (cfg.task, cfg.env):
            parser.error(f"{r.path} is not of {cfg.task} with the same env settings as {restored[0].path}")
    if args.context < 1:
        parser.error("--context must be ≥ 1")
    episodes_at, env = episodes_per_render_size([r.cfg for r in restored], args.episodes, args.scales, args.seed)
    first = next(iter(episodes_at.values()))
    names = component_names(env)
    try:
        where = parse_where(args.where, names) if args.where else None
    except ValueError as exc:
        parser.error(str(exc))
    print(f"{cfg.task}: {len(first)} random-action episodes (scales {args.scales}), "
          f"{len(first[0]['image']) - 1} agent steps each; R² of a {args.readout} readout on held-out episodes"
          + (f", frames with {args.where} only" if where else ""))
    if args.pixels:
        size = min(episodes_at)
        scores = probe(pixel_pairs(episodes_at[size], args.context), len(args.scales), "cnn", where)
        print(f"\nthe frames themselves ({size} × {size}, t − 1 and t), a CNN readout, k = 0")
        for c, name in enumerate(names):
            print(f"{name:>12}  {scores[0][c]:5.2f}")
    for r in restored:
        torch.manual_seed(args.seed)  # the posterior and prior samples
        episodes = episodes_at[r.cfg.render_size]
        per_horizon = features(r.agent, episodes, sorted(set(args.horizons)), args.context)
        scores = probe(per_horizon, len(args.scales), args.readout, where)
        step = int(r.checkpoint["counters"]["step"])
        print(f"\n{r.path} ({r.cfg.objective.method}, step {step}, frames {r.cfg.render_size} × {r.cfg.render_size})")
        print(f"{'component':>12}  " + "  ".join(f"k={k:<3d}" for k in scores))
        for c, name in enumerate(names):
            print(f"{name:>12}  " + "  ".join(f"{scores[k][c]:5.2f}" for k in scores))


if __name__ == "__main__":
    main()
