"""The CUDA path: a training step, AMP, checkpoints between CUDA and the CPU, and a run through the
CLI on the GPU. Marked `cuda`: skipped where torch sees no CUDA device (conftest.py), run by
`benchmarks/gpu_check.py` when a GPU machine is lent. Every CUDA test of the suite lives here:
the kit collects this file alone, since other test modules import what the GPU image lacks."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from dreaming_cli.agent import behavior
from dreaming_cli.agent.batch import Batch
from dreaming_cli.parts import build_agent
from dreaming_cli.config import build_config, to_dict
from dreaming_cli.training.checkpoint import load_checkpoint, save_checkpoint
from dreaming_cli.training.restore import restore_agent
from dreaming_cli.replay import Replay
from dreaming_cli.training.batches import BatchLoader
from test_agent_update import ACTION_DIM, AMP_TOLERANCE, same, smoke_batch, snapshot
from test_replay import make_episode

pytestmark = pytest.mark.cuda
METHODS = ["dreaming", "dreamer", "dreamer-nce"]


def cuda_agent(overrides: dict | None = None, seed: int = 0):
    torch.manual_seed(seed)
    cfg = build_config("smoke", overrides or {})
    return cfg, build_agent(cfg, action_dim=ACTION_DIM, device="cuda")


@pytest.mark.parametrize("method", METHODS)
def test_a_training_step_on_cuda(method):
    cfg, agent = cuda_agent({"objective.method": method})
    assert agent.device.type == "cuda"
    model, actor = snapshot(agent.world_model), snapshot(agent.behavior.actor)
    metrics = agent.update(on_cuda(smoke_batch(cfg)))
    assert all(v.device.type == "cuda" and torch.isfinite(v) for v in metrics.values())
    assert not same(model, agent.world_model) and not same(actor, agent.behavior.actor)
    action, _ = agent.act(np.zeros((3, cfg.render_size, cfg.render_size, 3), np.uint8), None, explore=True)
    assert action.shape == (3, ACTION_DIM) and np.all(np.abs(action) <= 1)


def on_cuda(batch: Batch) -> Batch:
    return Batch(*(x.to("cuda") for x in batch.tensors()))


@pytest.mark.parametrize("method", METHODS)
def test_bf16_autocast_on_cuda_keeps_the_returns_float32(method, monkeypatch):
    """As on the CPU (tests/test_agent_update.py), where CUDA's autocast also casts the GRU: γ
    reaches the λ-return exactly, its inputs and outputs are float32, and each loss is within
    AMP_TOLERANCE of the float32 update from the same weights and batch."""
    seen = []
    exact = behavior.lambda_return
    monkeypatch.setattr(behavior, "lambda_return", lambda *args: seen.append(args) or exact(*args))
    cfg, full_agent = cuda_agent({"objective.method": method})
    _, amp_agent = cuda_agent({"objective.method": method, "train.amp": True})
    amp_agent.load_state_dict(full_agent.state_dict())
    batch = on_cuda(smoke_batch(cfg))
    torch.manual_seed(1)
    full = full_agent.update(batch)
    torch.manual_seed(1)
    half = amp_agent.update(batch)
    reward, value, discount, bootstrap, _ = seen[-1]
    assert all(x.dtype == torch.float32 for x in (reward, value, discount, bootstrap))
    assert torch.equal(discount, torch.full_like(discount, cfg.behavior.discount))
    for key in (k for k in full if k.startswith("loss/")):
        assert half[key].dtype == torch.float32 and torch.isfinite(half[key])
        assert half[key].item() == pytest.approx(full[key].item(), **AMP_TOLERANCE), key


def test_a_checkpoint_written_on_cuda_loads_on_the_cpu_and_back(tmp_path):
    """The agent and its optimisers, saved from CUDA, restore on the CPU with equal parameters,
    the same embeddings and mean actions, and go back to CUDA from there."""
    cfg, agent = cuda_agent()
    agent.update(on_cuda(smoke_batch(cfg)))
    path = tmp_path / "cuda.pt"
    save_checkpoint(path, {"config": to_dict(cfg), "action_dim": ACTION_DIM, "agent": agent.state_dict(),
                           "optimizers": agent.optimizer_state(), "counters": {"step": 1}})
    on_cpu = restore_agent(path, device=torch.device("cpu")).agent
    for (name, a), b in zip(agent.state_dict().items(), on_cpu.state_dict().values()):
        assert b.device.type == "cpu" and torch.equal(a.cpu(), b), name
    # The same functions on both devices. (Not `act`: its posterior draws s_t, and the CPU's and
    # CUDA's generators draw different noise.) cuDNN's convolutions may use TF32: 1e-2 there.
    image = torch.as_tensor(np.random.default_rng(0).integers(0, 256, (2, cfg.render_size, cfg.render_size, 3),
                                                              np.uint8))
    feat = torch.randn(2, agent.world_model.rssm.feat_dim)
    with torch.no_grad():
        embed = agent.world_model.encoder(agent.objective.act_view(image.cuda()))
        torch.testing.assert_close(embed.cpu(), on_cpu.world_model.encoder(on_cpu.objective.act_view(image)),
                                   atol=1e-2, rtol=1e-2)
        torch.testing.assert_close(agent.behavior.actor.mode(feat.cuda()).cpu(), on_cpu.behavior.actor.mode(feat),
                                   atol=1e-4, rtol=1e-4)
    on_cpu.load_optimizer_state(load_checkpoint(path)["optimizers"])
    on_cpu.update(smoke_batch(cfg))  # it trains on the CPU from the CUDA optimiser state
    back = tmp_path / "cpu.pt"
    save_checkpoint(back, {"config": to_dict(cfg), "action_dim": ACTION_DIM, "agent": on_cpu.state_dict(),
                           "counters": {"step": 2}})
    again = restore_agent(back, device=torch.device("cuda")).agent
    assert all(p.device.type == "cuda" for p in again.parameters())
    for a, b in zip(on_cpu.state_dict().values(), again.state_dict().values()):
        assert torch.equal(a, b.cpu())


def test_a_run_trains_on_cuda_resumes_on_the_cpu_and_back(tmp_path):
    """`dreaming train --device cuda`, then the same run resumed with `--device cpu` and again
    on CUDA: the device may change on resume; each leg finishes and extends the run."""
    run = tmp_path / "run"
    base = [sys.executable, "-m", "dreaming_cli", "train", "cartpole-swingup", "--preset", "smoke",
            "--logdir", str(run), "--set", "train.checkpoint_every=100"]
    for device, steps in (("cuda", 200), ("cpu", 300), ("cuda", 400)):
        done = subprocess.run([*base, "--device", device, "--steps", str(steps)], capture_output=True,
                              text=True, timeout=600, check=False)
        assert done.returncode == 0, done.stderr
        counters = load_checkpoint(run / "checkpoints" / "latest.pt")["counters"]
        assert counters["finished"] and counters["step"] == steps
        assert f"device {device}" in done.stderr


def test_a_cuda_index_past_the_machines_devices_is_one_line():
    """`--device cuda:N` with N past the last GPU: a UserError naming the devices there are, before
    anything is built (torch itself would fail later, at the first tensor moved, with a traceback)."""
    from dreaming_cli.device import resolve_device
    from dreaming_cli.errors import UserError

    count = torch.cuda.device_count()
    assert resolve_device(f"cuda:{count - 1}") == torch.device(f"cuda:{count - 1}")
    with pytest.raises(UserError, match=rf"this machine has {count} CUDA device"):
        resolve_device(f"cuda:{count}")


def test_cuda_draws_repeat_after_a_restore(tmp_path):
    """The CUDA generators are saved with the run's other RNGs, so a run resumed on CUDA draws the
    posterior noise, crops and exploration the run left alone would have drawn."""
    from dreaming_cli.training.checkpoint import restore_rng_states, rng_states

    torch.cuda.manual_seed_all(5)
    torch.randn(3, device="cuda")
    np_rng = np.random.default_rng(0)
    save_checkpoint(tmp_path / "rng.pt", {"rng": rng_states(np_rng)})
    want = torch.randn(4, device="cuda")
    torch.cuda.manual_seed_all(6)  # a resumed process seeds afresh
    states = load_checkpoint(tmp_path / "rng.pt")["rng"]
    assert len(states["cuda"]) == torch.cuda.device_count()
    restore_rng_states(states, np.random.default_rng(1), cuda=True)
    assert torch.equal(torch.randn(4, device="cuda"), want)


def test_the_batch_loader_copies_from_pinned_buffers_in_turn(tmp_path):
    replay = Replay(tmp_path / "episodes")
    for i, steps in enumerate((12, 30, 9, 21)):
        replay.add_episode(make_episode(i, steps))
    loader = BatchLoader(replay, batch_size=5, seq_len=8, cover_edges=False, device=torch.device("cuda"))
    ours, theirs = np.random.default_rng(4), np.random.default_rng(4)
    for _ in range(5):
        batch = loader.sample(ours)
        want = replay.sample(5, 8, theirs)
        assert batch.image.device.type == "cuda"
        for key in ("image", "action", "reward"):
            np.testing.assert_array_equal(getattr(batch, key).cpu().numpy(), want[key], err_msg=key)
    assert len(loader.host) == 2 and all(x.is_pinned() for host in loader.host for x in host.tensors())


def test_the_graphed_update_trains_as_the_eager_one_does():
    """`train.graph`: each (train_actor, train_probe) runs WARMUP eager updates, is captured, then
    replayed. From the same weights, seeds and batches the replays give the eager update's losses
    (the graph draws from the CUDA generator as eager does), and every replay reads its new batch
    and draws new crops (the origins are device draws under `train.graph`)."""
    from dreaming_cli.agent.graph import WARMUP, GraphedUpdate

    cfg, eager = cuda_agent({"train.graph": True})
    _, graphed = cuda_agent({"train.graph": True})
    assert graphed.objective.device_crops and graphed.capturable
    update = GraphedUpdate(graphed)
    batches = [on_cuda(smoke_batch(cfg, seed=i)) for i in range(WARMUP + 3)]
    seen = []
    for i, batch in enumerate(batches):
        before = snapshot(graphed.world_model)
        torch.manual_seed(10 + i)
        want = eager.update(batch)
        torch.manual_seed(10 + i)
        got = update(batch)
        assert not same(before, graphed.world_model), i
        for key in ("loss/model", "loss/reward", "loss/kl_0", "loss/actor", "loss/value"):
            assert got[key].item() == pytest.approx(want[key].item(), rel=1e-3, abs=1e-4), (i, key)
        seen.append(got["loss/model"].item())
    assert list(update.graphs) == [(True, True)] and len(set(seen)) == len(seen)
