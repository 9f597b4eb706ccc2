"""The image preprocessors of docs/method.md §3.1: random crops, centre crop, colour jitter."""
from __future__ import annotations

import pytest
import torch

from dreaming_cli.agent.augment import center_crop, color_jitter, random_crop


SIZE, PAD = 64, 8
FULL = SIZE + PAD


def coded_images(batch: int, length: int, full: int = FULL) -> torch.Tensor:
    """uint8 (B, L, H, W, 3) whose pixels encode (row, col) and (b, t): every window is unique."""
    rows = torch.arange(full)[:, None].expand(full, full)
    cols = torch.arange(full)[None, :].expand(full, full)
    img = torch.stack([rows, cols, torch.zeros_like(rows)], -1)  # H, W, 3
    out = img[None, None].repeat(batch, length, 1, 1, 1)
    out[..., 2] = (torch.arange(batch)[:, None] * length + torch.arange(length)[None]).reshape(
        batch, length, 1, 1)
    return out.to(torch.uint8)


def origins(crops: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Top/left of each (B, L) crop of `coded_images`: the code of its top-left pixel."""
    return crops[:, :, 0, 0, 0].long(), crops[:, :, 0, 0, 1].long()


def test_crop_is_an_exact_sub_window_inside_the_image():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    images = torch.randint(0, 256, (3, 4, FULL, FULL, 3), dtype=torch.uint8, generator=g)
    crops = random_crop(images, SIZE)
    assert crops.shape == (3, 4, SIZE, SIZE, 3) and crops.dtype == torch.uint8
    for b in range(3):
        for t in range(4):
            # find the origin by exhaustive comparison with the source
            matches = [(i, j) for i in range(PAD + 1) for j in range(PAD + 1)
                       if torch.equal(images[b, t, i:i + SIZE, j:j + SIZE], crops[b, t])]
            assert len(matches) == 1


@pytest.mark.parametrize("on_device", [False, True])
def test_one_origin_per_sequence_by_default(on_device):
    """Slices at origins drawn on the host, or (`on_device`, what `train.graph` draws) one gather
    at origins drawn on the images' device: the same windows either way."""
    torch.manual_seed(2)
    images = coded_images(5, 6)
    crops = random_crop(images, SIZE, on_device=on_device)
    top, left = origins(crops)
    assert torch.all((top >= 0) & (top <= PAD) & (left >= 0) & (left <= PAD))
    assert torch.all(top == top[:, :1]) and torch.all(left == left[:, :1])
    for b in range(5):
        for t in range(6):
            i, j = top[b, t].item(), left[b, t].item()
            assert torch.equal(crops[b, t], images[b, t, i:i + SIZE, j:j + SIZE])
            # the frame itself is kept (the channel-2 code is (b, t))
            assert torch.all(crops[b, t, ..., 2] == b * 6 + t)


def test_per_frame_origins_differ_within_a_sequence():
    torch.manual_seed(3)
    images = coded_images(4, 10)
    crops = random_crop(images, SIZE, per_frame=True)
    top, left = origins(crops)
    assert not (torch.all(top == top[:, :1]) and torch.all(left == left[:, :1]))
    for b in range(4):
        for t in range(10):
            i, j = top[b, t].item(), left[b, t].item()
            assert torch.equal(crops[b, t], images[b, t, i:i + SIZE, j:j + SIZE])


def test_two_calls_differ_and_sequences_get_their_own_origin():
    torch.manual_seed(4)
    images = coded_images(8, 2)
    a, b = random_crop(images, SIZE), random_crop(images, SIZE)
    assert not torch.equal(a, b)
    top, left = origins(a)
    assert len(set(zip(top[:, 0].tolist(), left[:, 0].tolist()))) > 1


def test_origins_cover_the_whole_range_uniformly():
    torch.manual_seed(5)
    images = coded_images(400, 1)
    top, left = origins(random_crop(images, SIZE))
    for o in (top, left):
        counts = torch.bincount(o.flatten(), minlength=PAD + 1)
        assert counts.numel() == PAD + 1  # never beyond PAD
        assert torch.all(counts > 0)  # 0 and PAD both reached
        assert counts.max() < 3 * counts.float().mean()


def test_crop_of_same_size_is_identity():
    images = coded_images(2, 3, full=SIZE)
    assert torch.equal(random_crop(images, SIZE), images)
    assert torch.equal(center_crop(images, SIZE), images)


def test_center_crop_picks_the_middle():
    images = coded_images(2, 3)
    crop = center_crop(images, SIZE)
    assert crop.shape == (2, 3, SIZE, SIZE, 3)
    assert crop[0, 0, 0, 0, 0].item() == PAD // 2 and crop[0, 0, 0, 0, 1].item() == PAD // 2
    assert torch.equal(crop, images[:, :, 4:68, 4:68])
    # any leading shape, e.g. a single (N, H, W, 3) acting batch
    assert torch.equal(center_crop(images[:, 0], SIZE), images[:, 0, 4:68, 4:68])
    # odd padding rounds down
    odd = coded_images(1, 1, full=SIZE + 3)
    assert center_crop(odd, SIZE)[0, 0, 0, 0, 0].item() == 1


def test_color_jitter_is_per_sequence_and_bounded():
    torch.manual_seed(6)
    x = torch.rand(3, 4, 3, 8, 8) - 0.5
    torch.testing.assert_close(color_jitter(x, 0.0), x)  # (x − μ)·1 + μ + 0, up to rounding
    y = color_jitter(x, 0.2)
    assert y.shape == x.shape and y.min() >= -0.5 and y.max() <= 0.5
    assert not torch.equal(x, y)
    # per sequence: an affine map (c·(x − μ) + μ + β) with the same (c, β) for every frame,
    # recovered exactly where no clamping happened
    torch.manual_seed(7)
    small = (torch.rand(2, 3, 3, 4, 4) - 0.5) * 0.2
    out = color_jitter(small, 0.2)
    mean = small.mean(dim=(-3, -2, -1), keepdim=True)
    centred = small - mean
    c = ((out - mean) * centred).sum(dim=(-3, -2, -1)) / centred.pow(2).sum(dim=(-3, -2, -1))
    assert torch.allclose(c, c[:, :1].expand_as(c), atol=1e-5)
    assert torch.all((c >= 0.8 - 1e-5) & (c <= 1.2 + 1e-5))
    assert not torch.allclose(c[0, 0], c[1, 0])
