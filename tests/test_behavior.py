"""Behaviour learning numbers (docs/method.md §4): λ-returns, discount weights, actor and value losses."""
from __future__ import annotations

import pytest
import torch
from torch import nn

from dreaming_cli.agent.behavior import Behavior, ReturnScale, frozen, lambda_return
from dreaming_cli.agent.rssm import RSSM, State


def col(*xs: float) -> torch.Tensor:
    """A (T, 1) time-major column."""
    return torch.tensor(xs, dtype=torch.float64)[:, None]


# ---- lambda_return ---------------------------------------------------------------------------

def test_lambda_return_hand_computed():
    r = [1.0, -2.0, 0.5]
    v = [0.3, 4.0, -1.0]  # v_0, v_1, v_2 (v_0 is never used)
    boot, gamma, lam = 2.0, 0.9, 0.8
    # R_3 = bootstrap; R_t = r_t + γ((1−λ) v_{t+1} + λ R_{t+1}), v_3 := bootstrap
    r2 = r[2] + gamma * ((1 - lam) * boot + lam * boot)  # 0.5 + 0.9·2 = 2.3
    r1 = r[1] + gamma * ((1 - lam) * v[2] + lam * r2)  # -2 + 0.9(-0.2 + 1.84) = -0.524
    r0 = r[0] + gamma * ((1 - lam) * v[1] + lam * r1)  # 1 + 0.9(0.8 - 0.4192) = 1.34272
    assert (r2, r1, r0) == pytest.approx((2.3, -0.524, 1.34272))
    got = lambda_return(col(*r), col(*v), torch.full((3, 1), gamma, dtype=torch.float64),
                        torch.tensor([boot], dtype=torch.float64), lam)
    torch.testing.assert_close(got, col(r0, r1, r2))


def test_lambda_one_is_discounted_monte_carlo_plus_bootstrap():
    torch.manual_seed(0)
    T, N, gamma = 4, 3, 0.95
    r, v, boot = torch.randn(T, N, dtype=torch.float64), torch.randn(T, N, dtype=torch.float64), \
        torch.randn(N, dtype=torch.float64)
    got = lambda_return(r, v, torch.full((T, N), gamma, dtype=torch.float64), boot, 1.0)
    for t in range(T):
        mc = sum(gamma ** (j - t) * r[j] for j in range(t, T)) + gamma ** (T - t) * boot
        torch.testing.assert_close(got[t], mc)
    # R_0 = Σ γ^t r_t + γ^T bootstrap
    torch.testing.assert_close(got[0], sum(gamma ** j * r[j] for j in range(T)) + gamma ** T * boot)


def test_lambda_zero_is_one_step_td_target():
    torch.manual_seed(1)
    T, N, gamma = 4, 2, 0.9
    r, v, boot = torch.randn(T, N, dtype=torch.float64), torch.randn(T, N, dtype=torch.float64), \
        torch.randn(N, dtype=torch.float64)
    got = lambda_return(r, v, torch.full((T, N), gamma, dtype=torch.float64), boot, 0.0)
    next_v = torch.cat([v[1:], boot[None]], 0)
    torch.testing.assert_close(got, r + gamma * next_v)


def test_lambda_return_per_step_discount():
    """γ_t may vary per step: the recursion uses γ_t at its own step."""
    r, v = col(1.0, 1.0), col(0.0, 3.0)
    g = col(0.5, 0.25)
    got = lambda_return(r, v, g, torch.tensor([8.0], dtype=torch.float64), 0.5)
    r1 = 1.0 + 0.25 * (0.5 * 8.0 + 0.5 * 8.0)  # 3
    r0 = 1.0 + 0.5 * (0.5 * 3.0 + 0.5 * r1)  # 2.5
    torch.testing.assert_close(got, col(r0, r1))


# ---- frozen ----------------------------------------------------------------------------------

def test_frozen_blocks_gradients_and_restores_flags():
    a, b = nn.Linear(2, 2), nn.Linear(2, 1)
    b.bias.requires_grad_(False)  # an already-frozen parameter stays frozen afterwards
    x = torch.randn(3, 2, requires_grad=True)
    with frozen(a, b):
        assert not any(p.requires_grad for p in a.parameters())
        b(a(x)).sum().backward()
    assert all(p.grad is None for p in a.parameters()) and b.weight.grad is None
    assert x.grad is not None and torch.count_nonzero(x.grad) > 0
    assert all(p.requires_grad for p in a.parameters()) and b.weight.requires_grad
    assert not b.bias.requires_grad


def test_frozen_restores_flags_after_an_exception():
    a = nn.Linear(2, 2)
    with pytest.raises(ValueError):
        with frozen(a):
            raise ValueError
    assert all(p.requires_grad for p in a.parameters())


# ---- Behavior --------------------------------------------------------------------------------

def make_behavior(horizon=4, discount=0.9, lambda_=0.8, seed=0, **options):
    torch.manual_seed(seed)
    rssm = RSSM(action_dim=2, embed_dim=4, stoch=3, deter=5, hidden=8)
    beh = Behavior(feat_dim=rssm.feat_dim, action_dim=2, actor_units=8, actor_layers=1,
                   value_units=8, value_layers=1, actor_init_std=5.0, actor_min_std=1e-4,
                   actor_mean_scale=5.0, horizon=horizon, discount=discount, lambda_=lambda_,
                   **options)
    return rssm, beh


def start_state(rssm: RSSM, n: int, seed: int = 1) -> State:
    g = torch.Generator().manual_seed(seed)
    return State(torch.randn(n, 3, generator=g), torch.rand(n, 3, generator=g) + 0.1,
                 torch.randn(n, 3, generator=g), torch.randn(n, 5, generator=g))


def test_imagine_shape_and_actions_in_range():
    rssm, beh = make_behavior(horizon=4)
    states, actions, entropy = beh.imagine(rssm, start_state(rssm, 6))
    assert states.feat.shape == (4, 6, rssm.feat_dim)
    assert states.deter.shape == (4, 6, 5)
    assert actions.shape == (4, 6, 2) and bool((actions.abs() <= 1).all())
    assert entropy.shape == ()  # not computed without an entropy bonus


def test_actor_loss_with_unit_reward_and_zero_value():
    """r ≡ 1, v ≡ 0: R_t = Σ_{i=0}^{H-2-t} (γλ)^i and the loss is −mean_t γ^t R_t."""
    H, gamma, lam = 5, 0.9, 0.8
    rssm, beh = make_behavior(horizon=H, discount=gamma, lambda_=lam)
    with torch.no_grad():
        beh.value.net[-1].weight.zero_()
        beh.value.net[-1].bias.zero_()
    reward_head = lambda feat: torch.ones(feat.shape[:-1])  # noqa: E731
    loss, feat, returns, weight, _ = beh.actor_loss(rssm, reward_head, start_state(rssm, 3))
    assert feat.shape == (H, 3, rssm.feat_dim)
    assert returns.shape == weight.shape == (H - 1, 3)
    expected_r = torch.tensor(
        [sum((gamma * lam) ** i for i in range(H - 1 - t)) for t in range(H - 1)])
    torch.testing.assert_close(returns, expected_r[:, None].expand(H - 1, 3))
    expected_w = torch.tensor([gamma ** t for t in range(H - 1)])
    torch.testing.assert_close(weight, expected_w[:, None].expand(H - 1, 3))
    torch.testing.assert_close(loss, -(expected_w * expected_r).mean())


def test_actor_loss_matches_lambda_return_of_the_heads():
    rssm, beh = make_behavior(horizon=4, discount=0.95, lambda_=0.7)
    reward_head = nn.Linear(rssm.feat_dim, 1)
    head = lambda feat: reward_head(feat).squeeze(-1)  # noqa: E731
    loss, feat, returns, weight, _ = beh.actor_loss(rssm, head, start_state(rssm, 2))
    with torch.no_grad():
        r, v = head(feat), beh.value(feat)
        ref = lambda_return(r[:-1], v[:-1], torch.full_like(r[:-1], 0.95), v[-1], 0.7)
    torch.testing.assert_close(returns, ref)
    torch.testing.assert_close(loss, -(weight * ref).mean())


def test_actor_gradient_flows_through_dynamics_only_into_actor():
    rssm, beh = make_behavior()
    reward_head = nn.Linear(rssm.feat_dim, 1)
    with frozen(rssm, reward_head, beh.value):
        loss, *_ = beh.actor_loss(rssm, lambda f: reward_head(f).squeeze(-1), start_state(rssm, 4))
    loss.backward()
    assert all(p.grad is None for m in (rssm, reward_head, beh.value) for p in m.parameters())
    grads = [p.grad for p in beh.actor.parameters()]
    assert all(g is not None for g in grads) and sum(g.abs().sum() for g in grads) > 0


def test_value_loss_is_weighted_half_squared_error_on_detached_inputs():
    rssm, beh = make_behavior(horizon=3)
    feat = torch.randn(3, 2, rssm.feat_dim, requires_grad=True)
    returns = torch.randn(2, 2, requires_grad=True)
    weight = torch.tensor([[1.0, 1.0], [0.5, 0.5]])
    loss = beh.value_loss(feat, returns, weight)
    pred = beh.value(feat[:-1]).detach()
    torch.testing.assert_close(loss, (weight * 0.5 * (pred - returns.detach()) ** 2).mean())
    loss.backward()
    assert feat.grad is None and returns.grad is None
    assert all(p.grad is not None for p in beh.value.parameters())
    assert all(p.grad is None for p in beh.actor.parameters())


def test_actor_distribution_init_std_and_mode():
    _, beh = make_behavior()
    feat = torch.zeros(7, 8)
    with torch.no_grad():
        beh.actor.net[-1].weight.zero_()
        beh.actor.net[-1].bias.zero_()
    mean, std = beh.actor._params(feat)
    torch.testing.assert_close(std, torch.full_like(std, 5.0 + 1e-4))
    torch.testing.assert_close(mean, torch.zeros_like(mean))
    torch.testing.assert_close(beh.actor.mode(feat), torch.zeros(7, 2))
    sample = beh.actor(feat).rsample()
    assert sample.shape == (7, 2) and torch.all(sample.abs() <= 1)


def test_sample_mode_is_the_likeliest_of_its_draws_as_in_dreamer_v1():
    _, beh = make_behavior()
    feat = torch.randn(5, 8)
    torch.manual_seed(0)
    got = beh.actor.sample_mode(feat, samples=50)
    torch.manual_seed(0)
    dist = beh.actor(feat)
    draws = dist.sample((50,))
    by_hand = torch.stack([draws[dist.log_prob(draws)[:, i].argmax(), i] for i in range(5)])
    torch.testing.assert_close(got, by_hand)
    # std 5: the squashed density peaks at the edges, so the mode is saturated, unlike tanh(mean)
    assert bool((got.abs() > 0.99).all()) and not bool((beh.actor.mode(feat).abs() > 0.99).all())


def test_actor_sees_detached_features_as_in_dreamer_v1():
    """Dreamer v1: policy(stop_gradient(feat)); the return's gradient reaches the actor only
    through the actions it emitted, never through its own inputs."""
    rssm, beh = make_behavior(horizon=3)
    seen = []
    beh.actor.register_forward_pre_hook(lambda mod, args: seen.append(args[0].requires_grad))
    start = start_state(rssm, 2)
    start = start._replace(stoch=start.stoch.requires_grad_())
    beh.imagine(rssm, start)
    assert seen == [False, False, False]


# ---- the deviations: return scaling and entropy bonus ------------------------------------------

def test_return_scale_is_the_percentile_range_then_its_ema_and_never_below_one():
    scale = ReturnScale(decay=0.9)
    first = torch.linspace(0, 100, 101)  # P5 = 5, P95 = 95
    assert float(scale.update(first)) == pytest.approx(90.0)
    second = torch.linspace(0, 10, 101)  # spread 9
    assert float(scale.update(second)) == pytest.approx(0.9 * 90 + 0.1 * 9)
    small = ReturnScale(decay=0.9)
    assert float(small.update(torch.linspace(0, 0.5, 11))) == 1.0  # max(1, S)


def test_return_norm_divides_the_actor_objective_by_the_scale():
    plain_rssm, plain = make_behavior(horizon=4)
    _, scaled = make_behavior(horizon=4, return_norm=True)  # same seed: same weights
    head = nn.Linear(plain_rssm.feat_dim, 1)
    reward_head = lambda feat: 50.0 * head(feat).squeeze(-1)  # noqa: E731  a spread above 1
    torch.manual_seed(3)
    ref = plain.actor_loss(plain_rssm, reward_head, start_state(plain_rssm, 8))
    torch.manual_seed(3)
    got = scaled.actor_loss(plain_rssm, reward_head, start_state(plain_rssm, 8))
    torch.testing.assert_close(got.returns, ref.returns)  # the value still regresses raw returns
    s = got.metrics["imagine/return_scale"]
    assert float(s) > 1.0
    torch.testing.assert_close(got.loss, ref.loss / s)


def test_entropy_bonus_adds_eta_times_the_weighted_entropy_estimate():
    rssm, plain = make_behavior(horizon=4)
    _, bonus = make_behavior(horizon=4, actor_entropy=0.1)
    reward_head = lambda feat: torch.zeros(feat.shape[:-1])  # noqa: E731
    torch.manual_seed(4)
    ref = plain.actor_loss(rssm, reward_head, start_state(rssm, 5))
    torch.manual_seed(4)
    states, actions, entropy = bonus.imagine(rssm, start_state(rssm, 5))
    assert entropy.shape == (4, 5)
    torch.manual_seed(4)
    got = bonus.actor_loss(rssm, reward_head, start_state(rssm, 5))
    torch.testing.assert_close(got.loss, ref.loss - 0.1 * (ref.weight * entropy.detach()[:-1]).mean())


def test_entropy_bonus_pulls_a_saturated_actor_back_from_the_tanh_edges():
    """With no reward signal, maximising the squashed distribution's entropy (tanh Jacobian
    included) must move actions off ±1: the failure mode of Dreamer v1's init std 5."""
    rssm, beh = make_behavior(horizon=3, actor_entropy=1.0)
    flat = lambda feat: torch.zeros(feat.shape[:-1])  # noqa: E731
    opt = torch.optim.Adam(beh.actor.parameters(), lr=1e-2)
    start = start_state(rssm, 64)
    with frozen(rssm, beh.value):
        before = beh.actor_loss(rssm, flat, start).metrics
        for _ in range(100):
            opt.zero_grad()
            beh.actor_loss(rssm, flat, start).loss.backward()
            opt.step()
        after = beh.actor_loss(rssm, flat, start).metrics
    assert float(before["imagine/action_saturated"]) > 0.4  # init std 5: mostly at the edges
    assert float(after["imagine/action_saturated"]) < 0.1
    assert float(after["imagine/entropy"]) > float(before["imagine/entropy"]) + 2.0


def test_without_the_deviations_the_state_dict_is_dreamer_v1s():
    """Old checkpoints keep loading: return scaling adds buffers only when it is on."""
    _, plain = make_behavior()
    _, scaled = make_behavior(return_norm=True)
    assert not any(k.startswith("return_scale") for k in plain.state_dict())
    assert {"return_scale.range", "return_scale.initialised"} <= set(scaled.state_dict())
