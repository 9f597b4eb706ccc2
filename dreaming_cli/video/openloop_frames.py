"""Pictures of a `Prediction`: one video frame per time step, and the paper's Fig. 4 strip.

Both show three rows, TRUTH / MODEL / ERROR. Frames the model filtered (the context) are marked
green, frames it predicted open loop orange: a border around every panel in the video, a bar
under every column header in the strip, where a wider gap also separates the two.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dreaming_cli.video import font, frames
from dreaming_cli.video.openloop import Prediction

ROWS = ("TRUTH", "MODEL", "ERROR")
STRIP_SCALE = 2
"""Strip cells are the 64×64 images drawn at this integer scale."""


def phase_color(prediction: Prediction, t: int):
    return frames.CONTEXT if t < prediction.context else frames.PREDICTED


def row_label(text: str, height: int, width: int, scale: int) -> np.ndarray:
    """`text` centred vertically in a (height, width) panel, right-aligned."""
    out = frames.canvas(height, width)
    text_h, text_w = font.text_size(text, scale)
    font.draw_text(out, text, (height - text_h) // 2, width - text_w - frames.PAD, scale=scale)
    return out


def _label_column(cell: int, top: Sequence[int], scale: int) -> np.ndarray:
    """The row names beside a column whose cells are `cell` high, under blocks `top` high."""
    width = font.text_size("TRUTH", scale)[1] + 2 * frames.PAD
    blocks = [frames.canvas(h, width) for h in top]
    blocks += [row_label(name, cell, width, scale) for name in ROWS]
    return frames.vstack(blocks)


def video_text_scale(size: int) -> int:
    """Text scale of the video frames: fixed by the panel size, so every frame has one shape."""
    return max(1, min(3, size // 96))


def video_frame(prediction: Prediction, t: int, *, size: int, header: str,
                title: Sequence[str] = ()) -> np.ndarray:
    """The TRUTH / MODEL / ERROR stack of step t at `size`², bordered in its phase's colour.

    `header` (e.g. the episode) and `title` lines should fit in about 28 characters.
    """
    border = max(2, size // 40)
    color = phase_color(prediction, t)
    cells = [frames.with_border(frames.upscale(images[t], size), color, border)
             for images in (prediction.truth, prediction.model, prediction.error)]
    scale = video_text_scale(size)
    labels = _label_column(cells[0].shape[0], [], scale)
    body = frames.hstack([labels, frames.vstack(cells)], gap=0)
    if t < prediction.context:
        phase = f"CONTEXT {t + 1}/{prediction.context} (FILTERED)"
    else:
        phase = f"OPEN LOOP +{t - prediction.context + 1} (PREDICTED)"
    parts = [frames.text_bar(body.shape[1], [f"{header}  T={t}"], scale=scale),
             frames.text_bar(body.shape[1], [phase], scale=scale, color=color), body]
    if title:
        parts.append(frames.text_bar(body.shape[1], list(title), scale=scale))
    return frames.pad(frames.vstack(parts, gap=0), frames.PAD)


def strip_columns(prediction: Prediction, every: int) -> list[int]:
    """Every `every`-th step from 0, plus the last context step (where prediction starts)."""
    return [t for t in range(prediction.steps) if t % every == 0 or t == prediction.context - 1]


def strip(prediction: Prediction, *, every: int = 5, label: str = "") -> np.ndarray:
    """Fig. 4 for one episode: columns = steps (subsampled), rows = TRUTH / MODEL / ERROR."""
    cell, scale, bar_h = 64 * STRIP_SCALE, STRIP_SCALE, 3 * STRIP_SCALE
    steps = strip_columns(prediction, every)
    columns, header = [], None
    for t in steps:
        header = frames.text_bar(cell, [f"T={t}"], scale=scale, align="center")
        bar = frames.canvas(bar_h, cell, phase_color(prediction, t))
        images = [frames.upscale(rows[t], cell) for rows in (prediction.truth, prediction.model, prediction.error)]
        columns.append(frames.vstack([header, bar, *images]))
    names = _label_column(cell, [header.shape[0], bar_h], scale)
    split = sum(1 for t in steps if t < prediction.context)
    groups = [frames.hstack(group) for group in (columns[:split], columns[split:]) if group]
    body = frames.hstack([names, *groups], gap=4 * frames.GAP)
    if label:
        body = frames.vstack([frames.text_bar(body.shape[1], [label], largest=scale), body], gap=0)
    return body


def figure(predictions: Sequence[Prediction], *, every: int = 5, title: str = "") -> np.ndarray:
    """The strips of several episodes one under the other, under a title and a legend."""
    many = len(predictions) > 1
    blocks = [strip(p, every=every, label=f"EPISODE {i + 1}" if many else "")
              for i, p in enumerate(predictions)]
    width = max(b.shape[1] for b in blocks)
    context = predictions[0].context
    lines = [(f"GREEN: {context} CONTEXT FRAMES, FILTERED (POSTERIOR)", frames.CONTEXT),
             ("ORANGE: PREDICTED OPEN LOOP FROM THE RECORDED ACTIONS (PRIOR)", frames.PREDICTED)]
    if title:
        lines.insert(0, (title, frames.TEXT))
    scale = min(font.fit_scale(text, width - 2 * frames.PAD, largest=STRIP_SCALE) for text, _ in lines)
    head = [frames.text_bar(width, [text], scale=scale, color=color) for text, color in lines]
    return frames.pad(frames.vstack([*head, *blocks], gap=0), 2 * frames.PAD)
