"""Image preprocessors of docs/method.md §3.1: random crop, centre crop, colour jitter.

Crops work on uint8 (B, L, H, W, C) batches with one gather, before the float conversion.
"""
from __future__ import annotations

import torch


def _gather_crop(images: torch.Tensor, top: torch.Tensor, left: torch.Tensor, size: int) -> torch.Tensor:
    """top/left: (B, L) crop origins -> (B, L, size, size, C)."""
    batch, length = images.shape[:2]
    offsets = torch.arange(size, device=images.device)
    rows = (top[..., None] + offsets)[:, :, :, None]  # B, L, size, 1
    cols = (left[..., None] + offsets)[:, :, None, :]  # B, L, 1, size
    b = torch.arange(batch, device=images.device)[:, None, None, None]
    t = torch.arange(length, device=images.device)[None, :, None, None]
    return images[b, t, rows, cols]


def random_crop(
    images: torch.Tensor, size: int, *, per_frame: bool = False, on_device: bool = False,
) -> torch.Tensor:
    """Random size×size crops, one origin per sequence (or per frame), uniform over the image
    (docs/method.md §8.1).

    The origins are drawn on the host, from torch's CPU generator, whatever the images' device:
    the slices below take them as Python ints, which on CUDA would otherwise wait for the device
    (the draws on the CPU are the ones a CPU run always made). `on_device`: drawn from the images'
    device's generator and cut with one gather instead, nothing on the host (a CUDA graph,
    `train.graph`, replays device draws afresh but would freeze host ones)."""
    batch, length, height, width = images.shape[:4]
    shape = (batch, length) if per_frame else (batch, 1)
    where = images.device if on_device else "cpu"
    top = torch.randint(0, height - size + 1, shape, device=where)
    left = torch.randint(0, width - size + 1, shape, device=where)
    if per_frame or on_device:
        device = images.device
        top, left = (x.expand(batch, length).to(device, non_blocking=True) for x in (top, left))
        return _gather_crop(images, top, left, size)
    # One window per sequence: B strided slices, much faster on the CPU than a (B·L·S·S)-element
    # gather (docs/performance.md).
    return torch.stack([
        images[b, :, y : y + size, x : x + size]
        for b, (y, x) in enumerate(zip(top[:, 0].tolist(), left[:, 0].tolist()))
    ])


def center_crop(images: torch.Tensor, size: int) -> torch.Tensor:
    """The crop used for acting and evaluation (docs/method.md §8.2). Any leading shape
    (..., H, W, C)."""
    top = (images.shape[-3] - size) // 2
    left = (images.shape[-2] - size) // 2
    return images[..., top : top + size, left : left + size, :]


def color_jitter(images: torch.Tensor, strength: float) -> torch.Tensor:
    """Per-sequence brightness and contrast jitter of preprocessed (B, L, C, H, W) float images."""
    shape = (images.shape[0], 1, 1, 1, 1)
    brightness = (torch.rand(shape, device=images.device) * 2 - 1) * strength
    contrast = 1 + (torch.rand(shape, device=images.device) * 2 - 1) * strength
    mean = images.mean(dim=(-3, -2, -1), keepdim=True)
    return ((images - mean) * contrast + mean + brightness).clamp(-0.5, 0.5)
