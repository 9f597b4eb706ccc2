"""Numbers of the representation objectives: InfoNCE of Dreaming (docs/method.md §3.5–3.6), its linear
dynamics (§3.4), the state-model NCE of `dreamer-nce` and the image likelihood of `dreamer`."""
from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import Normal

from dreaming_cli.agent.batch import Batch
from dreaming_cli.agent.objectives.dreamer import ReconstructionObjective
from dreaming_cli.agent.objectives.dreamer_nce import StateNCEObjective, gaussian_log_prob_matrix
from dreaming_cli.agent.objectives.dreaming import (
    DreamingObjective, LinearDynamics, contrastive_logits, nce_per_k, stack_anchors,
)
from dreaming_cli.agent.objectives.terms import image_nll
from dreaming_cli.agent.world_model import WorldModel


ACTION_DIM = 2


def tiny_world_model() -> WorldModel:
    return WorldModel(action_dim=ACTION_DIM, cnn_depth=2, stoch=3, deter=5, hidden=8,
                      min_std=0.1, reward_units=8, reward_layers=1)


def random_batch(batch: int, length: int, size: int, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        image=torch.randint(0, 256, (batch, length, size, size, 3), dtype=torch.uint8, generator=g),
        action=torch.rand(batch, length, ACTION_DIM, generator=g) * 2 - 1,
        reward=torch.randn(batch, length, generator=g),
    )


# ---- nce_per_k / contrastive_logits ----------------------------------------------------------

@pytest.mark.parametrize("batch,horizon,anchors", [(1, 0, 1), (2, 0, 3), (3, 2, 4), (4, 3, 5)])
def test_zero_critic_gives_log_n_for_every_k(batch, horizon, anchors):
    torch.manual_seed(0)
    n = batch * (horizon + 1)
    preds, targets = torch.randn(anchors, n, 6), torch.randn(anchors, n, 7)
    logits = contrastive_logits(preds, targets, torch.zeros(6, 7))
    assert torch.equal(logits, torch.zeros(anchors, n, n))
    ce = nce_per_k(logits, horizon)
    assert ce.shape == (horizon + 1,)
    torch.testing.assert_close(ce, torch.full((horizon + 1,), math.log(n)), rtol=0, atol=1e-6)


def test_contrastive_logits_are_bilinear_per_anchor():
    torch.manual_seed(1)
    preds, targets, critic = torch.randn(3, 4, 5), torch.randn(3, 4, 6), torch.randn(5, 6)
    logits = contrastive_logits(preds, targets, critic)
    for t in range(3):
        for i in range(4):
            for j in range(4):
                expected = preds[t, i] @ critic @ targets[t, j]
                torch.testing.assert_close(logits[t, i, j], expected, rtol=1e-5, atol=1e-5)


def test_perfect_critic_drives_nce_to_zero():
    n, horizon = 6, 2  # B = 2, K = 2
    e = torch.eye(n)[None]  # orthogonal targets
    logits = contrastive_logits(e.clone(), e, 50.0 * torch.eye(n))
    ce = nce_per_k(logits, horizon)
    # exact value: log(1 + (N-1)·e^-50) ≈ 5·e^-50
    assert torch.all(ce >= 0) and torch.all(ce < 1e-12)
    # a mismatched pairing (positives off the diagonal) is punished by ≈ 50 nats
    shuffled = contrastive_logits(e.roll(1, dims=1), e, 50.0 * torch.eye(n))
    torch.testing.assert_close(nce_per_k(shuffled, horizon), torch.full((3,), 50.0))


def test_hand_built_two_by_two_batch_of_two():
    """B = 2, K = 0, one anchor: CE_row = log(1 + exp(l_neg − l_pos))."""
    preds = torch.tensor([[[1.0, 0.0], [0.5, -1.0]]], dtype=torch.float64)  # z_0, z_1
    targets = torch.tensor([[[2.0, 1.0], [-1.0, 3.0]]], dtype=torch.float64)  # e_0, e_1
    critic = torch.tensor([[1.0, 0.5], [-0.5, 2.0]], dtype=torch.float64)
    # zᵀ W e written out: W e_0 = (2.5, 1.0), W e_1 = (0.5, 6.5)
    l00, l01 = 1.0 * 2.5 + 0.0 * 1.0, 1.0 * 0.5 + 0.0 * 6.5  # 2.5, 0.5
    l10, l11 = 0.5 * 2.5 - 1.0 * 1.0, 0.5 * 0.5 - 1.0 * 6.5  # 0.25, -6.25
    logits = contrastive_logits(preds, targets, critic)
    torch.testing.assert_close(
        logits, torch.tensor([[[l00, l01], [l10, l11]]], dtype=torch.float64))
    row0 = math.log1p(math.exp(l01 - l00))
    row1 = math.log1p(math.exp(l10 - l11))
    ce = nce_per_k(logits, horizon=0)
    torch.testing.assert_close(ce, torch.tensor([(row0 + row1) / 2], dtype=torch.float64))


def test_hand_built_two_by_two_one_sequence_two_steps():
    """B = 1, K = 1: row 0 is k = 0, row 1 is k = 1, each reported on its own."""
    logits = torch.tensor([[[0.3, -1.2], [2.0, 0.7]]], dtype=torch.float64)
    ce = nce_per_k(logits, horizon=1)
    expected = torch.tensor(
        [math.log1p(math.exp(-1.2 - 0.3)), math.log1p(math.exp(2.0 - 0.7))], dtype=torch.float64)
    torch.testing.assert_close(ce, expected)


def test_nce_per_k_means_over_anchors_and_sequences_of_its_own_k():
    torch.manual_seed(2)
    anchors, batch, horizon = 3, 2, 2
    n = batch * (horizon + 1)
    logits = torch.randn(anchors, n, n, dtype=torch.float64)
    ce = nce_per_k(logits, horizon)
    for k in range(horizon + 1):
        rows = []
        for t in range(anchors):
            for b in range(batch):
                i = k * batch + b
                rows.append(torch.logsumexp(logits[t, i], 0) - logits[t, i, i])
        torch.testing.assert_close(ce[k], torch.stack(rows).mean())


# ---- stack_anchors ordering ------------------------------------------------------------------

def test_stack_anchors_rows_are_k_major():
    batch, length, horizon = 3, 6, 2
    anchors = length - horizon
    # per_k[k][b, t] encodes (k, b, t); entry k is (B, L-k) like LinearDynamics.rollout's
    per_k = [torch.tensor([[[100.0 * k + 10 * b + t] for t in range(length - k)]
                           for b in range(batch)]) for k in range(horizon + 1)]
    stacked = stack_anchors(per_k, anchors)
    assert stacked.shape == (anchors, batch * (horizon + 1), 1)
    for t in range(anchors):
        for k in range(horizon + 1):
            for b in range(batch):
                assert stacked[t, k * batch + b, 0].item() == 100 * k + 10 * b + t


def test_stack_anchors_targets_hold_e_t_plus_k():
    batch, length, horizon = 2, 5, 3
    anchors = length - horizon
    e = torch.tensor([[[10.0 * b + t] for t in range(length)] for b in range(batch)])  # (B, L, 1)
    target = stack_anchors([e[:, k:] for k in range(horizon + 1)], anchors)
    for t in range(anchors):
        for k in range(horizon + 1):
            for b in range(batch):
                assert target[t, k * batch + b, 0].item() == 10 * b + (t + k)


def test_matching_predictions_through_stack_anchors_give_zero_nce():
    """Predictions z'_{t,k}[b] equal to e_{t+k}[b] sit on the diagonal of every anchor."""
    batch, length, horizon = 2, 5, 2
    anchors = length - horizon
    e = torch.eye(batch * length).reshape(batch, length, -1)  # unique orthogonal targets
    per_k = [e[:, k:] for k in range(horizon + 1)]  # element t of entry k = e_{t+k}
    preds = stack_anchors(per_k, anchors)
    target = stack_anchors([e[:, k:] for k in range(horizon + 1)], anchors)
    ce = nce_per_k(contrastive_logits(preds, target, 40.0 * torch.eye(batch * length)), horizon)
    assert torch.all(ce < 1e-12)
    # predicting one step late (e_{t+k+1}) puts every positive off the diagonal
    late = stack_anchors([e[:, k + 1:] for k in range(horizon + 1)], anchors - 1)
    target_late = stack_anchors([e[:, k:] for k in range(horizon + 1)], anchors - 1)
    ce_late = nce_per_k(contrastive_logits(late, target_late, 40.0 * torch.eye(batch * length)),
                        horizon)
    assert torch.all(ce_late > 1.0)


# ---- LinearDynamics --------------------------------------------------------------------------

def _linear(dim: int, action_dim: int, seed: int) -> LinearDynamics:
    torch.manual_seed(seed)
    dyn = LinearDynamics(dim, action_dim).double()
    with torch.no_grad():
        dyn.w_z.weight.copy_(torch.randn(dim, dim, dtype=torch.float64) * 0.5)
        dyn.w_a.weight.copy_(torch.randn(dim, action_dim, dtype=torch.float64))
    return dyn


def test_linear_dynamics_starts_at_identity():
    dyn = LinearDynamics(4, 2)
    assert torch.equal(dyn.w_z.weight, torch.eye(4))
    feat = torch.randn(2, 5, 4)
    with torch.no_grad():
        dyn.w_a.weight.zero_()
    for k, pred in enumerate(dyn.rollout(feat, torch.randn(2, 5, 2), 3)):
        torch.testing.assert_close(pred, feat[:, : 5 - k])


def test_linear_rollout_zero_actions_is_matrix_power():
    dim, batch, length, horizon = 4, 2, 6, 3
    dyn = _linear(dim, 2, seed=3)
    feat = torch.randn(batch, length, dim, dtype=torch.float64)
    preds = dyn.rollout(feat, torch.zeros(batch, length, 2, dtype=torch.float64), horizon)
    w_z = dyn.w_z.weight.detach()
    assert len(preds) == horizon + 1
    for k, pred in enumerate(preds):
        assert pred.shape == (batch, length - k, dim)
        expected = feat[:, : length - k] @ torch.linalg.matrix_power(w_z, k).T
        torch.testing.assert_close(pred, expected)


def test_linear_rollout_with_actions_uses_actions_leading_into_t_plus_j():
    dim, adim, batch, length, horizon = 3, 2, 2, 7, 4
    dyn = _linear(dim, adim, seed=4)
    feat = torch.randn(batch, length, dim, dtype=torch.float64)
    actions = torch.randn(batch, length, adim, dtype=torch.float64)
    preds = dyn.rollout(feat, actions, horizon)
    w_z, w_a = dyn.w_z.weight.detach(), dyn.w_a.weight.detach()
    power = lambda n: torch.linalg.matrix_power(w_z, n)  # noqa: E731
    for k in range(horizon + 1):
        for b in range(batch):
            for t in range(length - k):
                expected = power(k) @ feat[b, t]
                for j in range(1, k + 1):
                    expected = expected + power(k - j) @ w_a @ actions[b, t + j]
                torch.testing.assert_close(preds[k][b, t], expected)


# ---- DreamingObjective as a whole -------------------------------------------------------------

@pytest.mark.parametrize("dynamics", ["linear", "shared"])
@pytest.mark.parametrize("overshoot", [0, 1, 3])
def test_dreaming_objective_zero_critic_nce_is_log_b_k_plus_one(dynamics, overshoot):
    torch.manual_seed(5)
    wm = tiny_world_model()
    obj = DreamingObjective(feat_dim=wm.feat_dim, embed_dim=wm.encoder.out_dim,
                            action_dim=ACTION_DIM, image_size=64, overshoot=overshoot,
                            contrast_dynamics=dynamics)
    with torch.no_grad():
        obj.critic.zero_()
    batch = random_batch(3, 6, 72)
    _, metrics, post, view = obj.loss(wm, batch)
    expected = math.log(3 * (overshoot + 1))
    for k in range(overshoot + 1):
        assert metrics[f"loss/nce_{k}"].item() == pytest.approx(expected, abs=1e-6)
    assert f"loss/nce_{overshoot + 1}" not in metrics
    assert set(f"loss/kl_{k}" for k in range(overshoot + 1)) <= set(metrics)
    assert post.feat.shape == (3, 6, wm.feat_dim) and view.shape == (3, 6, 3, 64, 64)


def test_dreaming_total_loss_is_sum_of_its_terms():
    torch.manual_seed(6)
    wm = tiny_world_model()
    obj = DreamingObjective(feat_dim=wm.feat_dim, embed_dim=wm.encoder.out_dim,
                            action_dim=ACTION_DIM, image_size=64, overshoot=2, free_nats=0.0,
                            kl_scale=0.5, nce_scale=2.0, reward_scale=3.0)
    total, m, _, _ = obj.loss(wm, random_batch(2, 5, 72))
    expected = (3.0 * m["loss/reward"] + 0.5 * (m["loss/kl_0"] + m["loss/kl_1"] + m["loss/kl_2"])
                + 2.0 * (m["loss/nce_0"] + m["loss/nce_1"] + m["loss/nce_2"]))
    torch.testing.assert_close(total, expected)
    torch.testing.assert_close(m["loss/model"], total)


def test_dreaming_predictions_shared_are_the_rssm_rollouts():
    torch.manual_seed(7)
    wm = tiny_world_model()
    obj = DreamingObjective(feat_dim=wm.feat_dim, embed_dim=wm.encoder.out_dim,
                            action_dim=ACTION_DIM, image_size=64, overshoot=2,
                            contrast_dynamics="shared")
    assert obj.dynamics is None
    from dreaming_cli.agent.objectives.terms import latent_overshooting
    batch = random_batch(2, 5, 64)
    embed = wm.encoder(obj.act_view(batch.image))
    post, _ = wm.rssm.observe(embed, batch.action)
    rollouts = latent_overshooting(wm.rssm, post, batch.action, 2)
    preds = obj.predictions(post, rollouts, batch.action)
    assert torch.equal(preds[0], post.feat)
    for k in (1, 2):
        assert torch.equal(preds[k], rollouts[k - 1].feat)


def test_kl_shift_one_uses_the_papers_distances():
    """kl_shift=1: J_KL_k is the KL of the (k+1)-step prediction (paper eq. 3), k = 1..K."""
    from dreaming_cli.agent.rssm import gaussian_kl
    from dreaming_cli.agent.objectives.terms import latent_overshooting

    wm = tiny_world_model()
    batch = random_batch(2, 6, 64)
    metrics = {}
    for shift in (0, 1):
        obj = DreamingObjective(feat_dim=wm.feat_dim, embed_dim=wm.encoder.out_dim,
                                action_dim=ACTION_DIM, image_size=64, overshoot=2,
                                augment="none", kl_shift=shift, free_nats=0.0)
        torch.manual_seed(11)
        _, metrics[shift], _, _ = obj.loss(wm, batch)
    torch.manual_seed(11)
    embed = wm.encoder(obj.act_view(batch.image))
    post, _ = wm.rssm.observe(embed, batch.action)
    rollouts = latent_overshooting(wm.rssm, post, batch.action, 3)
    for k in (1, 2):
        for shift in (0, 1):
            d = k + shift
            expected = gaussian_kl(post.map(lambda x: x[:, d:]), rollouts[d - 1]).mean()
            torch.testing.assert_close(metrics[shift][f"loss/kl_{k}"], expected)


def test_dreaming_two_preprocessors_are_independent_and_acting_uses_centre():
    torch.manual_seed(8)
    obj = DreamingObjective(feat_dim=4, embed_dim=4, action_dim=ACTION_DIM, image_size=64)
    images = random_batch(4, 3, 72).image
    a, b = obj._view(images), obj._view(images)
    assert a.shape == b.shape == (4, 3, 3, 64, 64)
    assert not torch.equal(a, b)
    centre = obj.act_view(images[:, 0])
    torch.testing.assert_close(centre, images[:, 0, 4:68, 4:68].permute(0, 3, 1, 2) / 255.0 - 0.5)


# ---- dreamer-nce: the state model ------------------------------------------------------------

def test_gaussian_log_prob_matrix_matches_torch_normal():
    torch.manual_seed(9)
    z = torch.randn(5, 4, dtype=torch.float64)
    mean = torch.randn(7, 4, dtype=torch.float64)
    std = torch.rand(7, 4, dtype=torch.float64) + 0.1
    got = gaussian_log_prob_matrix(z, mean, std)
    assert got.shape == (5, 7)
    for i in range(5):
        for j in range(7):
            expected = Normal(mean[j], std[j]).log_prob(z[i]).sum()
            torch.testing.assert_close(got[i, j], expected)
    # vectorised reference
    ref = Normal(mean[None], std[None]).log_prob(z[:, None]).sum(-1)
    torch.testing.assert_close(got, ref)


def test_gaussian_log_prob_matrix_is_float32_under_bf16_autocast():
    """Its terms nearly cancel at the positives (σ ≈ 0.1: each term ~D/σ²); in bf16 the logits
    were off by up to 89 nats there. Under autocast it computes in float32 all the same."""
    torch.manual_seed(0)
    mean = torch.randn(64, 230)
    std = 0.1 + 0.02 * torch.rand(64, 230)
    z = mean + std * torch.randn(64, 230)
    ref = gaussian_log_prob_matrix(z.double(), mean.double(), std.double())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = gaussian_log_prob_matrix(z, mean, std)
    assert got.dtype == torch.float32
    torch.testing.assert_close(got.double(), ref, atol=0.05, rtol=1e-4)


def test_state_nce_constant_state_model_gives_log_bl():
    torch.manual_seed(10)
    wm = tiny_world_model()
    obj = StateNCEObjective(feat_dim=wm.feat_dim, embed_dim=wm.encoder.out_dim, hidden=8,
                            image_size=64)
    with torch.no_grad():  # q(z | e) no longer depends on e: every logit row is constant
        obj.state_model[-1].weight.zero_()
    _, m, _, _ = obj.loss(wm, random_batch(3, 4, 64))
    assert m["loss/nce"].item() == pytest.approx(math.log(3 * 4), abs=1e-5)


def test_state_nce_equals_cross_entropy_of_log_q_over_the_batch():
    torch.manual_seed(11)
    wm = tiny_world_model()
    obj = StateNCEObjective(feat_dim=wm.feat_dim, embed_dim=wm.encoder.out_dim, hidden=8,
                            image_size=64, min_std=0.5)
    batch = random_batch(2, 3, 64)
    embed = wm.encoder(obj.filter_view(batch.image))
    post, _ = wm.rssm.observe(embed, batch.action)
    loss, m = obj.representation_loss(world_model=wm, batch=batch, embed=embed, post=post,
                                      view=None)
    z = post.feat.reshape(6, -1).double()
    mean, raw = obj.state_model(embed.reshape(6, -1)).double().chunk(2, -1)
    std = torch.nn.functional.softplus(raw) + 0.5
    logq = Normal(mean[None], std[None]).log_prob(z[:, None]).sum(-1)  # [i, j] = log q(z_i | e_j)
    expected = (torch.logsumexp(logq, 1) - logq.diagonal()).mean()
    assert m["loss/nce"].item() == pytest.approx(expected.item(), rel=1e-4)


# ---- dreamer: image likelihood ---------------------------------------------------------------

def test_image_nll_is_half_squared_error_summed_over_pixels():
    torch.manual_seed(12)
    wm = tiny_world_model()
    obj = ReconstructionObjective(feat_dim=wm.feat_dim, cnn_depth=2, image_size=64)
    with torch.no_grad():  # decoder mean ≡ 0
        last = obj.decoder.net[-1]
        last.weight.zero_()
        last.bias.zero_()
    images = torch.rand(2, 3, 3, 64, 64) - 0.5
    nll = image_nll(obj.decoder, torch.randn(2, 3, wm.feat_dim), images)
    expected = (0.5 * images.pow(2)).sum(dim=(-3, -2, -1)).mean()
    torch.testing.assert_close(nll, expected)


def test_dreaming_nce_reproduced_by_hand_from_two_independent_views():
    """Every number of J_NCE_k recomputed from the encoder's two calls (views A and B), the
    posterior and the linear dynamics, with the row/column layout of docs/method.md §3.6 written out."""
    torch.manual_seed(13)
    wm = tiny_world_model()
    K, B, L = 2, 3, 5
    obj = DreamingObjective(feat_dim=wm.feat_dim, embed_dim=wm.encoder.out_dim,
                            action_dim=ACTION_DIM, image_size=64, overshoot=K)
    with torch.no_grad():
        obj.critic.mul_(20.0)
        obj.dynamics.w_a.weight.normal_()
    calls = []
    wm.encoder.register_forward_hook(lambda mod, args, out: calls.append((args[0], out)))
    batch = random_batch(B, L, 72, seed=3)
    _, metrics, post, view = obj.loss(wm, batch)
    assert len(calls) == 2
    (view_a, embed_a), (view_b, e) = calls
    assert torch.equal(view_a, view)
    assert not torch.equal(view_a, view_b)  # independent crops
    for view in (view_a, view_b):  # each an exact 64×64 window of the stored 72×72 frames
        for b in range(B):
            hits = [(i, j) for i in range(9) for j in range(9) if torch.equal(
                view[b], batch.image[b, :, i:i + 64, j:j + 64].permute(0, 3, 1, 2) / 255.0 - 0.5)]
            assert len(hits) >= 1
    z, a, W = post.feat.detach(), batch.action, obj.critic.detach()
    w_z, w_a = obj.dynamics.w_z.weight.detach(), obj.dynamics.w_a.weight.detach()
    e = e.detach()

    def pred(b, t, k):
        out = z[b, t]
        for j in range(1, k + 1):
            out = w_z @ out + w_a @ a[b, t + j]
        return out

    per_k = [[] for _ in range(K + 1)]
    for t in range(L - K):
        cols = [(k, b) for k in range(K + 1) for b in range(B)]
        targets = torch.stack([e[b, t + k] for k, b in cols])
        for k, b in cols:
            row = pred(b, t, k) @ W @ targets.T
            per_k[k].append(torch.logsumexp(row, 0) - row[cols.index((k, b))])
    for k in range(K + 1):
        expected = torch.stack(per_k[k]).mean()
        assert metrics[f"loss/nce_{k}"].item() == pytest.approx(expected.item(), rel=1e-4, abs=1e-5)
    assert abs(metrics["loss/nce_0"].item() - math.log(B * (K + 1))) > 1e-2  # a non-trivial critic


def test_without_augmentation_the_filter_embeddings_serve_as_targets_exactly():
    """augment=none: one encoder pass gives the loss and gradients of the two identical ones."""
    wm = tiny_world_model()
    batch = random_batch(3, 6, 64)
    obj = DreamingObjective(feat_dim=wm.feat_dim, embed_dim=wm.encoder.out_dim,
                            action_dim=ACTION_DIM, image_size=64, overshoot=2, augment="none")
    results = []
    for second_pass in (False, True):
        if second_pass:  # preprocessor B run as its own encoder pass, as with augmentation
            obj._targets = lambda world_model, images, embed: world_model.encoder(obj._view(images))
        wm.zero_grad()
        obj.zero_grad()
        torch.manual_seed(5)
        loss, _, _, _ = obj.loss(wm, batch)
        loss.backward()
        results.append((loss.detach(), [p.grad.clone() for p in wm.encoder.parameters()],
                        obj.critic.grad.clone()))
    (loss_a, enc_a, critic_a), (loss_b, enc_b, critic_b) = results
    torch.testing.assert_close(loss_a, loss_b)
    torch.testing.assert_close(critic_a, critic_b)
    for a, b in zip(enc_a, enc_b):
        assert a.abs().sum() > 0
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
