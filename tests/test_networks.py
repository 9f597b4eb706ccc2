"""The networks' fast paths compute exactly what the plain layers they replace compute."""
import torch

from dreaming_cli.agent.networks import Decoder, Encoder, output_transposed_conv


def reference_decoder(decoder: Decoder, feat: torch.Tensor) -> torch.Tensor:
    """The Dreamer v1 decoder written plainly: Dense, reshape to 1x1, four NCHW transposed convs."""
    x = decoder.fc(feat)[:, :, None, None]
    for layer in decoder.net:
        x = layer(x.contiguous()) if isinstance(layer, torch.nn.ConvTranspose2d) else layer(x)
    return x.contiguous()


def test_decoder_matches_the_plain_transposed_convolutions_in_value_and_gradient():
    torch.manual_seed(0)
    decoder = Decoder(feat_dim=12, depth=4)
    feat = torch.randn(6, 12, requires_grad=True)
    ours = decoder(feat)
    ours.square().sum().backward()
    ours_grads = [p.grad.clone() for p in decoder.parameters()] + [feat.grad.clone()]
    decoder.zero_grad()
    feat.grad = None
    ref = reference_decoder(decoder, feat)
    ref.square().sum().backward()
    ref_grads = [p.grad for p in decoder.parameters()] + [feat.grad]
    assert ours.shape == (6, 3, 64, 64)
    torch.testing.assert_close(ours, ref, rtol=1e-5, atol=1e-5)
    for a, b in zip(ours_grads, ref_grads):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_decoder_keeps_leading_dimensions():
    decoder = Decoder(feat_dim=5, depth=2)
    out = decoder(torch.randn(2, 3, 5))
    assert out.shape == (2, 3, 3, 64, 64)
    flat = decoder(torch.randn(2, 3, 5).reshape(6, 5))
    assert flat.shape == (6, 3, 64, 64)


def test_encoder_output_size_matches_out_dim():
    encoder = Encoder(depth=4)
    out = encoder(torch.rand(2, 3, 3, 64, 64) - 0.5)
    assert out.shape == (2, 3, encoder.out_dim) == (2, 3, 4 * 8 * 2 * 2)


def test_subpixel_output_layer_matches_the_transposed_convolution_under_bf16_autocast():
    """Under bf16 autocast ours is as close to the float32 truth as torch's own transposed
    convolution. Compared with each other elementwise they differ by bf16 rounding, which on a
    CPU without native bf16 (AVX2 only) reaches 0.4 relative on gradient entries near zero: so
    each is scored against float32, in relative norm."""
    torch.manual_seed(0)
    conv = torch.nn.ConvTranspose2d(8, 3, 6, stride=2)
    x = torch.randn(4, 8, 30, 30).contiguous(memory_format=torch.channels_last)
    results = []
    for fn, amp in ((output_transposed_conv, True), (lambda c, v: c(v), True), (lambda c, v: c(v), False)):
        conv.zero_grad()
        xi = x.clone().requires_grad_()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            out = fn(conv, xi)
        out.float().square().sum().backward()
        results.append((out.float(), xi.grad, conv.weight.grad.clone(), conv.bias.grad.clone()))
    ours, torchs, truth = results
    assert ours[0].shape == (4, 3, 64, 64)
    assert ours[1].dtype == x.dtype and ours[2].dtype == torch.float32
    for a, b, t in zip(ours, torchs, truth):
        error, reference = ((a - t).norm() / t.norm()).item(), ((b - t).norm() / t.norm()).item()
        assert error < 1e-2 and error <= 1.5 * reference + 1e-3, (error, reference)
