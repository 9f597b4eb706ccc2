"""Composing video frames from uint8 (H, W, 3) panels: upscaling, borders, labels, text bars, grids.

Every function returns a new array and leaves its inputs untouched.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from dreaming_cli.video import font

BACKGROUND = (24, 24, 24)
TEXT = (235, 235, 235)
CONTEXT = (60, 200, 90)
"""Marks frames the model saw (posterior, filtered with the image)."""
PREDICTED = (240, 120, 40)
"""Marks frames the model predicted open loop (prior, no image)."""
GAP = 6
PAD = 4


def to_uint8(images: torch.Tensor) -> np.ndarray:
    """Preprocessed float (..., 3, H, W) in [-0.5, 0.5] -> uint8 (..., H, W, 3), clipped."""
    x = ((images.detach().float().cpu() + 0.5) * 255.0).round().clamp(0, 255).to(torch.uint8)
    return x.permute(*range(x.dim() - 3), -2, -1, -3).numpy()


def abs_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-pixel absolute difference of two uint8 images, as uint8."""
    return np.abs(a.astype(np.int16) - b.astype(np.int16)).astype(np.uint8)


def upscale(image: np.ndarray, height: int, width: int | None = None) -> np.ndarray:
    """Nearest-neighbour resize of (H, W, 3) to (height, width) (square when width is None)."""
    width = height if width is None else width
    rows = np.arange(height) * image.shape[0] // height
    cols = np.arange(width) * image.shape[1] // width
    return image[rows][:, cols]


def canvas(height: int, width: int, color=BACKGROUND) -> np.ndarray:
    out = np.empty((height, width, 3), np.uint8)
    out[:] = color
    return out


def with_border(image: np.ndarray, color, width: int) -> np.ndarray:
    """`image` framed by a `width`-pixel border of `color` (the result is larger)."""
    out = canvas(image.shape[0] + 2 * width, image.shape[1] + 2 * width, color)
    out[width : width + image.shape[0], width : width + image.shape[1]] = image
    return out


def text_bar(width: int, lines: Sequence[str], *, scale: int | None = None, largest: int = 3,
             align: str = "left", color=TEXT, background=BACKGROUND) -> np.ndarray:
    """A bar `width` wide holding `lines` of text, one under the other.

    Without `scale`, the largest scale (up to `largest`) at which the longest line fits is used.
    """
    if scale is None:
        scale = min(font.fit_scale(line, width - 2 * PAD, largest=largest) for line in lines)
    line_h = (font.CELL_H + 2) * scale
    out = canvas(len(lines) * line_h + 2 * PAD, width, background)
    for i, line in enumerate(lines):
        text_w = font.text_size(line, scale)[1]
        left = PAD if align == "left" else max((width - text_w) // 2, PAD)
        font.draw_text(out, line, PAD + i * line_h, left, color=color, scale=scale)
    return out


def labelled(image: np.ndarray, label: str, *, scale: int | None = None) -> np.ndarray:
    """`image` with `label` centred in a bar above it."""
    return vstack([text_bar(image.shape[1], [label], scale=scale, align="center"), image], gap=0)


def hstack(panels: Sequence[np.ndarray], *, gap: int = GAP, color=BACKGROUND) -> np.ndarray:
    """Panels left to right, top-aligned, `gap` pixels apart; shorter ones padded below."""
    height = max(p.shape[0] for p in panels)
    width = sum(p.shape[1] for p in panels) + gap * (len(panels) - 1)
    out, left = canvas(height, width, color), 0
    for panel in panels:
        out[: panel.shape[0], left : left + panel.shape[1]] = panel
        left += panel.shape[1] + gap
    return out


def vstack(panels: Sequence[np.ndarray], *, gap: int = GAP, color=BACKGROUND) -> np.ndarray:
    """Panels top to bottom, left-aligned, `gap` pixels apart; narrower ones padded right."""
    width = max(p.shape[1] for p in panels)
    height = sum(p.shape[0] for p in panels) + gap * (len(panels) - 1)
    out, top = canvas(height, width, color), 0
    for panel in panels:
        out[top : top + panel.shape[0], : panel.shape[1]] = panel
        top += panel.shape[0] + gap
    return out


def pad(image: np.ndarray, width: int, color=BACKGROUND) -> np.ndarray:
    """`image` with a margin of `width` pixels on every side."""
    return with_border(image, color, width)


def pad_to_multiple(image: np.ndarray, multiple: int, color=BACKGROUND) -> np.ndarray:
    """Pad right and bottom so both sides are multiples of `multiple` (video codecs want 16)."""
    height = -(-image.shape[0] // multiple) * multiple
    width = -(-image.shape[1] // multiple) * multiple
    if (height, width) == image.shape[:2]:
        return image
    out = canvas(height, width, color)
    out[: image.shape[0], : image.shape[1]] = image
    return out
