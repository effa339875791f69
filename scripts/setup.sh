#!/usr/bin/env bash
# Idempotent setup: a virtualenv in .venv with the CPU build of torch on machines
# without CUDA, then the package in editable mode with its test extras.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=${BYOT_VENV:-.venv}
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV"
fi
# shellcheck disable=SC1091
. "$VENV/bin/activate"
stamp="$VENV/.byot_setup_$(sha1sum pyproject.toml | cut -c1-12)"
if [ -f "$stamp" ]; then exit 0; fi
python -m pip install -q --upgrade pip setuptools wheel
if ! python -c "import torch" 2>/dev/null; then
  if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; then
    python -m pip install -q "torch>=2.3,<3"            # CUDA build from PyPI
  else
    # CPU build: a local wheel if this machine has one, else PyTorch's CPU index.
    python -m pip install -q --no-index "torch>=2.3,<3" 2>/dev/null \
      || python -m pip install -q "torch>=2.3,<3" --index-url https://download.pytorch.org/whl/cpu
  fi
fi
python -m pip install -q -e ".[test]"
touch "$stamp"
