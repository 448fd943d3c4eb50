#!/usr/bin/env bash
# The reward benchmark's GPU rows on a CUDA machine: the Stable Diffusion 2.1 base architecture
# with random weights, fp16, at 256^2 and 512^2: frames/s batched against one frame per call, and
# the UNet's share of the measured matmul peak.
#
# Needs: an NVIDIA GPU with CUDA, Python 3.12 with a CUDA build of PyTorch, transformers, numpy
# and pandas. No network is needed there: `python benchmarks/gpu_wheels.py` (on a machine with
# package access) downloads the other wheels (diffusers, gymnasium, MuJoCo) into .wheels/; with
# that folder in the repository's root, this installs them into a private folder. Ray is not
# among them, so these are the in-process rows (`--direct-only`), where one frame per call is an
# unpadded max_batch-1 backbone, the authors' pattern. The tables go to $OUT (default results/gpu/).
set -euo pipefail
cd "$(dirname "$0")/.."
site=/tmp/tadpol-site
python3 -m pip install --quiet --no-index --no-deps --target "$site" .wheels/*.whl
export PYTHONPATH="$site:$PWD" MUJOCO_GL=egl
out="${OUT:-results/gpu}"
mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.sm --format=csv | tee "$out/gpu.csv"
python3 -c "import torch, diffusers, transformers; print('torch', torch.__version__, 'diffusers', diffusers.__version__, 'transformers', transformers.__version__)"
timeout 420 python3 benchmarks/reward_service.py --direct-only --models sd21-random --device cuda \
    --size 256 512 --batches 1 8 32 64 --frames 128 --rounds 2 --max-calls 8 \
    --out "$out/bench_reward_service_gpu.md"
