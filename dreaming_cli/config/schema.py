"""The config's schema: the typed dataclasses with a doc line under each field (read by
`describe_fields` from this file's source), the choices they allow, the keys of old configs
(`ABSENT_MEANS`, `RETIRED`), and the plain conversions to and from dicts.

The defaults are the `paper` preset, docs/method.md's values.
"""
from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import sys
import typing
from dataclasses import dataclass, field
from typing import Any

from dreaming_cli import methods as objectives

ACTION_REPEAT = 2
"""Env steps per agent step, every task, DMC and custom (docs/method.md §5)."""
TIME_LIMIT = 1000
"""Env steps per episode (docs/method.md §5, §7)."""
IMAGE_SIZE = 64
"""Side of the agent's square image (docs/method.md §2); rendered at 72 where it random-crops."""
AUGMENTS = ("crop", "none", "jitter", "crop+jitter")
EVAL_ACTIONS = ("mean", "sample-mode")
UPDATE_ORDERS = ("joint", "sequential")
ABSENT_MEANS: dict[str, Any] = {"optim.update_order": "sequential", "train.phase_after_episode": False}
"""What a key reads as in a saved config written before the key existed, where that is not
today's default: the behaviour the run had then (a key missing from this dict reads as its
default, which for every other added key is the old behaviour)."""
RETIRED: dict[str, tuple[Any, str]] = {
    "train.random_until_actor": (
        False, "uniform random actions until the actor trained; off in every preset and committed "
               "run, it changed no result"),
}
"""Keys the code no longer has: the value that is today's behaviour, and what the key did. A saved
config holding one at that value loads (the key is dropped); at another value it is refused, since
this code cannot run what it asked for."""
CONTRAST_DYNAMICS = ("linear", "shared")
MAX_SEED = 2**31 - 1
MAX_ENVS = 256
"""`train.envs` above this is a typo: each env is a process."""


@dataclass
class EnvConfig:
    action_repeat: int = ACTION_REPEAT
    """Env steps per agent action; rewards are summed over the repeat."""
    time_limit: int = TIME_LIMIT
    """Episode length in env steps."""
    fast_render: bool = False
    """Render without shadows and reflections (faster, but changes what the agent sees)."""
    robot: str = "bundled"
    """UR5 model of the custom tasks: `bundled` (DH-parameter model) or `menagerie` (UR5e)."""


@dataclass
class ModelConfig:
    image_size: int = IMAGE_SIZE
    """Side of the square image the networks see (after cropping)."""
    cnn_depth: int = 32
    """Channel multiplier of the encoder and decoder (32·(1,2,4,8))."""
    deter: int = 200
    """Size of the RSSM's deterministic GRU state h."""
    stoch: int = 30
    """Size of the RSSM's stochastic diagonal-Gaussian state s."""
    hidden: int = 200
    """Hidden units of the RSSM's prior and posterior MLPs."""
    min_std: float = 0.1
    """Lower bound of the stochastic state's standard deviation."""
    reward_units: int = 400
    """Units per layer of the reward head."""
    reward_layers: int = 2
    """Layers of the reward head."""
    value_units: int = 400
    """Units per layer of the value head."""
    value_layers: int = 3
    """Layers of the value head."""
    actor_units: int = 400
    """Units per layer of the actor."""
    actor_layers: int = 4
    """Layers of the actor."""
    actor_init_std: float = 5.0
    """Initial standard deviation of the actor's tanh-Normal (through softplus)."""
    actor_min_std: float = 1e-4
    """Lower bound of the actor's standard deviation."""
    actor_mean_scale: float = 5.0
    """The actor's pre-tanh mean is mean_scale·tanh(x / mean_scale)."""


@dataclass
class ObjectiveConfig:
    method: str = objectives.DEFAULT
    """Representation objective: a name of the objective registry (`dreaming train --help`
    lists them)."""
    overshoot: int = 3
    """K: overshooting distance of J_NCE_k and J_KL_k (dreaming only)."""
    kl_shift: int = 0
    """J_KL_k compares q(s_{t+k+shift}) with a (k+shift)-step prediction, k = 1..K
    (docs/method.md §8.5). 0: KL_1 is then the one-step KL again, with the posterior
    stop-gradient; 1: the indexing of the paper's J_KL_k definition (eq. 3: k open-loop steps,
    then one more; distances 2..K+1)."""
    contrast_dynamics: str = "linear"
    """Dynamics inside J_NCE_k: `linear` (independent W_z, W_a) or `shared` (the RSSM's GRU prior)."""
    augment: str = "crop"
    """Image augmentation of the two preprocessors: crop | none | jitter | crop+jitter."""
    crop_pad: int = 8
    """Images are stored at image_size + crop_pad and randomly cropped to image_size."""
    per_frame_crop: bool = False
    """One crop origin per frame instead of one per sequence."""
    jitter_strength: float = 0.2
    """Brightness/contrast jitter amplitude for the `jitter` augmentations."""
    free_nats: float = 3.0
    """KL below this many nats is not penalised (per KL term)."""
    kl_scale: float = 1.0
    """Weight of every KL term."""
    kl_balance: float = 0.0
    """α of DreamerV2's KL balancing of the one-step KL: α·KL[sg(q) ‖ p] + (1−α)·KL[q ‖ sg(p)]
    (DreamerV2: 0.8), so the prior learns faster than the posterior is pulled to it. 0: off, the
    plain KL of Dreamer v1 and the paper (a deviation when on)."""
    nce_scale: float = 1.0
    """Weight of every contrastive term."""
    image_scale: float = 1.0
    """Weight of the image log-likelihood (dreamer)."""
    reward_scale: float = 1.0
    """Weight of the reward log-likelihood."""
    probe_decoder: bool = True
    """Train a decoder on detached features for open-loop videos (no gradient reaches the model)."""
    probe_every: int = 10
    """Train the probe decoder on every N-th update of the run only (docs/method.md §8.9): it
    serves videos, and training it on every update would nearly double Dreaming's update time
    (docs/performance.md)."""


@dataclass
class BehaviorConfig:
    horizon: int = 15
    """Imagination horizon H."""
    discount: float = 0.99
    """γ of the λ-return."""
    lambda_: float = 0.95
    """λ of the λ-return."""
    actor_entropy: float = 0.0
    """η of an entropy bonus on the actor's squashed action distribution (DreamerV2/V3; a
    deviation from Dreamer v1, which has none: 0). Keeps the tanh-Normal from saturating."""
    return_norm: bool = False
    """DreamerV3's return scaling: the actor maximises R / max(1, S), S an EMA of the returns'
    95th − 5th percentile (a deviation from Dreamer v1: off). Makes η task-independent."""
    return_norm_decay: float = 0.99
    """EMA decay of the return scale S."""


@dataclass
class OptimConfig:
    model_lr: float = 6e-4
    """Adam learning rate of the world model (encoder, RSSM, reward, decoder, critic W)."""
    actor_lr: float = 8e-5
    """Adam learning rate of the actor."""
    value_lr: float = 8e-5
    """Adam learning rate of the value head."""
    probe_lr: float = 6e-4
    """Adam learning rate of the probe decoder."""
    eps: float = 1e-4
    """Adam epsilon."""
    grad_clip: float = 100.0
    """Global gradient-norm clip per optimiser."""
    update_order: str = "joint"
    """When an update's optimisers step. `joint`, the official Dreamer v1 code's: the world
    model's, the actor's and the value's gradients are all computed first, then all three step,
    so imagination runs on the world model as it was before the update. `sequential`: the world
    model steps first and the actor imagines on the stepped model (every `cpu`-preset result in
    docs/results.md ran with it; the `cpu` preset keeps it)."""


@dataclass
class TrainConfig:
    steps: int = 500_000
    """Total env steps (action repeat included)."""
    prefill: int = 5000
    """Env steps of uniform random actions before training starts."""
    train_every: int = 1000
    """Env steps between training phases."""
    train_steps: int = 100
    """Gradient updates per training phase."""
    phase_after_episode: bool = True
    """A phase due at an episode's last step runs once that episode is in the replay, after its
    metrics row and any evaluation due there, as in Dreamer v1 (its updates come at the agent's
    next call, after the episode is saved). false: before it, so that every such phase lacks the
    newest episode and the first trains on all but one of the prefill's (the order every `cpu`
    preset result ran with; its preset keeps it). With `envs` > 1 phases always come after."""
    pretrain: int = 0
    """Updates of the first training phase, on the prefill data, in place of `train_steps`
    (the official Dreamer v1 code's `pretrain`: every part trains, the actor included; its
    100 equals train_steps at the paper config). 0: the first phase is like the others."""
    actor_warmup: int = 0
    """Updates at the start of a run that train the world model and the value but not the
    actor (a deviation from Dreamer v1, which has no such wait: 0); the actor then acts on a
    model that has learned something, not on its first guesses."""
    batch_size: int = 50
    """Sequences per batch (B)."""
    seq_len: int = 50
    """Steps per sequence (L)."""
    cover_edges: bool = False
    """Draw sequence starts so that an episode's first and last frames are in a batch as often as
    its middle ones (`Replay.sample`). Dreamer v1 draws starts uniformly over the valid ones
    (False), which puts frame 0 in 1/L as many sequences as a middle frame, so the states at the
    start of an episode, where cartpole-balance's pole is up, are rarely trained on or imagined
    from (docs/results.md). A deviation from Dreamer v1."""
    expl_noise: float = 0.3
    """Std of the additive Gaussian exploration noise on actions."""
    eval_every: int = 10_000
    """Env steps between evaluations (the actor's `eval_action`, no exploration noise)."""
    eval_episodes: int = 1
    """Episodes per periodic evaluation."""
    eval_action: str = "mean"
    """Action of evaluation (no noise): `mean`, tanh of the actor's mean; or `sample-mode`, Dreamer
    v1's official choice, the likeliest of 100 draws under the squashed density, which sits
    near ±1 while the actor's std is large. The two agree once the std is small."""
    final_eval_episodes: int = 10
    """Episodes of the evaluation after the last step (the paper's 10 consecutive episodes)."""
    checkpoint_every: int = 10_000
    """Env steps between checkpoints (one is also written at the end)."""
    keep_checkpoints: int = 3
    """Step checkpoints kept on disk besides latest.pt (0 keeps all)."""
    amp: bool = False
    """bf16 autocast for the update (CUDA, or CPUs with AMX or AVX512-BF16; far slower without)."""
    threads: int = 0
    """torch intra-op threads (0: torch's default)."""
    envs: int = 1
    """Envs stepped together, each in a worker process of its own (its own GL context and seed),
    the policy acting on all N observations at once (docs/method.md §5); 1: one env in the
    training process."""
    retain_freed_memory: bool = True
    """On the CPU (glibc): keep freed memory in the process instead of returning it to the
    kernel, so an update reuses its large buffers instead of page-faulting them in again: faster
    updates for a higher peak RSS (both measured in docs/performance.md)."""
    compile: bool = False
    """torch.compile the RSSM's prior and posterior steps, the sequential part of every update.
    On this project's 2-core CPU it was slower (docs/performance.md); meant for CUDA."""
    graph: bool = False
    """CUDA only: replay each update as one captured CUDA graph (forward, backward, clipping and
    Adam; `agent/graph.py`), one launch instead of ~8k operators (`benchmarks/dispatch_count.py`).
    The crops then draw their origins on the device. Off until a GPU measurement says otherwise;
    refused on the CPU, and with `train.compile`."""
    tf32: bool = True
    """On CUDA: float32 matmuls and convolutions on TF32 tensor cores (10-bit mantissa inputs,
    float32 accumulation; torch's `float32_matmul_precision` "high"). false: full float32
    ("highest", and cuDNN without TF32). No effect on the CPU."""


@dataclass
class Config:
    task: str = "cartpole-swingup"
    """Task name (see `dreaming tasks list`)."""
    seed: int = 0
    """Seed of the env, the networks and the replay sampling."""
    device: str = "auto"
    """cuda | cpu | auto (CUDA when present)."""
    env: EnvConfig = field(default_factory=EnvConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    @property
    def crops(self) -> bool:
        """The objective trains on random crops (its registry entry says when)."""
        return objectives.get(self.objective.method).crops(self.objective)

    @property
    def render_size(self) -> int:
        """Images are rendered and stored larger than the network input when the objective crops."""
        return self.model.image_size + (self.objective.crop_pad if self.crops else 0)


def _field_names(obj: Any) -> set[str]:
    return {f.name for f in dataclasses.fields(obj)}


def all_keys(obj: Any | None = None, prefix: str = "") -> list[str]:
    obj = Config() if obj is None else obj
    keys = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            keys += all_keys(value, f"{prefix}{f.name}.")
        else:
            keys.append(prefix + f.name)
    return keys


def to_dict(cfg: Config) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def flatten(data: typing.Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested config dict as {"section.key": value}, the spelling of `--set`."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, typing.Mapping):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


def describe_fields(cfg: Config | None = None) -> list[tuple[str, Any, str]]:
    """(key, value, doc) for every field of `cfg` (default: the defaults), keys spelled as
    `--set` takes them, docs read from the attribute docstrings in this file, one line each."""
    docs = _field_docs()
    rows = []

    def walk(obj: Any, prefix: str) -> None:
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                walk(value, f"{prefix}{f.name}.")
            else:
                rows.append((prefix + f.name, value, docs.get((type(obj).__name__, f.name), "")))

    walk(Config() if cfg is None else cfg, "")
    return rows


@functools.cache
def _field_docs() -> dict[tuple[str, str], str]:
    """(class name, field name) -> the string under the field, whitespace joined."""
    docs = {}
    for node in ast.parse(inspect.getsource(sys.modules[__name__])).body:
        if isinstance(node, ast.ClassDef):
            for a, b in zip(node.body, node.body[1:]):
                if (isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr)
                        and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)):
                    docs[(node.name, a.target.id)] = " ".join(b.value.value.split())
    return docs
