"""Wall clock of whole `dreaming train` runs, one per `train.envs`, side by side in one run.

    python -m benchmarks.end_to_end [--task cartpole-swingup] [--preset cpu] [--steps 40000] [--envs 1 2]
                                    [--set KEY=VALUE ...] [--device cpu] [--out end_to_end.json]

Each run is a fresh `dreaming train` subprocess in a temporary run directory: its wall clock
includes the start-up (imports, the workers' spawn, a CPU run's cost estimate), the prefill,
the updates, the periodic and the final evaluations. Env steps/s is the run's steps over that.
The steady rate (`steady_env_steps_per_s`) is the run's own: env steps over seconds between its
per-episode rows after the prefill (`perf/elapsed_s`), start-up, prefill and final evaluation
left out; it is read from the rows written so far even when the run is stopped by its timeout.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run_command(cmd: list[str], *, timeout: float | None) -> tuple[int | None, str, float]:
    """(exit code, or None when it ran past `timeout`; stdout + stderr; seconds). The command runs
    in a session of its own, and a timeout kills all of it (a run's env workers too)."""
    started = time.perf_counter()
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          start_new_session=True) as proc:
        try:
            out, _ = proc.communicate(timeout=timeout)
            code = proc.returncode
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate()
            code = None
    return code, out or "", time.perf_counter() - started


def read_rows(path: Path) -> list[dict]:
    """A metrics.jsonl's rows; a line torn by a kill is left out."""
    rows = []
    for line in path.read_text().splitlines() if path.exists() else []:
        try:
            rows.append(json.loads(line))
        except ValueError:
            continue
    return rows


ROUND_S = 0.25
"""Rows written within this many seconds of each other are one round's (`train.envs` > 1 ends
its episodes together): a steady interval starts after the last of them."""


def steady_rate(rows: list[dict], prefill: int) -> dict | None:
    """Env steps/s between the episode rows after the prefill: from the end of the first round
    that ends past the prefill (its updates include the first phase's) to the last row before
    the final evaluation. None with fewer than two such rounds."""
    rows = [r for r in rows if "perf/elapsed_s" in r and "final" not in r]
    after = [r for r in rows if r["step"] > prefill]
    if not after:
        return None
    start = after[0]["perf/elapsed_s"]
    anchor = max((r for r in after if r["perf/elapsed_s"] - start < ROUND_S), key=lambda r: r["step"])
    last = after[-1]
    seconds = last["perf/elapsed_s"] - anchor["perf/elapsed_s"]
    if last["step"] <= anchor["step"] or seconds <= 0:
        return None
    return {"steady_env_steps_per_s": round((last["step"] - anchor["step"]) / seconds, 1),
            "steady_from_step": anchor["step"], "steady_to_step": last["step"], "steady_s": round(seconds, 1)}


def run_train(*, task: str, preset: str, steps: int, envs: int, device: str, overrides: list[str],
              timeout: float | None = None) -> tuple[int | None, str, dict]:
    """(exit code, or None when it ran past `timeout`; its output; figures: those of a finished
    run, or the steady rate of the rows a stopped one wrote)."""
    from dreaming_cli.config import build_config, parse_overrides

    prefill = build_config(preset, parse_overrides(overrides)).train.prefill
    with tempfile.TemporaryDirectory(prefix="dreaming-e2e-") as tmp:
        run = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "dreaming_cli", "train", task, "--preset", preset, "--steps", str(steps),
               "--device", device, "--logdir", str(run), "--set", f"train.envs={envs}"]
        cmd += [arg for item in overrides for arg in ("--set", item)]
        code, out, wall = run_command(cmd, timeout=timeout)
        figures: dict = {"task": task, "preset": preset, "steps": steps, "envs": envs, "device": device,
                         "overrides": overrides, "wall_s": round(wall, 1), "prefill": prefill}
        metrics, latest = run / "metrics.jsonl", run / "checkpoints" / "latest.pt"
        rows = read_rows(metrics)
        figures.update(steady_rate(rows, prefill) or {"steady_env_steps_per_s": None})
        if code == 0 and rows and latest.exists():
            from dreaming_cli.training.checkpoint import load_checkpoint

            update_s = [r["perf/update_s"] for r in rows if r.get("perf/update_s") is not None]
            counters = load_checkpoint(latest)["counters"]
            figures.update(
                env_steps_per_s=round(steps / wall, 1), updates=counters["updates"],
                episodes=counters["episodes"],
                update_s=round(statistics.mean(update_s), 4) if update_s else None,
                final_eval=rows[-1].get("eval/return"))
    return code, out, figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="cartpole-swingup")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--steps", type=int, default=40_000)
    parser.add_argument("--envs", type=int, nargs="*", default=[1, 2])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", type=Path, default=Path("end_to_end.json"))
    args = parser.parse_args()
    from benchmarks import machine

    results = {"machine": machine.describe(threads=1), "runs": []}
    print(machine.header(results["machine"]), flush=True)
    for envs in args.envs:
        code, out, figures = run_train(task=args.task, preset=args.preset, steps=args.steps, envs=envs,
                                       device=args.device, overrides=args.set)
        if code != 0:
            sys.exit(f"train.envs={envs} failed (exit {code}):\n{out[-3000:]}")
        results["runs"].append(figures)
        print(json.dumps(figures), flush=True)
    first = results["runs"][0]["wall_s"]
    for r in results["runs"]:
        print(f"train.envs={r['envs']}: {r['wall_s']:.0f} s, {r['env_steps_per_s']:.1f} env steps/s, "
              f"{first / r['wall_s']:.2f}× the first", flush=True)
    results["machine"]["load_end"] = machine.load()
    args.out.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
