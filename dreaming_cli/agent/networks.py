"""Encoder, decoder, MLP heads and the actor's distribution (Dreamer v1 architectures, docs/method.md §2)."""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F
from torch.distributions import Independent, Normal, TanhTransform, TransformedDistribution


def init_like_keras(module: nn.Module) -> None:
    """Glorot-uniform weights and zero biases for every Linear and (transposed) conv layer.

    The paper modified the official TensorFlow Dreamer, whose Keras layers start this way;
    PyTorch's default init leaves the conv features ~4× smaller, which stalls J_NCE at log N
    for thousands of updates (docs/method.md §8.7).
    """
    for m in module.modules():
        if isinstance(m, (nn.Linear, nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


def preprocess(images: torch.Tensor) -> torch.Tensor:
    """uint8 (..., H, W, 3) -> float (..., 3, H, W) in [-0.5, 0.5]."""
    return images.permute(*range(images.dim() - 3), -1, -3, -2).float() / 255.0 - 0.5


class Encoder(nn.Module):
    """Four 4×4 stride-2 convolutions, depth·(1, 2, 4, 8), ReLU; 64×64 -> 8·depth·2·2 features."""

    def __init__(self, *, depth: int = 32, channels: int = 3):
        super().__init__()
        layers, in_ch = [], channels
        for mult in (1, 2, 4, 8):
            layers += [nn.Conv2d(in_ch, depth * mult, 4, stride=2), nn.ReLU()]
            in_ch = depth * mult
        self.net = nn.Sequential(*layers)
        self.out_dim = depth * 8 * 2 * 2
        init_like_keras(self)
        # NHWC (channels-last) convolutions: faster forward and backward in oneDNN's CPU kernels
        # (docs/performance.md), and the tensor-core layout on CUDA.
        self.net.to(memory_format=torch.channels_last)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images: float (..., 3, 64, 64) -> (..., out_dim)."""
        batch = images.shape[:-3]
        x = images.reshape(-1, *images.shape[-3:]).contiguous(memory_format=torch.channels_last)
        return self.net(x).reshape(*batch, -1)


class Decoder(nn.Module):
    """Transposed convolutions with kernels 5, 5, 6, 6 from a 32·depth vector to a 64×64 image mean."""

    def __init__(self, *, feat_dim: int, depth: int = 32, channels: int = 3):
        super().__init__()
        self.fc = nn.Linear(feat_dim, 32 * depth)
        self.net = nn.Sequential(
            nn.ConvTranspose2d(32 * depth, 4 * depth, 5, stride=2), nn.ReLU(),
            nn.ConvTranspose2d(4 * depth, 2 * depth, 5, stride=2), nn.ReLU(),
            nn.ConvTranspose2d(2 * depth, depth, 6, stride=2), nn.ReLU(),
            nn.ConvTranspose2d(depth, channels, 6, stride=2),
        )
        init_like_keras(self)
        # NHWC for the transposed convolutions on 5x5 and larger inputs (docs/performance.md).
        self.net[2:].to(memory_format=torch.channels_last)

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        """feat (..., feat_dim) -> image mean (..., 3, 64, 64) in preprocessed units."""
        batch = feat.shape[:-1]
        x = self.fc(feat.reshape(-1, feat.shape[-1]))
        x = self.net[1](first_transposed_conv(self.net[0], x))
        x = self.net[2:-1](x.contiguous(memory_format=torch.channels_last))
        x = output_transposed_conv(self.net[-1], x)
        return x.reshape(*batch, *x.shape[1:])


def first_transposed_conv(conv: nn.ConvTranspose2d, x: torch.Tensor) -> torch.Tensor:
    """`conv` applied to x viewed as (N, C, 1, 1), computed as the one matmul it is.

    On a 1×1 input a transposed convolution writes weight[c_in] · x[c_in] onto a k×k patch:
    x @ weight.reshape(C_in, C_out·k·k), far faster than oneDNN's transposed-conv kernel
    (docs/performance.md).
    """
    c_in, c_out, kh, kw = conv.weight.shape
    out = x @ conv.weight.reshape(c_in, c_out * kh * kw)
    return out.reshape(-1, c_out, kh, kw) + conv.bias[:, None, None]


def output_transposed_conv(conv: nn.ConvTranspose2d, x: torch.Tensor) -> torch.Tensor:
    """The decoder's 3-channel output layer, its forward pass computed as a sub-pixel convolution.

    oneDNN's transposed convolution is slow with 3 output channels, and the same layer as below
    is not (docs/performance.md); its backward pass is fast, so only the forward is rewritten.
    Measured on the CPU only, so CUDA keeps the plain layer.
    """
    if x.device.type != "cpu" or conv.stride != (2, 2) or conv.kernel_size[0] % 2:
        return conv(x)
    return _SubPixelTransposedConv.apply(x, conv.weight, conv.bias)


def subpixel_weight(weight: torch.Tensor) -> torch.Tensor:
    """(C_in, C_out, 2m, 2m) weight of a stride-2 transposed conv -> (4·C_out, C_in, m, m).

    Output pixel (2p + a, 2q + b) only sees kernel taps (a + 2i, b + 2j), so each of the four
    phases (a, b) is an ordinary m×m convolution with the flipped taps; output channel
    4·c + 2a + b is phase (a, b) of channel c, the order `pixel_shuffle` expects.
    """
    c_in, c_out, k, _ = weight.shape
    m = k // 2
    taps = weight.reshape(c_in, c_out, m, 2, m, 2).flip(2, 4)  # (ci, co, i, a, j, b)
    return taps.permute(1, 3, 5, 0, 2, 4).reshape(4 * c_out, c_in, m, m)


class _SubPixelTransposedConv(torch.autograd.Function):
    """Stride-2 transposed conv: sub-pixel forward, the transposed conv's own backward."""

    @staticmethod
    def forward(ctx, x, weight, bias):  # type: ignore[override]
        m = weight.shape[-1] // 2
        phases = F.conv2d(x, subpixel_weight(weight), bias.repeat_interleave(4), padding=m - 1)
        ctx.save_for_backward(x, weight)
        ctx.bias_dtype = bias.dtype
        return F.pixel_shuffle(phases, 2).contiguous(memory_format=torch.channels_last)

    @staticmethod
    def backward(ctx, grad):  # type: ignore[override]
        x, weight = ctx.saved_tensors
        dtype = grad.dtype  # under autocast the saved inputs may be float32 while grad is bf16
        grad_x, grad_w, grad_b = torch.ops.aten.convolution_backward(
            grad.contiguous(memory_format=torch.channels_last), x.to(dtype), weight.to(dtype),
            [weight.shape[1]], [2, 2], [0, 0], [1, 1], True, [0, 0], 1,
            [ctx.needs_input_grad[0], ctx.needs_input_grad[1], ctx.needs_input_grad[2]],
        )
        return (
            None if grad_x is None else grad_x.to(x.dtype),
            None if grad_w is None else grad_w.to(weight.dtype),
            None if grad_b is None else grad_b.to(ctx.bias_dtype),
        )


def mlp(in_dim: int, out_dim: int, *, units: int, layers: int) -> nn.Sequential:
    mods: list[nn.Module] = []
    for _ in range(layers):
        mods += [nn.Linear(in_dim, units), nn.ELU()]
        in_dim = units
    mods.append(nn.Linear(in_dim, out_dim))
    net = nn.Sequential(*mods)
    init_like_keras(net)
    return net


class ScalarHead(nn.Module):
    """MLP whose output is the mean of a unit-variance Normal (reward and value heads).

    The output is float32 also under bf16 autocast (`train.amp`): rewards and values feed the
    λ-returns, whose discounts and sums bf16's 8-bit mantissa would round (docs/method.md §9)."""

    def __init__(self, in_dim: int, *, units: int, layers: int):
        super().__init__()
        self.net = mlp(in_dim, 1, units=units, layers=layers)

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        return self.net(feat).squeeze(-1).float()



def full_precision(device: torch.device) -> torch.autocast:
    """A block in which autocast (`train.amp`) is off: float32 stays float32."""
    return torch.autocast(device.type, enabled=False)


def unit_gaussian_nll(mean: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """−log Normal(target; mean, 1) elementwise, without its constant ½·log 2π."""
    return 0.5 * (target - mean) ** 2


class Actor(nn.Module):
    """tanh-Normal policy of Dreamer v1: mean scaled by tanh, softplus std offset to `init_std`."""

    def __init__(
        self, in_dim: int, action_dim: int, *, units: int, layers: int,
        init_std: float = 5.0, min_std: float = 1e-4, mean_scale: float = 5.0,
    ):
        super().__init__()
        self.net = mlp(in_dim, 2 * action_dim, units=units, layers=layers)
        self.raw_init_std = math.log(math.exp(init_std) - 1.0)
        self.min_std = min_std
        self.mean_scale = mean_scale

    def _params(self, feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The Normal's mean and std, float32 also under autocast (log-densities, entropy)."""
        mean, std = self.net(feat).float().chunk(2, dim=-1)
        mean = self.mean_scale * torch.tanh(mean / self.mean_scale)
        std = nn.functional.softplus(std + self.raw_init_std) + self.min_std
        return mean, std

    def forward(self, feat: torch.Tensor) -> TransformedDistribution:
        """Without torch.distributions' argument checks: each is a `.all()` the GPU waits on, two
        per call (15 calls an update in imagination, one per acted step), and the std is
        positive by construction; a NaN is caught where the losses are checked."""
        mean, std = self._params(feat)
        normal = Normal(mean, std, validate_args=False)
        squashed = TransformedDistribution(normal, TanhTransform(cache_size=1), validate_args=False)
        return Independent(squashed, 1, validate_args=False)

    def mode(self, feat: torch.Tensor) -> torch.Tensor:
        """The deterministic action used for evaluation: tanh of the Normal's mean."""
        return torch.tanh(self._params(feat)[0])

    def sample_mode(self, feat: torch.Tensor, samples: int = 100) -> torch.Tensor:
        """Dreamer v1's evaluation action (`SampleDist.mode`): of `samples` draws, the one the
        squashed density rates highest. Its tanh Jacobian favours draws near ±1, so while the
        std is large this is a saturated action, not tanh(mean) (docs/method.md §8.10)."""
        dist = self(feat)
        draws = dist.sample((samples,))
        best = dist.log_prob(draws).argmax(0)
        return draws.gather(0, best[None, ..., None].expand(1, *draws.shape[1:]))[0]
