"""Does this checkout train exactly as an older commit did? The same short `dreaming train` run
at both, compared value by value: every metrics row (timings aside) and every parameter and
optimizer tensor of the final checkpoint. A study whose seeds come from two commits holds one
learner only if this prints "identical" for each method.

    python -m diagnostics.same_learner 3ea573a --task cup-catch --preset cpu --steps 7000 \\
        --set train.actor_warmup=200 --out /tmp/same_learner

The old commit is installed (without dependencies) into a folder of its own and run through
PYTHONPATH with this environment's torch, mujoco and dm_control, so only the code differs. Both
runs use one thread. Exit status 0 when every method is identical, 1 otherwise.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent


def install_commit(commit: str, where: Path) -> Path:
    """`commit` of this repository installed into where/site; its path for PYTHONPATH."""
    tree, site = where / "tree", where / "site"
    if not (site / "dreaming_cli").is_dir():
        subprocess.run(["git", "clone", "-q", str(REPO), str(tree)], check=True)
        subprocess.run(["git", "-C", str(tree), "checkout", "-q", commit], check=True)
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site),
                        str(tree)], check=True)
    return site


def train(args: list[str], logdir: Path, pythonpath: Path | None) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    done = subprocess.run([sys.executable, "-m", "dreaming_cli", "train", *args, "--set", "train.threads=1",
                           "--logdir", str(logdir)], env=env, capture_output=True, text=True, cwd=logdir.parent)
    if done.returncode != 0:
        raise SystemExit(f"{logdir}: dreaming train failed ({done.returncode}): {done.stderr.strip()[-500:]}")


def metric_rows(run: Path) -> list[dict]:
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    return [{k: v for k, v in row.items() if not k.startswith("perf/")} for row in rows]


def tensors(tree, prefix: str = "") -> dict[str, torch.Tensor]:
    """Every tensor in a nested state dict, by its path."""
    out = {}
    if isinstance(tree, torch.Tensor):
        out[prefix] = tree
    elif isinstance(tree, dict):
        for key, value in tree.items():
            out.update(tensors(value, f"{prefix}/{key}"))
    elif isinstance(tree, (list, tuple)):
        for i, value in enumerate(tree):
            out.update(tensors(value, f"{prefix}[{i}]"))
    return out


def differences(old: Path, new: Path) -> list[str]:
    found = []
    a, b = metric_rows(old), metric_rows(new)
    if len(a) != len(b):
        found.append(f"{len(a)} metrics rows against {len(b)}")
    for i, (ra, rb) in enumerate(zip(a, b)):
        for key in sorted(set(ra) | set(rb)):
            if ra.get(key) != rb.get(key):
                found.append(f"row {i} (step {ra.get('step')}) {key}: {ra.get(key)} against {rb.get(key)}")
    ca = torch.load(old / "checkpoints" / "latest.pt", weights_only=False)
    cb = torch.load(new / "checkpoints" / "latest.pt", weights_only=False)
    for part in ("agent", "optimizers"):
        ta, tb = tensors(ca[part]), tensors(cb[part])
        if set(ta) != set(tb):
            found.append(f"{part}: tensor names differ ({sorted(set(ta) ^ set(tb))[:3]})")
        found += [f"{part}{k}" for k in sorted(set(ta) & set(tb)) if not torch.equal(ta[k], tb[k])]
    if ca["counters"] != cb["counters"]:
        found.append(f"counters {ca['counters']} against {cb['counters']}")
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("commit", help="the older commit to compare against")
    parser.add_argument("--task", default="cup-catch")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--steps", type=int, default=7000)
    parser.add_argument("--methods", nargs="+", default=["dreaming", "dreamer", "dreamer-nce"])
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", type=Path, required=True, help="a folder for the install and the runs")
    opts = parser.parse_args()
    opts.out.mkdir(parents=True, exist_ok=True)
    site = install_commit(opts.commit, opts.out)
    jobs = []
    for method in opts.methods:
        args = [opts.task, "--preset", opts.preset, "--method", method, "--steps", str(opts.steps), "--seed", "0"]
        for override in opts.overrides:
            args += ["--set", override]
        for side, path in (("old", site), ("new", None)):
            jobs.append((method, side, args, opts.out / f"{method}-{side}", path))
    with ThreadPoolExecutor(max_workers=2) as pool:  # one thread per run, two at a time
        list(pool.map(lambda job: train(job[2], job[3], job[4]) if not (job[3] / "metrics.jsonl").exists()
                      or not (job[3] / "checkpoints" / "latest.pt").exists() else None, jobs))
    same = True
    for method in opts.methods:
        old, new = opts.out / f"{method}-old", opts.out / f"{method}-new"
        found = differences(old, new)
        rows = metric_rows(new)
        values = sum(len(r) for r in rows)
        updates = int(max(r.get("train/updates", 0) for r in rows))
        ckpt = torch.load(new / "checkpoints" / "latest.pt", weights_only=False)
        count = len(tensors(ckpt["agent"])) + len(tensors(ckpt["optimizers"]))
        verdict = "identical" if not found else f"DIFFERENT ({len(found)}): " + "; ".join(found[:5])
        print(f"{method}: {len(rows)} metrics rows ({values} values), {updates} updates, "
              f"{count} parameter and optimizer tensors: {verdict}")
        same &= not found
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
