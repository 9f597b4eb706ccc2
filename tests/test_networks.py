"""The networks' fast paths compute exactly what the plain layers they replace compute."""
import torch

from dreaming_cli.agent.networks import Decoder, Encoder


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
