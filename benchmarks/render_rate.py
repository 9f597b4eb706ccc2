"""Env steps/s of the task's env alone, physics and rendering, random actions: the ceiling that
collection puts on end-to-end training (no agent, no updates).

    python -m benchmarks.render_rate [--task cup-catch] [--preset paper] [--agent-steps 500] [--device cuda]

The env is the training pipeline's (`env_from_config`: action repeat, the render size of the
method, the task's camera); `--device cuda:N` renders on GPU N's EGL device as training does.
Prints one JSON line: env steps/s (action repeat included), the renderer, and its backend.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np


def render_rate(task: str, *, preset: str, agent_steps: int, device: str, seed: int = 0) -> dict:
    from dreaming_cli.config import build_config
    from dreaming_cli.envs import gl

    gl.select_gl_backend()
    if device.startswith("cuda"):
        gl.follow_cuda_device(int(device.partition(":")[2] or 0))
    from dreaming_cli.parts import env_from_config
    from dreaming_cli.provenance import gl_renderer

    renderer = gl_renderer()  # before the env's own context, as `dreaming train` records it
    cfg = build_config(preset, {}, task=task)
    env = env_from_config(cfg, seed=seed)
    spec, rng = env.action_spec(), np.random.default_rng(seed)
    env.reset()
    started, done = time.perf_counter(), 0
    while done < agent_steps:
        time_step = env.step(rng.uniform(-1, 1, spec.shape).astype(np.float32))  # the pipeline acts in [-1, 1]
        done += 1
        if time_step.last():
            env.reset()
    seconds = time.perf_counter() - started
    env.close()
    return {"task": task, "preset": preset, "agent_steps": agent_steps, "action_repeat": cfg.env.action_repeat,
            "render_size": cfg.render_size, "seconds": round(seconds, 2),
            "env_steps_per_s": round(agent_steps * cfg.env.action_repeat / seconds, 1),
            "renderer": renderer.get("renderer"), "backend": renderer.get("backend")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="cup-catch")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--agent-steps", type=int, default=500)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    print(json.dumps(render_rate(args.task, preset=args.preset, agent_steps=args.agent_steps, device=args.device)))


if __name__ == "__main__":
    main()
