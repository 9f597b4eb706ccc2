"""The objective registry: every representation objective under its `--method` name, with all
that the rest of the code asks about it (the CLI's choices, the config's default and render
size, the agent's builder and probe decoder, the video's decoder, the table's labels and which
config keys set a run apart, the benchmarks).

This module imports nothing heavy: the CLI, the config and the run analysis ask for names,
labels and config keys without importing torch (seconds on a small machine); an objective's
class is imported when it is first built. A new objective is one module: its `Objective`
subclass and a `register(Method(...))` that names it (tests/toy_objective.py is one).
"""
from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from typing import TYPE_CHECKING

from dreaming_cli.errors import ConfigError

if TYPE_CHECKING:
    from dreaming_cli.agent.objectives.base import Objective
    from dreaming_cli.agent.world_model import WorldModel
    from dreaming_cli.config import Config, ObjectiveConfig


def never(objective: ObjectiveConfig) -> bool:
    return False


@dataclasses.dataclass(frozen=True)
class Method:
    """One representation objective and what it means to the rest of the code."""

    name: str
    """The `--method` value, and METHOD of the default run directory runs/TASK/METHOD/seedS."""
    label: str
    """Its column of the results table (the paper's Table I name)."""
    latex_label: str
    """The same label in LaTeX."""
    objective: str | type
    """Its `Objective` subclass, or "module:Class" to import when it is first built."""
    config_keys: tuple[str, ...] = ()
    """Config keys that only the methods naming them read (the others ignore their values, so
    the results table labels no column by them); a key no method names is every method's."""
    crops: Callable[[ObjectiveConfig], bool] = never
    """Whether it trains on random crops, so that the env renders images `objective.crop_pad`
    larger than the network input."""

    @property
    def objective_class(self) -> type[Objective]:
        if not isinstance(self.objective, str):
            return self.objective
        module, _, name = self.objective.partition(":")
        return getattr(importlib.import_module(module), name)

    @property
    def needs_probe(self) -> bool:
        """It has no image decoder of its own, so videos decode with the probe decoder
        (docs/method.md §6)."""
        return not self.objective_class.has_decoder

    def build(self, cfg: Config, *, world_model: WorldModel, action_dim: int) -> Objective:
        return self.objective_class.from_config(cfg, world_model=world_model, action_dim=action_dim)


_METHODS: dict[str, Method] = {}


def register(method: Method) -> Method:
    """Add `method` under its name; a name is registered once."""
    if method.name in _METHODS:
        raise ValueError(f"an objective named {method.name!r} is registered already")
    _METHODS[method.name] = method
    return method


def names() -> tuple[str, ...]:
    """Every registered method, in registration order (the paper's column order first)."""
    return tuple(_METHODS)


def get(name: str) -> Method:
    try:
        return _METHODS[name]
    except KeyError:
        raise ConfigError(f"Unknown method '{name}'. Methods: {', '.join(_METHODS)}") from None


def methods() -> tuple[Method, ...]:
    return tuple(_METHODS.values())


def relevant_to(key: str) -> tuple[str, ...]:
    """The methods that read config key `key` (see `Method.config_keys`)."""
    readers = tuple(m.name for m in _METHODS.values() if key in m.config_keys)
    return readers or names()


# The paper's three columns (docs/method.md §1), in its order.
register(Method(
    name="dreaming", label="Dreaming", latex_label="Dreaming",
    objective="dreaming_cli.agent.objectives.dreaming:DreamingObjective",
    config_keys=("objective.overshoot", "objective.kl_shift", "objective.contrast_dynamics",
                 "objective.augment", "objective.crop_pad", "objective.per_frame_crop",
                 "objective.jitter_strength", "objective.nce_scale"),
    crops=lambda objective: "crop" in objective.augment,
))
register(Method(
    name="dreamer", label="Dreamer w/ J_likelihood",
    latex_label=r"Dreamer w/ $\mathcal{J}^{\mathrm{likelihood}}$",
    objective="dreaming_cli.agent.objectives.dreamer:ReconstructionObjective",
    config_keys=("objective.image_scale",),
))
register(Method(
    name="dreamer-nce", label="Dreamer w/ J_NCE", latex_label=r"Dreamer w/ $\mathcal{J}^{\mathrm{NCE}}$",
    objective="dreaming_cli.agent.objectives.dreamer_nce:StateNCEObjective",
    config_keys=("objective.nce_scale",),
))
DEFAULT = names()[0]
"""The method a run uses unless told otherwise: Dreaming."""
PAPER_METHODS = names()[:3]
"""The paper's three columns of Table I, in its order (registered first, above)."""
