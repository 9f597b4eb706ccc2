#!/usr/bin/env bash
# The GPU kit (benchmarks/gpu_check.py) on a bare GPU machine, in one command of at most 5 minutes:
#
#   bash benchmarks/gpu_check.sh [--budget S] [--envs 4 1] [--out FILE] ...   # FILE: $OUT/gpu_check.json
#
# 1. The preflight's torch part (benchmarks/preflight.py), before anything is installed, under a
#    30 s timeout: no CUDA, a GPU matmul or cuDNN that fails -> one line, exit status 1.
# 2. The machine's image has torch but neither MuJoCo nor dm_control, and reaches no registry:
#    `benchmarks/gpu_wheels.sh`, run beforehand where pip and apt work, puts their wheels in .whl/
#    (and EGL's libraries in .gl/); they and this project are installed into a folder of their own.
# 3. The kit, from outside the source tree (so that the installed package, with its tasks and
#    assets, is the one imported): its whole preflight (imports, the renderer) and its stages,
#    within what is left of the 5 minutes (--budget). Other arguments go to benchmarks/gpu_check.py.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
site="${DREAMING_SITE:-/tmp/dreaming-site}"
python="${PYTHON:-python3}"
device="${DEVICE:-cuda}"
total=290  # seconds for everything this script does
code=0
timeout 30 "$python" "$repo/benchmarks/preflight.py" --part torch --device "$device" || code=$?
if [ "$code" -eq 124 ]; then
  echo "gpu_check: preflight failed: its torch part took over 30 s" >&2
fi
if [ "$code" -ne 0 ]; then exit 1; fi
if [ -d "$repo/.gl" ]; then  # EGL's loader libraries, where the image lacks them
  for f in "$repo"/.gl/*.deb; do dpkg -x "$f" /; done
  ldconfig
fi
if [ -d "$repo/.whl" ]; then
  "$python" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$site" "$repo"/.whl/*.whl
fi
"$python" -m pip install -q --no-index --no-deps --no-build-isolation --no-compile --no-cache-dir --upgrade \
  --target "$site" "$repo"
export PYTHONPATH="$site:$repo${PYTHONPATH:+:$PYTHONPATH}" MUJOCO_GL="${MUJOCO_GL:-egl}" PYTHONUNBUFFERED=1
vendor=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json  # where the lent machines keep it
if [ -z "${__EGL_VENDOR_LIBRARY_FILENAMES:-}" ] && [ -f "$vendor" ]; then
  export __EGL_VENDOR_LIBRARY_FILENAMES="$vendor"  # glvnd finds the NVIDIA driver's EGL
fi
# --out as the caller meant it: relative to where they are, by default $OUT/gpu_check.json (the
# device tool's folder that comes back) or ./gpu_check.json; the kit runs in a folder of its own.
caller="$PWD"
args=() out="" budget=""
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out="$2"; shift 2 ;;
    --out=*) out="${1#--out=}"; shift ;;
    --budget) budget="$2"; shift 2 ;;
    --budget=*) budget="${1#--budget=}"; shift ;;
    *) args+=("$1"); shift ;;
  esac
done
out="${out:-${OUT:-$caller}/gpu_check.json}"
case "$out" in /*) ;; *) out="$caller/$out" ;; esac
budget="${budget:-$((total - SECONDS))}"
work="$(mktemp -d)"
cd "$work"  # not the repository: its dreaming_cli/ would shadow the installed one
exec "$python" -m benchmarks.gpu_check --device "$device" --budget "$budget" ${args[@]+"${args[@]}"} --out "$out"
