"""N envs stepped together, each in a worker process of its own (`train.envs`, docs/method.md §5).

A worker is a `spawn`ed process (a fresh interpreter: its own MuJoCo, its own GL context) that
builds two envs from a picklable factory (seed -> env), one for training episodes and one for
evaluation episodes, with the seeds it is given, then answers `reset` and `step` over a pipe.
The parent sends a step to every worker that has one to take before it reads any answer, so the
N envs step at the same time. `train` and `eval` are the two kinds as `BatchEnv`s. Where Mesa's
software rasteriser renders (no GPU), each worker gets its share of the cores for it
(`LP_NUM_THREADS`, unless you set it).

A worker that dies (killed, out of memory, a crash inside MuJoCo) or whose env raises ends the
run with one `EnvWorkerError` naming it (task, index, pid, how it ended); the other workers are
stopped. Workers write nothing: the replay and the checkpoints are the parent's, so a rerun
resumes from them. A worker whose parent is gone (even by kill -9) sees its pipe close and exits.

`SerialEnvs` is the same interface over envs in this process: for tests of the loop on an env
that cannot be pickled, and as the reference of what `EnvWorkers` does.
"""
from __future__ import annotations

import multiprocessing
import os
import signal
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import dm_env
import numpy as np

from dreaming_cli.envs.factory import robot_model
from dreaming_cli.errors import UserError

KINDS = ("train", "eval")
POLL_S = 1.0
"""How often a parent waiting on a worker checks that it is still alive."""
CLOSE_S = 5.0
"""How long `close` waits for a worker to exit before terminating it."""


class EnvWorkerError(UserError):
    """An env worker died or its env raised; the message names the worker."""


class RemoteTraceback(Exception):
    """The traceback of an exception raised in a worker (the `__cause__` of its error)."""

    def __str__(self) -> str:
        return "\n" + self.args[0]


@dataclass(frozen=True)
class EnvInfo:
    """What the training process needs to know of the workers' envs."""

    action_dim: int
    robot_model: str | None
    """The arm model of a UR5 task (saved in checkpoints), None for the other tasks."""

    @classmethod
    def of(cls, env: dm_env.Environment) -> "EnvInfo":
        return cls(int(env.action_spec().shape[0]), robot_model(env))


class BatchEnv(Protocol):
    """`size` envs of one kind, stepped together; env i is addressed by its index."""

    size: int
    action_dim: int

    def reset(self, indices: Sequence[int]) -> list[dm_env.TimeStep]:
        """A new episode on each env of `indices`; their FIRST steps, in that order."""
        raise NotImplementedError("reset(indices) -> [time_step]")

    def step(self, actions: Mapping[int, np.ndarray]) -> dict[int, dm_env.TimeStep]:
        """One step of each env named by `actions` (index -> action), taken at the same time."""
        raise NotImplementedError("step({index: action}) -> {index: time_step}")


EnvSetFactory = Callable[[Sequence[int], Sequence[int]], "EnvSet"]
"""(training seeds, evaluation seeds) -> N envs of each kind, N = len(seeds)."""


class EnvSet(Protocol):
    info: EnvInfo
    train: BatchEnv
    eval: BatchEnv

    def close(self) -> None: ...


# ---- the worker's side ---------------------------------------------------------------------
def render_threads(workers: int) -> str:
    """Threads of Mesa's software rasteriser (llvmpipe) in each of `workers` workers: their share
    of the cores. llvmpipe starts one per core in every process, and N workers' threads then
    fight over the cores (docs/performance.md); a GPU's GL ignores it."""
    return str(max(1, (os.cpu_count() or 1) // workers))


def _serve(conn, factory: Callable[[int], dm_env.Environment], seeds: dict[str, int],
           lp_threads: str) -> None:
    """A worker's life: build its envs, then answer (command, kind, argument) until told to
    close or until the parent's end of the pipe closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops the workers
    os.environ.setdefault("LP_NUM_THREADS", lp_threads)  # before the first GL context; yours wins
    envs: dict[str, dm_env.Environment] = {}
    try:
        try:
            envs = {kind: factory(seeds[kind]) for kind in KINDS}
            conn.send(("ok", EnvInfo.of(envs["train"])))
        except Exception as exc:  # noqa: BLE001 - sent to the parent, which raises it
            conn.send(("error", (_describe(exc), traceback.format_exc())))
            return
        while True:
            command, kind, argument = conn.recv()
            if command == "close":
                return
            try:
                env = envs[kind]
                conn.send(("ok", env.reset() if command == "reset" else env.step(argument)))
            except Exception as exc:  # noqa: BLE001
                conn.send(("error", (_describe(exc), traceback.format_exc())))
    except (EOFError, BrokenPipeError, ConnectionResetError):
        return  # the parent is gone
    finally:
        for env in envs.values():
            env.close()


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


# ---- the parent's side ---------------------------------------------------------------------
class _Worker:
    def __init__(self, context, factory, seeds: dict[str, int], *, index: int, count: int, task: str):
        self.index, self.count, self.task = index, count, task
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_serve, args=(child, factory, seeds, render_threads(count)),
                                       name=f"dreaming-env-{index}", daemon=True)
        self.process.start()
        child.close()  # the worker holds the only other end: its death closes the pipe

    @property
    def name(self) -> str:
        return f"Env worker {self.index} of {self.count} ({self.task}, pid {self.process.pid})"

    def send(self, command: str, kind: str | None = None, argument: Any = None, *, doing: str) -> None:
        try:
            self.conn.send((command, kind, argument))
        except OSError:
            raise self._died(doing) from None

    def receive(self, *, doing: str) -> Any:
        try:
            while not self.conn.poll(POLL_S):
                if not self.process.is_alive():
                    raise EOFError
            status, value = self.conn.recv()
        except (EOFError, OSError):
            raise self._died(doing) from None
        if status == "error":
            message, remote = value
            raise EnvWorkerError(f"{self.name} failed while {doing}: {message}") from RemoteTraceback(remote)
        return value

    def _died(self, doing: str) -> EnvWorkerError:
        self.process.join(timeout=POLL_S)
        code = self.process.exitcode
        if code is None:
            how = "closed its pipe"
        elif code < 0:
            how = f"killed by signal {-code}, {_signal_name(-code)}"
        else:
            how = f"exit code {code}"
        return EnvWorkerError(
            f"{self.name} died ({how}) while {doing}. Every finished episode and checkpoint of "
            "the run is on disk: rerun the same command to resume.")

    def close(self) -> None:
        if self.process.is_alive():
            try:
                self.conn.send(("close", None, None))
            except OSError:
                pass
            self.process.join(timeout=CLOSE_S)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout=CLOSE_S)
        self.conn.close()


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return "unknown"


class _Kind:
    """One kind of env of every worker, as a `BatchEnv`."""

    def __init__(self, workers: list[_Worker], kind: str, action_dim: int):
        self._workers, self.kind = workers, kind
        self.size, self.action_dim = len(workers), action_dim
        self._label = "training" if kind == "train" else "evaluation"

    def reset(self, indices: Sequence[int]) -> list[dm_env.TimeStep]:
        return list(self._call("reset", {i: None for i in indices}).values())

    def step(self, actions: Mapping[int, np.ndarray]) -> dict[int, dm_env.TimeStep]:
        return self._call("step", actions)

    def _call(self, command: str, arguments: Mapping[int, Any]) -> dict[int, Any]:
        doing = f"{'resetting' if command == 'reset' else 'stepping'} its {self._label} env"
        for index, argument in arguments.items():  # every worker starts before any is waited on
            self._workers[index].send(command, self.kind, argument, doing=doing)
        return {index: self._workers[index].receive(doing=doing) for index in arguments}


class EnvWorkers:
    """One worker process per seed pair: worker i builds `factory(train_seeds[i])` and
    `factory(eval_seeds[i])`. A context manager; `close` stops every worker."""

    def __init__(self, factory: Callable[[int], dm_env.Environment], train_seeds: Sequence[int],
                 eval_seeds: Sequence[int]):
        if len(train_seeds) != len(eval_seeds) or not train_seeds:
            raise ValueError(f"one training and one evaluation seed per worker, got {train_seeds}, {eval_seeds}")
        context = multiprocessing.get_context("spawn")
        task = str(getattr(factory, "task", "env"))
        count = len(train_seeds)
        self._workers: list[_Worker] = []
        try:
            for index, seeds in enumerate(zip(train_seeds, eval_seeds)):
                self._workers.append(_Worker(context, factory, dict(zip(KINDS, map(int, seeds))),
                                             index=index, count=count, task=task))
            infos = [worker.receive(doing="building its envs") for worker in self._workers]
        except BaseException:
            self.close()
            raise
        self.info: EnvInfo = infos[0]
        self.train = _Kind(self._workers, "train", self.info.action_dim)
        self.eval = _Kind(self._workers, "eval", self.info.action_dim)

    @property
    def pids(self) -> list[int]:
        return [worker.process.pid for worker in self._workers]

    def close(self) -> None:
        for worker in self._workers:
            worker.close()

    def __enter__(self) -> "EnvWorkers":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---- the same in this process --------------------------------------------------------------
class _SerialKind:
    def __init__(self, envs: list[dm_env.Environment]):
        self.envs, self.size = envs, len(envs)
        self.action_dim = int(envs[0].action_spec().shape[0])

    def reset(self, indices: Iterable[int]) -> list[dm_env.TimeStep]:
        return [self.envs[i].reset() for i in indices]

    def step(self, actions: Mapping[int, np.ndarray]) -> dict[int, dm_env.TimeStep]:
        return {i: self.envs[i].step(action) for i, action in actions.items()}


class SerialEnvs:
    """`EnvWorkers`' interface over envs built and stepped one after another in this process."""

    def __init__(self, factory: Callable[[int], dm_env.Environment], train_seeds: Sequence[int],
                 eval_seeds: Sequence[int]):
        self.train = _SerialKind([factory(int(seed)) for seed in train_seeds])
        self.eval = _SerialKind([factory(int(seed)) for seed in eval_seeds])
        self.info = EnvInfo.of(self.train.envs[0])

    def close(self) -> None:
        for env in self.train.envs + self.eval.envs:
            env.close()

    def __enter__(self) -> "SerialEnvs":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
