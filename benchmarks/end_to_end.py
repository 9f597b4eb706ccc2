"""Wall clock of whole `dreaming train` runs, one per `train.envs`, side by side in one run.

    python -m benchmarks.end_to_end [--task cartpole-swingup] [--preset cpu] [--steps 40000] [--envs 1 2]
                                    [--set KEY=VALUE ...] [--device cpu] [--out end_to_end.json]

Each run is a fresh `dreaming train` subprocess in a temporary run directory: its wall clock
includes the start-up (imports, the workers' spawn, a CPU run's cost estimate), the prefill,
the updates, the periodic and the final evaluations. Env steps/s is the run's steps over that.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run_train(*, task: str, preset: str, steps: int, envs: int, device: str, overrides: list[str],
              timeout: float | None = None) -> tuple[int | None, str, dict]:
    """(exit code, or None when it ran past `timeout`; its output; figures)."""
    with tempfile.TemporaryDirectory(prefix="dreaming-e2e-") as tmp:
        run = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "dreaming_cli", "train", task, "--preset", preset, "--steps", str(steps),
               "--device", device, "--logdir", str(run), "--set", f"train.envs={envs}"]
        cmd += [arg for item in overrides for arg in ("--set", item)]
        started = time.perf_counter()
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
            code, out = done.returncode, done.stdout + done.stderr
        except subprocess.TimeoutExpired as exc:
            code, out = None, (exc.stderr or b"").decode(errors="replace")
        wall = time.perf_counter() - started
        figures: dict = {"task": task, "preset": preset, "steps": steps, "envs": envs, "device": device,
                         "overrides": overrides, "wall_s": round(wall, 1)}
        metrics, latest = run / "metrics.jsonl", run / "checkpoints" / "latest.pt"
        if code == 0 and metrics.exists() and latest.exists():
            from dreaming_cli.training.checkpoint import load_checkpoint

            rows = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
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
