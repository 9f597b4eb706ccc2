"""Running a sweep's runs: each one a `dreaming train` subprocess (a crash stays in its run), its
output in `<run>/train.log`; on this machine (a pool of workers) or as Ray tasks on a cluster.

Rerunning a sweep skips the runs whose latest checkpoint says finished at ≥ their steps, and
resumes the others (running `dreaming train` again with the same arguments resumes a run).
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import os
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from dreaming_cli.errors import CheckpointError, UserError
from dreaming_cli.sweep.grid import RunSpec

LOG_FILE = "train.log"


@dataclasses.dataclass(frozen=True)
class RunState:
    """What is on disk for a run before the sweep touches it."""

    kind: str
    """'new', 'partial' (a checkpoint short of its steps, or episodes before the first
    checkpoint) or 'finished'."""
    step: int = 0
    episodes: int = 0
    """Episode files on disk when no checkpoint is there yet (a run stopped in its prefill)."""

    def describe(self) -> str:
        if self.kind == "new":
            return "nothing"
        if self.step == 0 and self.episodes:
            return f"partial: {self.episodes} episode{'s' * (self.episodes != 1)}, no checkpoint yet"
        return f"{self.kind} step {self.step}"


@dataclasses.dataclass(frozen=True)
class RunResult:
    spec: RunSpec
    status: str
    """'finished' (ran now), 'skipped' (finished before), 'failed'."""
    exit_code: int | None = None
    seconds: float = 0.0
    error: str = ""


def run_state(spec: RunSpec) -> RunState:
    from dreaming_cli.replay import count_episodes
    from dreaming_cli.training.checkpoint import CheckpointDir, load_checkpoint

    latest = CheckpointDir(spec.logdir / "checkpoints", keep=None).latest()
    if latest is None:  # a rerun keeps the episodes (`Trainer.run_training`)
        episodes = count_episodes(spec.logdir / "episodes")
        return RunState("partial", episodes=episodes) if episodes else RunState("new")
    try:
        counters = load_checkpoint(latest)["counters"]
        step = int(counters.get("step", 0))
        done = bool(counters.get("finished")) and step >= spec.steps
    except (CheckpointError, KeyError, TypeError, ValueError, AttributeError):
        return RunState("partial")  # `dreaming train` says what is wrong with it, in the run's log
    return RunState("finished" if done else "partial", step)


def to_run(runs: Sequence[RunSpec], states: dict[RunSpec, RunState]) -> list[RunSpec]:
    """The runs not yet finished, the partial ones first (closest to a result), else in grid order."""
    todo = [spec for spec in runs if states[spec].kind != "finished"]
    return sorted(todo, key=lambda spec: states[spec].kind != "partial")


# `python -m` puts the current folder first on sys.path. Started from the repository root with a
# non-editable install, the run would then import the checkout's dreaming_cli/, which lacks the
# tasks/ that the install maps into the package (ur5-reach, connector-insert). -P (Python 3.11+)
# leaves the folder out; on 3.10 a one-line bootstrap drops it before running the module.
BOOTSTRAP = ["-c", "import runpy, sys; del sys.path[0]; "
                   "runpy.run_module('dreaming_cli', run_name='__main__', alter_sys=True)"]
_NO_CWD = ["-P", "-m", "dreaming_cli"] if sys.version_info >= (3, 11) else BOOTSTRAP


def cli_command(*args: str) -> list[str]:
    """This interpreter's `python -m dreaming_cli ARGS`, importing the installed package, not a
    dreaming_cli/ folder that happens to be in the current directory."""
    return [sys.executable, *_NO_CWD, *args]


def command(spec: RunSpec) -> list[str]:
    """The subprocess: `dreaming train ...` for this run."""
    return cli_command(*spec.train_args())


THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")


def thread_env(environ: Mapping[str, str], threads: int | None) -> dict[str, str]:
    """The run's environment with torch's intra-op threads set: the count the user exported in
    either variable wins, else `threads` (the sweep's cpus_per_run). Both variables get the same
    value because torch takes MKL_NUM_THREADS over OMP_NUM_THREADS: a user's OMP_NUM_THREADS=2
    beside a default MKL_NUM_THREADS=1 would run one thread."""
    env = dict(environ)
    chosen = next((env[name] for name in THREAD_VARS if env.get(name)), None)
    if chosen is None and threads:
        chosen = str(threads)
    if chosen is not None:
        for name in THREAD_VARS:
            env.setdefault(name, chosen)
    return env


def torch_threads(env: Mapping[str, str]) -> int | None:
    """The intra-op thread count torch will take from `env` (MKL_NUM_THREADS first); None: its default."""
    for name in reversed(THREAD_VARS):
        if env.get(name, "").isdigit():
            return int(env[name])
    return None


def execute(spec: RunSpec, threads: int | None = None) -> tuple[int, float]:
    """Run one training subprocess to its end, its stdout and stderr appended to train.log.
    Returns (exit code, seconds). Called in a worker thread, or inside a Ray task."""
    spec.logdir.mkdir(parents=True, exist_ok=True)
    env = thread_env(os.environ, threads)
    cmd = command(spec)
    started = time.perf_counter()
    with open(spec.logdir / LOG_FILE, "ab") as log:
        log.write(f"\n# {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(cmd)}\n".encode())
        log.flush()
        code = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                              env=env, check=False).returncode
    return code, time.perf_counter() - started


def _result(spec: RunSpec, code: int, seconds: float) -> RunResult:
    return RunResult(spec, "finished" if code == 0 else "failed", code, seconds)


Report = Callable[[RunResult], None]


def run_local(specs: Sequence[RunSpec], *, workers: int, threads: int | None, report: Report) -> list[RunResult]:
    """`workers` runs at a time on this machine. The pool's threads only wait: each run is its
    own process."""
    results = []
    with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(execute, spec, threads): spec for spec in specs}
        for future in concurrent.futures.as_completed(futures):
            spec = futures[future]
            try:
                result = _result(spec, *future.result())
            except OSError as exc:  # the run directory or the log could not be written
                result = RunResult(spec, "failed", None, error=str(exc))
            report(result)
            results.append(result)
    return results


def run_ray(specs: Sequence[RunSpec], *, address: str | None, workers: int | None, cpus: float,
            gpus: float, report: Report, local_cpus: int | None = None) -> list[RunResult]:
    """Each run a Ray task with `cpus` CPUs and `gpus` GPUs on the cluster at `address` (None: a
    local instance started here, with `local_cpus` CPUs, and shut down at the end). At most
    `workers` runs are in flight (None: as many as the cluster's resources admit). Run
    directories must be on a filesystem every node sees."""
    try:
        import ray
    except ImportError:
        raise UserError("--backend ray needs Ray: pip install '.[ray]' in the checkout (or pip install 'ray>=2.9')") from None
    started_here = not ray.is_initialized()
    if started_here:
        # Ray runs its workers at nice 15, and a run's training process inherits it from the task
        # that starts it: beside any busy process at nice 0 (another sweep, a test suite) a smoke
        # run then took 54 s instead of 10. A local instance gets nice 0; a cluster keeps its own.
        local = {"num_cpus": local_cpus, "include_dashboard": False,
                 "_system_config": {"worker_niceness": 0}}
        kwargs = {"address": address} if address else local
        try:
            ray.init(log_to_driver=False, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise UserError(f"Ray could not start or connect ({address or 'local instance'}): {exc}") from None
    if not address:  # a local instance grows no nodes: a run it cannot place would wait forever
        have = ray.cluster_resources()
        for name, need in (("CPU", cpus), ("GPU", gpus)):
            if need > have.get(name, 0):
                if started_here:
                    ray.shutdown()
                raise UserError(f"A run asks for {need} {name}s (the sweep's {name.lower()}s_per_run) but the "
                                f"local Ray instance has {have.get(name, 0):g}")
    remote = ray.remote(num_cpus=cpus, num_gpus=gpus, max_retries=0)(execute)
    threads = max(1, int(cpus)) if cpus else None
    results: list[RunResult] = []
    pending: dict = {}

    def collect(refs) -> None:
        for ref in refs:
            spec = pending.pop(ref)
            try:
                result = _result(spec, *ray.get(ref))
            except ray.exceptions.RayError as exc:  # the worker died, the node went away
                result = RunResult(spec, "failed", None, error=str(exc).splitlines()[0])
            report(result)
            results.append(result)

    try:
        for spec in specs:
            if workers and len(pending) >= workers:
                ready, _ = ray.wait(list(pending), num_returns=1)
                collect(ready)
            pending[remote.remote(spec, threads)] = spec
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            collect(ready)
    finally:
        if started_here:
            ray.shutdown()
    return results


def final_eval(logdir: Path) -> str:
    """The run's final evaluation as 'mean ± std (n ep)', or '—'."""
    from dreaming_cli.analysis.runs import read_run

    try:
        record = read_run(logdir)
    except UserError:
        return "—"
    finals = [e for e in record.evals if e.final] or list(record.evals[-1:])
    if not finals or not finals[-1].returns:
        return "—"
    values = finals[-1].returns
    mean = sum(values) / len(values)
    std = (sum((v - mean) ** 2 for v in values) / len(values)) ** 0.5
    return f"{mean:.1f} ± {std:.1f} ({len(values)} ep)"
