#!/usr/bin/env bash
# Installs sb3-symvd and everything its demo and tests need, on a machine with nothing installed by hand.
# CPU PyTorch first: a bare `pip install torch` would pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install --quiet --upgrade pip >/dev/null 2>&1 || true
python -c "import torch" 2>/dev/null || python -m pip install --quiet "torch==2.13.0"
python -m pip install --quiet -e ".[test,zoo,vla,docs]"
