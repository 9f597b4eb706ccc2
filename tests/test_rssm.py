"""RSSM numbers: the diagonal-Gaussian KL, the filter and open loop against manual loops, latent
overshooting (docs/method.md §3.7) and its stop-gradient and free nats."""
from __future__ import annotations

import pytest
import torch
from torch.distributions import Normal, kl_divergence

from dreaming_cli.agent.rssm import RSSM, State, gaussian_kl
from dreaming_cli.agent.objectives.terms import free_nats_kl, latent_overshooting, overshooting_kls


A, E, S, D, H = 2, 6, 3, 5, 8


def make_rssm(seed: int = 0, **kw) -> RSSM:
    torch.manual_seed(seed)
    return RSSM(action_dim=A, embed_dim=E, stoch=S, deter=D, hidden=H, **kw)


def random_state(shape, seed: int, requires_grad: bool = False) -> State:
    g = torch.Generator().manual_seed(seed)
    mean = torch.randn(*shape, S, generator=g)
    std = torch.rand(*shape, S, generator=g) + 0.2
    stoch = torch.randn(*shape, S, generator=g)
    deter = torch.randn(*shape, D, generator=g)
    return State(*(x.requires_grad_(requires_grad) for x in (mean, std, stoch, deter)))


def assert_states_equal(a: State, b: State, **tol) -> None:
    for name, x, y in zip(State._fields, a, b):
        torch.testing.assert_close(x, y, msg=lambda m, n=name: f"{n}: {m}", **tol)


# ---- gaussian_kl -----------------------------------------------------------------------------

def test_gaussian_kl_matches_torch_distributions():
    torch.manual_seed(1)
    shape = (4, 7, S)
    gauss = lambda: State(torch.randn(shape), torch.rand(shape) + 0.1,  # noqa: E731
                          torch.zeros(shape), torch.zeros(4, 7, D))
    post, prior = gauss(), gauss()
    got = gaussian_kl(post, prior)
    ref = kl_divergence(Normal(post.mean, post.std), Normal(prior.mean, prior.std)).sum(-1)
    assert got.shape == (4, 7)
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-5)


def test_gaussian_kl_is_zero_for_identical_and_asymmetric():
    post = random_state((3,), seed=2)
    assert torch.allclose(gaussian_kl(post, post), torch.zeros(3), atol=1e-6)
    prior = random_state((3,), seed=3)
    assert not torch.allclose(gaussian_kl(post, prior), gaussian_kl(prior, post))
    # one dimension by hand: KL[N(1, 1) ‖ N(0, 2²)] = log 2 + (1 + 1)/(2·4) − ½
    one = State(torch.tensor([1.0]), torch.tensor([1.0]), torch.zeros(1), torch.zeros(1))
    two = State(torch.tensor([0.0]), torch.tensor([2.0]), torch.zeros(1), torch.zeros(1))
    expected = torch.log(torch.tensor(2.0)) + 2.0 / 8.0 - 0.5
    torch.testing.assert_close(gaussian_kl(one, two), expected)


# ---- free nats -------------------------------------------------------------------------------

def test_free_nats_below_threshold_is_constant_with_zero_gradient():
    post, prior = random_state((4,), seed=4, requires_grad=True), random_state((4,), seed=5,
                                                                              requires_grad=True)
    raw = gaussian_kl(post, prior).mean()
    free = raw.item() + 10.0
    loss, kl = free_nats_kl(post, prior, free)
    assert loss.item() == free
    torch.testing.assert_close(kl, raw)
    loss.backward()
    for x in (post.mean, post.std, prior.mean, prior.std):
        assert x.grad is not None and torch.count_nonzero(x.grad) == 0


def test_free_nats_above_threshold_is_the_batch_mean_kl():
    post, prior = random_state((4,), seed=6, requires_grad=True), random_state((4,), seed=7,
                                                                              requires_grad=True)
    loss, kl = free_nats_kl(post, prior, 0.0)
    torch.testing.assert_close(loss, gaussian_kl(post, prior).mean())
    loss.backward()
    assert torch.count_nonzero(post.mean.grad) > 0 and torch.count_nonzero(prior.mean.grad) > 0


def test_kl_balancing_splits_the_gradient_between_prior_and_posterior():
    """α·KL[sg(q) ‖ p] + (1−α)·KL[q ‖ sg(p)]: the same value as the KL, the prior's gradient
    α times the plain KL's, the posterior's (1 − α) times."""
    grads = {}
    for balance in (0.0, 0.8):
        post, prior = (random_state((4,), seed=seed, requires_grad=True) for seed in (8, 9))
        loss, kl = free_nats_kl(post, prior, 0.0, balance)
        torch.testing.assert_close(loss, kl)
        loss.backward()
        grads[balance] = (post.mean.grad, post.std.grad, prior.mean.grad, prior.std.grad)
    plain, balanced = grads[0.0], grads[0.8]
    for side, scale in ((slice(0, 2), 0.2), (slice(2, 4), 0.8)):
        for got, ref in zip(balanced[side], plain[side]):
            torch.testing.assert_close(got, scale * ref)
    post, prior = (random_state((4,), seed=seed, requires_grad=True) for seed in (8, 9))
    loss, kl = free_nats_kl(post, prior, kl.item() + 1.0, 0.8)  # below the free nats: no gradient
    loss.backward()
    assert torch.count_nonzero(prior.mean.grad) == 0 and torch.count_nonzero(post.mean.grad) == 0


# ---- observe / open_loop ---------------------------------------------------------------------

def test_observe_equals_manual_obs_step_loop():
    rssm = make_rssm()
    batch, length = 3, 4
    embed, actions = torch.randn(batch, length, E), torch.randn(batch, length, A)
    torch.manual_seed(11)
    post, prior = rssm.observe(embed, actions)
    torch.manual_seed(11)
    state, posts, priors = rssm.initial(batch, "cpu"), [], []
    for t in range(length):
        state, p = rssm.obs_step(state, actions[:, t], embed[:, t])
        posts.append(state)
        priors.append(p)
    assert post.deter.shape == (batch, length, D) and post.stoch.shape == (batch, length, S)
    assert_states_equal(post, State.stack(posts), rtol=0, atol=0)
    assert_states_equal(prior, State.stack(priors), rtol=0, atol=0)
    # the posterior refines the prior of the same step: same h, different s-distribution
    assert torch.equal(post.deter, prior.deter)
    assert not torch.allclose(post.mean, prior.mean)
    assert torch.all(post.std >= rssm.min_std) and torch.all(prior.std >= rssm.min_std)


def test_observe_first_step_starts_from_zeros_with_actions_0():
    rssm = make_rssm()
    embed, actions = torch.randn(2, 3, E), torch.randn(2, 3, A)
    torch.manual_seed(3)
    post, prior = rssm.observe(embed, actions)
    zero = rssm.initial(2, "cpu")
    torch.manual_seed(3)
    first_post, first_prior = rssm.obs_step(zero, actions[:, 0], embed[:, 0])
    assert_states_equal(post.map(lambda x: x[:, 0]), first_post, rtol=0, atol=0)
    # h_1 = GRU(0, elu(img_in([0, a_0])))
    x = torch.nn.functional.elu(rssm.img_in(torch.cat([torch.zeros(2, S), actions[:, 0]], -1)))
    torch.testing.assert_close(prior.deter[:, 0], rssm.cell(x, torch.zeros(2, D)))


def test_open_loop_equals_manual_img_step_loop():
    rssm = make_rssm()
    start = random_state((3,), seed=12)
    actions = torch.randn(3, 5, A)
    torch.manual_seed(13)
    out = rssm.open_loop(start, actions)
    torch.manual_seed(13)
    state, states = start, []
    for t in range(5):
        state = rssm.img_step(state, actions[:, t])
        states.append(state)
    assert out.stoch.shape == (3, 5, S) and out.deter.shape == (3, 5, D)
    assert_states_equal(out, State.stack(states), rtol=0, atol=0)


def test_state_feat_stack_map():
    st = random_state((2,), seed=14)
    assert torch.equal(st.feat, torch.cat([st.stoch, st.deter], -1))
    stacked = State.stack([st, st.map(lambda x: x + 1)], dim=1)
    assert stacked.mean.shape == (2, 2, S)
    assert torch.equal(stacked.deter[:, 1], st.deter + 1)


# ---- latent overshooting ---------------------------------------------------------------------

@pytest.fixture
def no_noise(monkeypatch):
    """s = mean exactly, so rollouts are deterministic whatever order the noise is drawn in."""
    monkeypatch.setattr(torch, "randn_like", torch.zeros_like)


def test_overshooting_one_step_is_deterministic_given_the_posterior():
    rssm = make_rssm()
    batch, length = 2, 5
    post = random_state((batch, length), seed=15)
    actions = torch.randn(batch, length, A)
    (roll,) = latent_overshooting(rssm, post, actions, 1)
    assert roll.mean.shape == (batch, length - 1, S)
    for t in range(length - 1):
        step = rssm.img_step(post.map(lambda x: x[:, t]), actions[:, t + 1])
        for name in ("mean", "std", "deter"):
            torch.testing.assert_close(getattr(roll, name)[:, t], getattr(step, name))


def test_overshooting_k_steps_equal_manual_img_steps(no_noise):
    rssm = make_rssm()
    batch, length, overshoot = 2, 6, 3
    post = random_state((batch, length), seed=16)
    actions = torch.randn(batch, length, A)
    rollouts = latent_overshooting(rssm, post, actions, overshoot)
    assert len(rollouts) == overshoot
    for k in range(1, overshoot + 1):
        entry = rollouts[k - 1]
        assert entry.deter.shape == (batch, length - k, D)
        for t in range(length - k):
            state = post.map(lambda x: x[:, t])
            for j in range(1, k + 1):  # actions[:, t+1 .. t+k]
                state = rssm.img_step(state, actions[:, t + j])
            assert_states_equal(entry.map(lambda x: x[:, t]), state)


def test_overshooting_one_step_prior_is_the_filters_prior():
    """p_1(s_{t+1} | z_t, a_{t+1}) is the one-step prior of observe at t+1 (PlaNet's d = 1)."""
    rssm = make_rssm()
    embed, actions = torch.randn(2, 5, E), torch.randn(2, 5, A)
    post, prior = rssm.observe(embed, actions)
    (roll,) = latent_overshooting(rssm, post, actions, 1)
    for name in ("mean", "std", "deter"):
        torch.testing.assert_close(getattr(roll, name), getattr(prior, name)[:, 1:])
    losses, raws = overshooting_kls(post, [roll], free_nats=0.0)
    torch.testing.assert_close(raws[0], gaussian_kl(post, prior)[:, 1:].mean())


def test_overshooting_kl_values():
    rssm = make_rssm()
    post = random_state((2, 5), seed=17)
    actions = torch.randn(2, 5, A)
    rollouts = latent_overshooting(rssm, post, actions, 2)
    losses, raws = overshooting_kls(post, rollouts, free_nats=0.0)
    for k in (1, 2):
        target = post.map(lambda x: x[:, k:])
        torch.testing.assert_close(raws[k - 1], gaussian_kl(target, rollouts[k - 1]).mean())
        torch.testing.assert_close(losses[k - 1], raws[k - 1])
    big = overshooting_kls(post, rollouts, free_nats=1e6)[0]
    assert all(x.item() == 1e6 for x in big)


def test_overshooting_kl_stops_gradient_at_the_target_posterior():
    """L = 2, K = 1: KL_1 = KL[sg q(s_1) ‖ p_1(s_1 | z_0, a_1)] reaches z_0, never q(s_1)."""
    rssm = make_rssm()
    g = torch.Generator().manual_seed(18)
    mean = torch.randn(3, 2, S, generator=g).requires_grad_()
    std = (torch.rand(3, 2, S, generator=g) + 0.2).requires_grad_()
    deter = torch.randn(3, 2, D, generator=g).requires_grad_()
    # reparameterised, so z_0 depends on mean/std
    stoch = mean + std * torch.randn(3, 2, S, generator=g)
    post = State(mean, std, stoch, deter)
    actions = torch.randn(3, 2, A)
    rollouts = latent_overshooting(rssm, post, actions, 1)
    losses, _ = overshooting_kls(post, rollouts, free_nats=0.0)
    losses[0].backward()
    for leaf in (mean, std, deter):
        assert torch.count_nonzero(leaf.grad[:, 1]) == 0, "gradient reached the target q(s_{t+k})"
        assert torch.count_nonzero(leaf.grad[:, 0]) > 0, "no gradient reached the rollout start"
    # the RSSM's prior network is trained by it
    assert rssm.img_dist.weight.grad is not None and rssm.img_dist.weight.grad.abs().sum() > 0
    assert rssm.obs_dist.weight.grad is None


def test_overshooting_free_nats_give_zero_gradient():
    rssm = make_rssm()
    post = random_state((2, 3), seed=19, requires_grad=True)
    rollouts = latent_overshooting(rssm, post, torch.randn(2, 3, A), 2)
    losses, raws = overshooting_kls(post, rollouts, free_nats=1e4)
    assert [x.item() for x in losses] == [1e4, 1e4]
    assert all(r.item() < 1e4 for r in raws)
    sum(losses).backward()
    for leaf in post:
        assert leaf.grad is None or torch.count_nonzero(leaf.grad) == 0
    for p in rssm.parameters():
        assert p.grad is None or torch.count_nonzero(p.grad) == 0


def test_overshoot_zero_is_empty():
    rssm = make_rssm()
    assert latent_overshooting(rssm, random_state((2, 3), seed=20), torch.randn(2, 3, A), 0) == []
