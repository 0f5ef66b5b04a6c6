#!/usr/bin/env bash
# Optional: installs the full PyTorch 2.13.0 wheel (with its CUDA dependencies, ~4.7 GB) into
# .deps/pytorch-venv so `erher-learner bench` can time the same DDPG update in Python for a ratio.
# Not needed for training or tests. Idempotent.
set -euo pipefail
case "${1:-}" in -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;; esac
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${ERHER_DEPS:-$repo/.deps}/pytorch-venv"
if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c "import torch" 2>/dev/null; then exit 0; fi
python3 -m venv "$venv"
"$venv/bin/python" -m pip install -q --no-cache-dir torch==2.13.0 numpy
"$venv/bin/python" -c "import torch; print('setup-pytorch-bench: torch', torch.__version__)"
