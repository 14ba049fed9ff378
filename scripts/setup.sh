#!/usr/bin/env bash
# Idempotent set-up: system GL libraries for offscreen rendering, a virtualenv in .venv,
# the right torch build, and priorzoo with its test extras. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

# MuJoCo renders offscreen through EGL (Mesa on a CPU); osmesa is the fallback.
need_apt=()
for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq && $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}"
fi

[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip

# torch is chosen here, not by pip's resolver, so the install never silently pulls a
# multi-GB CUDA build onto a CPU machine. Override with TORCH_INSTALL="<pip args>".
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  if [ -n "${TORCH_INSTALL:-}" ]; then
    .venv/bin/pip install -q $TORCH_INSTALL
  elif command -v nvidia-smi >/dev/null 2>&1; then
    .venv/bin/pip install -q "torch>=2.4"            # PyPI's default Linux wheel is the CUDA build
  else
    .venv/bin/pip install -q "torch==2.13.0"         # the CPU build on our machines (see README)
  fi
fi
.venv/bin/pip install -q -e ".[test]"
.venv/bin/python -c "import torch, metaworld, priorzoo; print('priorzoo ready: torch', torch.__version__, '| cuda', torch.cuda.is_available())"
