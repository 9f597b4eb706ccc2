import errno
import os
import time
import warnings

import numpy as np
import pytest

from dreaming_cli.replay import CorruptEpisodeWarning, Replay

H, W, A = 4, 4, 2


def make_episode(ep_id: int, steps: int, *, seed: int = 0, size: tuple[int, int] = (H, W)) -> dict[str, np.ndarray]:
    """An episode whose every step says who it is: reward = 1000 * ep_id + t, pixel (0,0) = (ep_id, t)."""
    rng = np.random.default_rng([seed, ep_id])
    image = rng.integers(0, 256, (steps, *size, 3), dtype=np.uint8)
    image[:, 0, 0, 0] = ep_id
    image[:, 0, 0, 1] = np.arange(steps)
    action = rng.uniform(-1, 1, (steps, A)).astype(np.float32)
    action[0] = 0
    reward = (1000 * ep_id + np.arange(steps)).astype(np.float32)
    discount = np.ones(steps, np.float32)
    discount[-1] = 0
    return {"image": image, "action": action, "reward": reward, "discount": discount}


def locate(reward_row: np.ndarray) -> tuple[int, int]:
    """(episode id, start t) of a sampled sequence, from its rewards."""
    return int(reward_row[0]) // 1000, int(reward_row[0]) % 1000


def check_batch_is_slices(batch, episodes, length):
    for b in range(len(batch["reward"])):
        ep_id, start = locate(batch["reward"][b])
        source = episodes[ep_id]
        assert start + length <= len(source["reward"]), "sequence runs past its episode's end"
        for key in source:
            np.testing.assert_array_equal(batch[key][b], source[key][start : start + length], err_msg=key)


@pytest.fixture
def episodes():
    return {i: make_episode(i, steps) for i, steps in enumerate([12, 30, 7, 21])}


def filled(directory, episodes) -> Replay:
    replay = Replay(directory, action_dim=A)
    for ep_id in sorted(episodes):
        replay.add_episode(episodes[ep_id])
    return replay


def test_sample_shapes_dtypes_and_counts(tmp_path, episodes):
    replay = filled(tmp_path, episodes)
    assert replay.num_episodes == 4
    assert replay.num_steps == (12 - 1) + (30 - 1) + (7 - 1) + (21 - 1)
    batch = replay.sample(5, 6, np.random.default_rng(0))
    assert batch["image"].shape == (5, 6, H, W, 3) and batch["image"].dtype == np.uint8
    assert batch["action"].shape == (5, 6, A) and batch["action"].dtype == np.float32
    assert batch["reward"].shape == (5, 6) and batch["reward"].dtype == np.float32
    assert batch["discount"].shape == (5, 6) and batch["discount"].dtype == np.float32


def test_samples_are_consecutive_slices_of_one_episode(tmp_path, episodes):
    replay = filled(tmp_path, episodes)
    for length in (1, 7, 12, 30):
        batch = replay.sample(200, length, np.random.default_rng(length))
        check_batch_is_slices(batch, episodes, length)
        ids = {locate(row)[0] for row in batch["reward"]}
        assert ids == {i for i, ep in episodes.items() if len(ep["reward"]) >= length}


def test_every_start_is_reachable_and_uniform(tmp_path):
    # steps 3, 5, 8 with L = 3 give 1 + 3 + 6 = 10 starts; the 2-step episode is too short.
    episodes = {i: make_episode(i, steps) for i, steps in enumerate([3, 5, 2, 8])}
    replay = filled(tmp_path, episodes)
    n = 20_000
    batch = replay.sample(n, 3, np.random.default_rng(1))
    counts: dict[tuple[int, int], int] = {}
    for row in batch["reward"]:
        key = locate(row)
        counts[key] = counts.get(key, 0) + 1
    expected = {(0, 0)} | {(1, t) for t in range(3)} | {(3, t) for t in range(6)}
    assert set(counts) == expected
    for key, count in counts.items():
        assert abs(count - n / 10) < 0.1 * n / 10, (key, count)


def frame_coverage(replay: Replay, episodes, length: int, n: int, **kwargs) -> dict[int, np.ndarray]:
    """How many of n sampled sequences hold each frame, per episode."""
    batch = replay.sample(n, length, np.random.default_rng(2), **kwargs)
    check_batch_is_slices({k: v[:300] for k, v in batch.items()}, episodes, length)
    first = batch["reward"][:, 0].astype(np.int64)
    ep_ids, starts = first // 1000, first % 1000
    cover = {}
    for i, ep in episodes.items():
        held = np.bincount(starts[ep_ids == i], minlength=len(ep["reward"]))  # sequences per start
        cover[i] = np.convolve(held, np.ones(length, np.int64))[: len(ep["reward"])]
    return cover


def test_cover_edges_puts_an_episodes_ends_in_as_many_sequences_as_its_middle(tmp_path):
    episodes = {i: make_episode(i, steps) for i, steps in enumerate([40, 25, 5])}  # 5 < L: never
    replay = filled(tmp_path, episodes)
    length, n = 8, 40_000
    uniform = frame_coverage(replay, episodes, length, n)
    middle = uniform[0][length:-length].mean()
    assert uniform[0][0] < 0.2 * middle and uniform[0][-1] < 0.2 * middle  # Dreamer v1's: 1/L
    edges = frame_coverage(replay, episodes, length, n, cover_edges=True)
    assert edges[2].sum() == 0
    for ep_id in (0, 1):
        cover = edges[ep_id]
        middle = cover[length:-length].mean()
        assert cover.min() > 0.9 * middle and cover.max() < 2.1 * middle, (ep_id, cover)
    # episodes weigh by frames + L − 1: 47 and 32 draws
    share = edges[0].sum() / (edges[0].sum() + edges[1].sum())
    assert abs(share - 47 / 79) < 0.02


def test_same_seed_same_batch(tmp_path, episodes):
    replay = filled(tmp_path, episodes)
    a = replay.sample(16, 5, np.random.default_rng(7))
    b = replay.sample(16, 5, np.random.default_rng(7))
    c = replay.sample(16, 5, np.random.default_rng(8))
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert not np.array_equal(a["reward"], c["reward"])


def test_reload_gives_identical_samples(tmp_path, episodes):
    replay = filled(tmp_path, episodes)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["000000-11.npz", "000001-29.npz", "000002-6.npz", "000003-20.npz"]
    reloaded = Replay(tmp_path)
    assert reloaded.load() == replay.num_steps
    assert reloaded.num_episodes == 4 and reloaded.action_dim == A
    for i in range(4):
        for key, value in reloaded.episode(i).items():
            np.testing.assert_array_equal(value, episodes[i][key])
    a = replay.sample(32, 6, np.random.default_rng(3))
    b = reloaded.sample(32, 6, np.random.default_rng(3))
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert reloaded.load() == 0  # a second load reads nothing twice
    assert reloaded.num_episodes == 4


def test_corrupt_files_are_skipped_and_kept(tmp_path, episodes):
    filled(tmp_path, episodes)
    truncated = tmp_path / "000001-29.npz"
    data = truncated.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    empty = tmp_path / "000004-5.npz"
    empty.write_bytes(b"")
    pickled = tmp_path / "000005-5.npz"
    np.savez(pickled, image=np.array([object()], dtype=object))  # would need unpickling
    wrong = tmp_path / "000006-5.npz"
    np.savez(wrong, obs=np.zeros(3))
    (tmp_path / "README.txt").write_text("not an episode")

    replay = Replay(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        steps = replay.load()
    messages = [str(w.message) for w in caught if issubclass(w.category, CorruptEpisodeWarning)]
    assert len(messages) == 4 and all("\n" not in m for m in messages)
    assert "000001-29.npz" in messages[0]
    assert sorted(replay.skipped) == sorted([truncated, empty, pickled, wrong])
    assert steps == 11 + 6 + 20 and replay.num_episodes == 3
    for path in (truncated, empty, pickled, wrong):
        assert path.exists()  # never deleted: the user may want it back
    # New episodes never reuse a name, even one of an unreadable file.
    assert replay.add_episode(make_episode(9, 4)).name == "000007-3.npz"
    batch = replay.sample(50, 4, np.random.default_rng(0))
    check_batch_is_slices(batch, {**episodes, 9: make_episode(9, 4)}, 4)


def test_load_cleans_stale_temp_files(tmp_path, episodes):
    filled(tmp_path, {0: episodes[0]})
    stale = tmp_path / ".000001-29.npz.0badc0de.tmp"
    stale.write_bytes(b"half an episode")
    old = time.time() - 3600
    os.utime(stale, (old, old))
    replay = Replay(tmp_path)
    assert replay.load() == 11
    assert not stale.exists()
    assert Replay(tmp_path / "absent").load() == 0


def test_disk_full_during_add_changes_nothing(tmp_path, episodes, monkeypatch):
    replay = filled(tmp_path, {0: episodes[0]})

    def full_disk(file, **arrays):
        file.write(b"PK\x03\x04partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez_compressed", full_disk)
    with pytest.raises(OSError, match="No space"):
        replay.add_episode(episodes[1])
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["000000-11.npz"]
    assert replay.num_episodes == 1 and replay.num_steps == 11
    assert replay.add_episode(episodes[1]).name == "000001-29.npz"


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda e: e.pop("discount"), "exactly the keys"),
        (lambda e: e.update(extra=np.zeros(5)), "exactly the keys"),
        (lambda e: e.update(image=e["image"].astype(np.float32)), "must be uint8"),
        (lambda e: e.update(image=e["image"][:, :, :, 0]), "must be uint8"),
        (lambda e: e.update(reward=e["reward"][:-1]), "reward"),
        (lambda e: e.update(action=e["action"].astype(np.int64)), "action"),
        (lambda e: e.update(action=np.zeros((5, 3), np.float32)), "expects 2"),
        (lambda e: e.update(image=np.zeros((5, 8, 8, 3), np.uint8)), "frames"),
        (lambda e: [e.update({k: v[:1]}) for k, v in list(e.items())], "at least 2 steps"),
    ],
)
def test_bad_episodes_are_refused(tmp_path, change, message):
    replay = Replay(tmp_path, action_dim=A)
    replay.add_episode(make_episode(0, 5))
    episode = make_episode(1, 5)
    change(episode)
    with pytest.raises(ValueError, match=message):
        replay.add_episode(episode)
    assert replay.num_episodes == 1 and len(list(tmp_path.iterdir())) == 1


def test_float64_rewards_are_stored_as_float32(tmp_path):
    replay = Replay(tmp_path)
    episode = make_episode(0, 5)
    episode["reward"] = episode["reward"].astype(np.float64)
    replay.add_episode(episode)
    assert replay.sample(1, 5, np.random.default_rng(0))["reward"].dtype == np.float32


def test_no_episode_long_enough(tmp_path):
    replay = Replay(tmp_path)
    with pytest.raises(ValueError, match="holds 0 episodes"):
        replay.sample(4, 10, np.random.default_rng(0))
    replay.add_episode(make_episode(0, 5))
    with pytest.raises(ValueError, match="sequences of 10 steps.*longest with 5 steps"):
        replay.sample(4, 10, np.random.default_rng(0))


def test_memory_is_close_to_raw_bytes(tmp_path):
    """64x64 frames, 60 episodes of uneven length: allocated bytes within 5% of the raw arrays."""
    replay = Replay(tmp_path)
    raw_images = raw_total = 0
    rng = np.random.default_rng(0)
    for ep_id in range(60):
        steps = int(rng.integers(40, 120))
        episode = make_episode(ep_id, steps, size=(64, 64))
        episode["image"][:, 1:] = 0  # compresses fast; the layout in memory is the same
        replay.add_episode(episode)
        raw_images += episode["image"].nbytes
        raw_total += sum(value.nbytes for value in episode.values())
        assert replay.total_bytes <= 1.05 * raw_total
    image_bytes = replay._flat["image"].data.nbytes
    ratio = replay.total_bytes / raw_total
    print(f"replay memory: {replay.total_bytes} B allocated / {raw_total} B raw = {ratio:.4f}")
    assert replay.used_bytes == raw_total
    assert image_bytes <= 1.05 * raw_images
    assert ratio <= 1.05
    batch = replay.sample(64, 40, np.random.default_rng(1))
    assert batch["image"].shape == (64, 40, 64, 64, 3)
    assert all(int(batch["image"][b, 0, 0, 0, 0]) == locate(batch["reward"][b])[0] for b in range(64))


def test_growth_while_a_view_is_held_keeps_data(tmp_path):
    episodes = {i: make_episode(i, 6 + i) for i in range(8)}
    replay = Replay(tmp_path)
    replay.add_episode(episodes[0])
    view = replay._flat["image"].data[:3]  # blocks the in-place realloc, forcing the copy path
    for i in range(1, 8):
        replay.add_episode(episodes[i])
    np.testing.assert_array_equal(view, episodes[0]["image"][:3])
    check_batch_is_slices(replay.sample(100, 6, np.random.default_rng(0)), episodes, 6)


def test_add_before_load_never_replaces_an_existing_file(tmp_path, episodes):
    filled(tmp_path, {0: episodes[0], 1: episodes[1]})
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    fresh = Replay(tmp_path)  # a caller that forgot load()
    assert fresh.add_episode(make_episode(0, 12, seed=5)).name == "000002-11.npz"
    assert all((tmp_path / name).read_bytes() == data for name, data in before.items())
