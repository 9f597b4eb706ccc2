"""The paper's published scores (Tables I–IV), to print beside a run table (`report --paper`).

Transcribed from the paper: mean ± std over its seeds × 10 evaluation episodes, at about 500K env
steps (cup-catch 100K), action repeat 2 and the paper's model sizes. Table I has the three
methods on 15 tasks; Tables II–IV have Dreaming's ablations on cup-catch, reacher-hard and
finger-turn-hard. A run table's column gets the paper's score of its method and ablation
(`ABLATION_KEYS`); what else differs from the paper (a preset's budget and sizes) is the table's
to say.
"""
from __future__ import annotations

import dataclasses
from typing import Any

from dreaming_cli import methods as registry
from dreaming_cli.analysis.runs import ABLATION_KEYS, Column


@dataclasses.dataclass(frozen=True)
class PaperScore:
    mean: float
    std: float
    steps: int
    table: str
    """Where it is printed: "I", "II", "III" or "IV"."""


Variant = tuple[tuple[str, Any], ...]

_STEPS = {"cup-catch": 100_000}
_DEFAULT_STEPS = 500_000

# Table I: task -> (Dreaming, Dreamer w/ J_likelihood, Dreamer w/ J_NCE), each (mean, std).
_TABLE_I: dict[str, tuple[tuple[int, int], tuple[int, int], tuple[int, int]]] = {
    "cup-catch": ((925, 48), (698, 350), (609, 404)),
    "reacher-hard": ((868, 272), (8, 33), (115, 298)),
    "finger-turn-hard": ((752, 325), (264, 368), (222, 379)),
    "ur5-reach": ((845, 147), (652, 230), (592, 271)),
    "connector-insert": ((629, 391), (169, 348), (304, 399)),
    "reacher-easy": ((905, 210), (947, 145), (183, 325)),
    "finger-turn-easy": ((661, 394), (689, 394), (232, 398)),
    "finger-spin": ((762, 113), (763, 188), (886, 169)),
    "pendulum-swingup": ((811, 98), (432, 408), (825, 106)),
    "acrobot-swingup": ((267, 177), (98, 119), (48, 54)),
    "cartpole-swingup-sparse": ((465, 328), (317, 345), (197, 79)),
    "quadruped-walk": ((719, 193), (441, 219), (201, 272)),
    "walker-walk": ((469, 123), (955, 19), (483, 111)),
    "cheetah-run": ((566, 118), (781, 132), (303, 174)),
    "hopper-hop": ((78, 55), (172, 114), (25, 29)),
}

# Tables II–IV: Dreaming's (registry.DEFAULT's) variants -> {task: (mean, std)} on the three ablation tasks.
_ABLATIONS: dict[tuple[str, Variant], dict[str, tuple[int, int]]] = {
    ("II", (("objective.contrast_dynamics", "shared"),)): {
        "cup-catch": (575, 449), "reacher-hard": (232, 370), "finger-turn-hard": (263, 369)},
    ("III", (("objective.augment", "none"),)): {
        "cup-catch": (866, 133), "reacher-hard": (11, 32), "finger-turn-hard": (114, 283)},
    ("III", (("objective.augment", "jitter"),)): {
        "cup-catch": (846, 192), "reacher-hard": (121, 292), "finger-turn-hard": (191, 357)},
    ("III", (("objective.augment", "crop+jitter"),)): {
        "cup-catch": (866, 121), "reacher-hard": (733, 388), "finger-turn-hard": (399, 440)},
    ("IV", (("objective.overshoot", 1),)): {
        "cup-catch": (280, 437), "reacher-hard": (234, 364), "finger-turn-hard": (354, 438)},
    ("IV", (("objective.overshoot", 5),)): {
        "cup-catch": (734, 378), "reacher-hard": (561, 447), "finger-turn-hard": (468, 432)},
    ("IV", (("objective.overshoot", 7),)): {
        "cup-catch": (736, 378), "reacher-hard": (471, 433), "finger-turn-hard": (715, 375)},
}


def _steps(task: str) -> int:
    return _STEPS.get(task, _DEFAULT_STEPS)


def _scores() -> dict[tuple[str, str, Variant], PaperScore]:
    scores: dict[tuple[str, str, Variant], PaperScore] = {}
    for task, row in _TABLE_I.items():
        for method, (mean, std) in zip(registry.PAPER_METHODS, row, strict=True):
            scores[(task, method, ())] = PaperScore(mean, std, _steps(task), "I")
    for (table, variant), rows in _ABLATIONS.items():
        for task, (mean, std) in rows.items():
            scores[(task, registry.DEFAULT, variant)] = PaperScore(mean, std, _steps(task), table)
    return scores


SCORES = _scores()


def lookup(task: str, column: Column) -> PaperScore | None:
    """The paper's score for this task and column's method and ablation values, if it has one."""
    ablation = tuple((k, v) for k, v in column.variant if k in ABLATION_KEYS)
    return SCORES.get((task, column.method, ablation))


def tasks() -> tuple[str, ...]:
    return tuple(_TABLE_I)
