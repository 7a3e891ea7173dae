#!/usr/bin/env bash
# One short device check for a machine with a CUDA GPU (run from the repository root after
# `make setup TORCH="torch==2.13.0"` there): the CUDA tests, then the simulator benchmark on the GPU.
set -euo pipefail
.venv/bin/python -c "import torch; print(torch.__version__, torch.cuda.is_available(), torch.cuda.get_device_name(0))"
.venv/bin/pytest -q tests/test_cuda.py tests/test_env.py
.venv/bin/dualcl bench sim --device cuda --envs 1024 4096 16384 --compile --loop-envs 4 --steps 200 --json "${OUT:-runs}/gpu-sim-bench.json"
