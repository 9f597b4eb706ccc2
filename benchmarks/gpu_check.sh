#!/usr/bin/env bash
# The GPU kit (benchmarks/gpu_check.py) on a bare GPU machine, in one command:
#
#   benchmarks/gpu_check.sh [--steps 20000] [--envs 1 4] [--out FILE] ...   # FILE: $OUT/gpu_check.json
#
# The machine's image has torch but neither MuJoCo nor dm_control, and reaches no registry:
# `benchmarks/gpu_wheels.sh`, run beforehand where pip and apt work, puts their wheels in .whl/
# (and EGL's libraries in .gl/); this script installs them and this project into a folder of
# their own, then runs the kit from outside the source tree, so that the installed package (with
# its tasks and assets) is the one imported. Arguments go to benchmarks/gpu_check.py.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
site="${DREAMING_SITE:-/tmp/dreaming-site}"
python="${PYTHON:-python3}"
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
args=() out=""
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out="$2"; shift 2 ;;
    --out=*) out="${1#--out=}"; shift ;;
    *) args+=("$1"); shift ;;
  esac
done
out="${out:-${OUT:-$caller}/gpu_check.json}"
case "$out" in /*) ;; *) out="$caller/$out" ;; esac
work="$(mktemp -d)"
cd "$work"  # not the repository: its dreaming_cli/ would shadow the installed one
"$python" -c "import torch, mujoco, dm_control, dreaming_cli.tasks; print('torch', torch.__version__, 'cuda', torch.cuda.is_available(), 'mujoco', mujoco.__version__)"
exec "$python" -m benchmarks.gpu_check ${args[@]+"${args[@]}"} --out "$out"
