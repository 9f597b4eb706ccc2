"""The GPU kit's dry run on the CPU (`python -m benchmarks.gpu_check --device cpu --tiny`): every
stage runs at the smoke preset's sizes and lands in one JSON, so the kit works on the first lent
GPU machine without a rehearsal there."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[1]


def test_the_kit_runs_every_stage_on_the_cpu_at_tiny_sizes(tmp_path):
    """One thread, as every process of the suite: the compile stage then finds the compile test's
    kernels in inductor's cache (at two threads it built its own: 54 s of this test's 100 s on a
    slow 2-core EPYC)."""
    out = tmp_path / "gpu_check.json"
    done = subprocess.run([sys.executable, "-m", "benchmarks.gpu_check", "--device", "cpu", "--tiny", "--threads", "1",
                           "--methods", "dreaming", "--envs", "2", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    result = json.loads(out.read_text())
    stages = {r["stage"]: r for r in result["stages"]}
    assert list(stages) == ["nvidia-smi", "cuda tests", "update dreaming float32", "update dreaming bf16",
                            "update dreaming compile", "end to end, envs=2"]
    assert stages["nvidia-smi"]["status"] in ("ok", "skipped: nvidia-smi not found")
    # No CUDA here: the CUDA tests are collected and every one is skipped.
    assert stages["cuda tests"]["status"] == "ok" and stages["cuda tests"]["skipped"] >= 6
    assert "passed" not in stages["cuda tests"] and "failed" not in stages["cuda tests"]
    for name in ("float32", "bf16", "compile"):
        update = stages[f"update dreaming {name}"]
        assert update["status"] == "ok" and update["update_s"] > 0 and (update["batch"], update["length"]) == (4, 8)
    # One end-to-end run (two envs, the kit's parallel path; one env is the rest of the suite's).
    run = stages["end to end, envs=2"]
    assert run["status"] == "ok" and run["steps"] == 400 and run["env_steps_per_s"] > 0, run
    assert run["update_s"] > 0 and run["final_eval"] is not None
    assert (run["updates"], run["episodes"]) == (6, 4)  # phases at 200, 300, 400
    assert result["machine"]["threads"] == 1
    assert result["machine"]["cpu"]["cores"] >= 1 and result["machine"]["matmul_gflops"] > 0
    assert "goal" not in result  # the 300 env steps/s goal is for a GPU at the paper config
    assert "GPU kit" in done.stdout and f"wrote {out}" in done.stdout


def test_an_update_stage_reads_its_result_past_warnings_on_stderr():
    """On a GPU inductor warns on stderr (TF32) after update_speed's JSON line on stdout; the kit
    joins the two, so the result is the last JSON line, not the last line."""
    from benchmarks.gpu_check import last_json_line, stage

    out = ('{"update_s": 0.5}\n'
           "/torch/_inductor/compile_fx.py:236: UserWarning: TensorFloat32 tensor cores are available but not enabled\n"
           "  warnings.warn(\n")
    assert last_json_line(out) == {"update_s": 0.5}
    assert last_json_line("Traceback ...\n{broken\n") is None
    failed = stage("update dreaming float32", "no JSON result", "{broken\n", 1.0)
    assert failed["status"] == "failed (no JSON result)" and failed["output_tail"] == "{broken\n"
