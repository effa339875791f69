#!/usr/bin/env bash
# Idempotent setup: a virtualenv in .venv with the CPU build of torch on machines
# without CUDA, then the package in editable mode with its test and docs extras.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=${BYOT_VENV:-.venv}
# the torch floor of pyproject.toml: 2.6 fixes torch.load(weights_only=True) running code
# (CVE-2025-32434); an older torch already in the venv is replaced
TORCH="torch>=2.6,<3"
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV"
fi
# shellcheck disable=SC1091
. "$VENV/bin/activate"
stamp="$VENV/.byot_setup_$(sha1sum pyproject.toml | cut -c1-12)"
if [ -f "$stamp" ]; then exit 0; fi
python -m pip install -q --upgrade pip setuptools wheel
if ! python -c "import sys, torch; sys.exit(tuple(map(int, torch.__version__.split('+')[0].split('.')[:2])) < (2, 6))" 2>/dev/null; then
  if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; then
    python -m pip install -q "$TORCH"            # CUDA build from PyPI
  else
    # CPU build: a local wheel if this machine has one (then its dependencies from the
    # index), else PyTorch's CPU index.
    if python -m pip install -q --no-index --no-deps "$TORCH" 2>/dev/null; then
      python -m pip install -q "torch==$(python -c 'import importlib.metadata as m; print(m.version("torch"))')"
    else
      python -m pip install -q "$TORCH" --index-url https://download.pytorch.org/whl/cpu \
        --extra-index-url https://pypi.org/simple
    fi
  fi
fi
python -m pip install -q -e ".[test,docs]"
touch "$stamp"
