"""The replay: every episode kept, one compressed file per episode on disk and one flat copy in memory.

Episode convention (Dreamer v1), arrays over T+1 steps:
  image    uint8   (T+1, H, W, C)  image[0] is the reset observation
  action   float32 (T+1, A)        action[t] led INTO image[t]; action[0] = 0
  reward   float32 (T+1,)          received on arriving at image[t]; reward[0] = 0
  discount float32 (T+1,)

Disk: `{index:06d}-{T}.npz` in the run's `episodes/` folder, written atomically, so a crash loses
at most the episode under way and lexical order is insertion order. Files are read with
allow_pickle=False; a file that can't be read is warned about and left on disk, never deleted.

Memory: all episodes live back to back in one flat array per key, so a batch is one fancy index
`flat[start + arange(L)]` and there is no second copy of any image. The flat arrays grow in place
(each in its own private anonymous memory map, grown by mremap, which copies nothing, so growing
never needs twice the memory) by a factor of GROWTH, so allocated bytes stay within GROWTH of the bytes
used. A smaller factor means more, cheaper grows; 4% keeps the overhead under the 5% budget.
"""

from __future__ import annotations

import contextlib
import math
import mmap
import re
import warnings
import zipfile
import zlib
from pathlib import Path

import numpy as np

from dreaming_cli import fileio

KEYS = ("image", "action", "reward", "discount")
GROWTH = 1.04
_FILE_RE = re.compile(r"^(\d+)-(\d+)\.npz$")


class CorruptEpisodeWarning(UserWarning):
    """An episode file could not be read; it is skipped and left on disk for the user to inspect."""


class _FlatArray:
    """One contiguous array over steps in its own anonymous memory map, grown by GROWTH in place;
    `data[:size]` is in use.

    A private anonymous map grows with mremap: no copy and no second buffer, whatever the
    allocator does with the rest of the process's memory (CPU training keeps freed heap memory,
    `heap.py`, where a realloc'd heap block would be copied and leave a hole behind).
    """

    def __init__(self, item_shape: tuple[int, ...], dtype: np.dtype) -> None:
        self.item_shape, self.dtype = tuple(item_shape), np.dtype(dtype)
        self.data = np.empty((0, *self.item_shape), self.dtype)
        self.size = 0
        self._map: mmap.mmap | None = None

    def append(self, values: np.ndarray) -> None:
        need = self.size + len(values)
        if need > len(self.data):
            self._reserve(max(need, math.ceil(len(self.data) * GROWTH)))
        self.data[self.size : need] = values
        self.size = need

    def _reserve(self, capacity: int) -> None:
        nbytes = capacity * self.dtype.itemsize * math.prod(self.item_shape)
        self.data = np.empty(0, self.dtype)  # our own view must go before the map can move
        if self._map is not None:
            try:
                self._map.resize(nbytes)
                self.data = self._view(self._map)
                return
            except (BufferError, OSError, SystemError, ValueError):
                pass  # someone holds a view (a debugger, say), or this OS has no mremap: copy
        previous = self._map
        self._map = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
        self.data = self._view(self._map)
        if previous is not None:  # a brief second copy in memory
            self.data[: self.size] = self._view(previous)[: self.size]
            with contextlib.suppress(BufferError):
                previous.close()  # unmapped now, or when the last outside view goes

    def _view(self, buffer: mmap.mmap) -> np.ndarray:
        return np.frombuffer(buffer, self.dtype).reshape(-1, *self.item_shape)


def count_episodes(directory: Path) -> int:
    """Episode files in `directory`, by name (none are read): what a run has collected so far."""
    directory = Path(directory)
    if not directory.is_dir():
        return 0
    return sum(1 for path in directory.iterdir() if _FILE_RE.match(path.name))


class Replay:
    """Episodes on disk plus uniform sampling of fixed-length sequences that stay inside one episode."""

    def __init__(self, directory: Path, *, action_dim: int | None = None) -> None:
        self.directory = Path(directory)
        self.action_dim = action_dim
        self.skipped: list[Path] = []
        """Episode files `load` could not read (kept on disk)."""
        self._flat: dict[str, _FlatArray] | None = None
        self._image_shape: tuple[int, ...] | None = None
        self._starts: list[int] = []  # offset of each episode in the flat arrays
        self._lengths: list[int] = []  # T+1 of each episode
        self._loaded_names: set[str] = set()
        self._next_index = 0
        self._scanned = False  # has the directory been listed for existing indices?

    # ----------------------------------------------------------------------------- disk
    def load(self) -> int:
        """Read every episode file in the directory; return the transitions (sum of T) loaded.

        Transitions are agent steps; multiply by the action repeat for env frames. Unreadable
        files are warned about (CorruptEpisodeWarning), listed in `skipped` and left in place.
        Calling it again reads only files it has not read yet.
        """
        if not self.directory.is_dir():
            return 0
        fileio.cleanup_temp_files(self.directory)
        found = []
        for path in self.directory.iterdir():
            match = _FILE_RE.match(path.name)
            if match:
                found.append((int(match.group(1)), path))
        self._scanned = True
        before = self.num_steps
        for index, path in sorted(found):
            self._next_index = max(self._next_index, index + 1)
            if path.name in self._loaded_names or path in self.skipped:
                continue
            try:
                episode = self._validate(_read_episode(path))
            except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
                self.skipped.append(path)
                reason = " ".join(str(exc).split()) or type(exc).__name__
                warnings.warn(f"Skipping unreadable episode file {path}: {reason}", CorruptEpisodeWarning, stacklevel=2)
                continue
            self._hold(episode)
            self._loaded_names.add(path.name)
        return self.num_steps - before

    def add_episode(self, episode: dict[str, np.ndarray]) -> Path:
        """Validate, write the episode to its own file atomically, then hold it in memory."""
        episode = self._validate(episode)
        self.directory.mkdir(parents=True, exist_ok=True)
        length = len(episode["reward"]) - 1
        index = self._next_free_index()  # never replace a file, even one not loaded
        path = self.directory / f"{index:06d}-{length}.npz"
        fileio.atomic_write(path, lambda f: np.savez_compressed(f, **episode))
        self._next_index = index + 1
        self._loaded_names.add(path.name)
        self._hold(episode)
        return path

    def _next_free_index(self) -> int:
        """One past the highest episode index on disk, counting files this replay has not loaded."""
        if not self._scanned:
            indices = [int(m.group(1)) for p in self.directory.iterdir() if (m := _FILE_RE.match(p.name))]
            self._next_index = max([self._next_index, *(i + 1 for i in indices)])
            self._scanned = True
        return self._next_index

    # ----------------------------------------------------------------------------- sizes
    @property
    def num_episodes(self) -> int:
        return len(self._lengths)

    @property
    def num_steps(self) -> int:
        """Transitions held: the sum of T over episodes (each episode has T+1 steps)."""
        return sum(self._lengths) - len(self._lengths)

    @property
    def total_bytes(self) -> int:
        """Bytes allocated in memory (capacity, not just what is used)."""
        if self._flat is None:
            return 0
        return sum(flat.data.nbytes for flat in self._flat.values())

    @property
    def used_bytes(self) -> int:
        """Bytes of episode data held, i.e. what the raw episode arrays add up to."""
        if self._flat is None:
            return 0
        return sum(flat.data[: flat.size].nbytes for flat in self._flat.values())

    # ----------------------------------------------------------------------------- sampling
    def sample(
        self, batch_size: int, length: int, rng: np.random.Generator, *, cover_edges: bool = False,
    ) -> dict[str, np.ndarray]:
        """B sequences of `length` consecutive steps of one episode each.

        By default (Dreamer v1) the start is uniform over every valid start in every episode, so
        frame 0 of an episode is in 1/L as many sequences as a frame in its middle. With
        `cover_edges` the start is drawn uniformly from [−(L−1), n−1] (n frames) and clipped into
        [0, n−L]: every frame is then in at least as many sequences as a middle frame (those
        within L−1 of an end in up to twice as many), and episodes weigh by n + L − 1.

        Returns image (B, L, H, W, C) uint8, action (B, L, A), reward (B, L), discount (B, L).
        """
        index = self._sequences(batch_size, length, rng, cover_edges=cover_edges)
        assert self._flat is not None
        return {key: flat.data[index] for key, flat in self._flat.items()}

    def sample_into(
        self, out: dict[str, np.ndarray], rng: np.random.Generator, *, cover_edges: bool = False,
    ) -> None:
        """`sample` written into preallocated arrays, one (B, L, ...) array per key wanted: the same
        draws from `rng` and the same values, without allocating a batch."""
        batch_size, length = next(iter(out.values())).shape[:2]
        index = self._sequences(batch_size, length, rng, cover_edges=cover_edges)
        assert self._flat is not None
        for key, array in out.items():  # mode="clip": in bounds already, and unbuffered
            np.take(self._flat[key].data, index, axis=0, out=array, mode="clip")

    @property
    def item_shapes(self) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
        """Per key, the (shape, dtype) of one step; empty before the first episode."""
        return {key: (flat.item_shape, flat.dtype) for key, flat in (self._flat or {}).items()}

    def _sequences(
        self, batch_size: int, length: int, rng: np.random.Generator, *, cover_edges: bool,
    ) -> np.ndarray:
        """(B, L) indices into the flat arrays of B sequences drawn as `sample` says."""
        if length < 1 or batch_size < 1:
            raise ValueError(f"batch_size and length must be >= 1, got {batch_size} and {length}")
        lengths = np.asarray(self._lengths, np.int64)
        valid = np.maximum(lengths - length + 1, 0)  # start positions per episode
        total = int(valid.sum())
        if total == 0:
            longest = int(lengths.max() - 1) if len(lengths) else 0
            raise ValueError(
                f"No episode is long enough to sample sequences of {length} steps: the replay holds "
                f"{self.num_episodes} episodes, the longest with {longest + 1} steps"
            )
        draws = np.where(valid > 0, lengths + length - 1, 0) if cover_edges else valid
        cum = np.cumsum(draws)
        pick = rng.integers(0, int(cum[-1]), size=batch_size)
        episode = np.searchsorted(cum, pick, side="right")
        offset = pick - (cum[episode] - draws[episode])
        if cover_edges:
            offset = np.clip(offset - (length - 1), 0, valid[episode] - 1)
        starts = np.asarray(self._starts, np.int64)[episode] + offset
        return starts[:, None] + np.arange(length)

    def episode(self, index: int) -> dict[str, np.ndarray]:
        """A copy of the `index`-th episode held (in load/insertion order)."""
        start, size = self._starts[index], self._lengths[index]
        assert self._flat is not None
        return {key: flat.data[start : start + size].copy() for key, flat in self._flat.items()}

    # ----------------------------------------------------------------------------- internals
    def _validate(self, episode: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Check keys, dtypes and shapes against the convention and earlier episodes; cast floats."""
        if set(episode) != set(KEYS):
            raise ValueError(f"An episode needs exactly the keys {list(KEYS)}, got {sorted(episode)}")
        image = np.asarray(episode["image"])
        if image.dtype != np.uint8 or image.ndim != 4:
            raise ValueError(f"episode['image'] must be uint8 (T+1, H, W, C), got {image.dtype} {image.shape}")
        steps = len(image)
        if steps < 2:
            raise ValueError(f"An episode needs at least 2 steps (T >= 1), got {steps}")
        if self._image_shape is not None and image.shape[1:] != self._image_shape:
            raise ValueError(f"episode['image'] has frames {image.shape[1:]}, the replay holds {self._image_shape}")
        out = {"image": image}
        for key, ndim in (("action", 2), ("reward", 1), ("discount", 1)):
            value = np.asarray(episode[key])
            if not np.issubdtype(value.dtype, np.floating) or value.ndim != ndim or len(value) != steps:
                want = "(T+1, A)" if ndim == 2 else "(T+1,)"
                raise ValueError(
                    f"episode[{key!r}] must be float {want} with T+1 = {steps}, got {value.dtype} {value.shape}"
                )
            out[key] = value.astype(np.float32, copy=False)
        action_dim = out["action"].shape[1]
        if self.action_dim is not None and action_dim != self.action_dim:
            raise ValueError(f"episode['action'] has {action_dim} dimensions, the replay expects {self.action_dim}")
        return out

    def _hold(self, episode: dict[str, np.ndarray]) -> None:
        if self._flat is None:
            self._image_shape = episode["image"].shape[1:]
            self.action_dim = episode["action"].shape[1]
            self._flat = {key: _FlatArray(episode[key].shape[1:], episode[key].dtype) for key in KEYS}
        self._starts.append(self._flat["image"].size)
        self._lengths.append(len(episode["image"]))
        for key in KEYS:
            self._flat[key].append(episode[key])


def _read_episode(path: Path) -> dict[str, np.ndarray]:
    """Read every array of one episode file into memory; never unpickles."""
    data = np.load(path, allow_pickle=False)
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ValueError("not an .npz archive")
    with data:
        return {key: data[key] for key in data.files}
