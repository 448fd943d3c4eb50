"""Reward scoring throughput: through the shared service against in-process, batched against one
frame per call (the authors' later code scores one frame per env step).

Printed side by side in one run, for each model: frames/s at batch 1, 8, 64, 256
- `service`: RewardClient -> named Ray actor (the path training uses),
- `direct`: the same RewardModel called in this process,
- `1/call`: the service called once per frame, the same number of frames,
plus the model's FLOPs per frame (torch's FlopCounterMode). Ratios are what carry across
machines. On a CPU the model is compute-bound, so batching gains little for a real model; what the
CPU run shows is the service's own cost (service / direct) and, with the stub, the per-call cost.

    python benchmarks/reward_service.py [--models stub tiny] [--frames 512] [--size 64]
    python benchmarks/reward_service.py --models sd21-random --device cuda --size 512   # on a GPU

`sd21-random` is the Stable Diffusion 2.1 base architecture (UNet 866M, VAE, OpenCLIP-H text
encoder dims) with random weights, fp16 on a GPU: the paper's compute without its weights.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def _parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--models", nargs="+", default=["stub", "tiny"],
                   help="stub, tiny (the local profile's tiny SD), sd21-random")
    p.add_argument("--batches", type=int, nargs="+", default=[1, 8, 64, 256])
    p.add_argument("--frames", type=int, default=512, help="frames scored per cell")
    p.add_argument("--size", type=int, default=64, help="frame side in pixels")
    p.add_argument("--rounds", type=int, default=3, help="alternating rounds per cell (best kept)")
    p.add_argument("--device", default="auto")
    p.add_argument("--threads", type=int, default=1, help="torch threads (1: one core)")
    p.add_argument("--out", default=None, help="also write the table as markdown here")
    return p.parse_args()


def spec_for(name: str, device: str, tmp: str):
    from tadpol.rewards import RewardSpec

    if name == "stub":
        return RewardSpec(family="stub", prompt="a stick figure walking", profile="local")
    if name == "tiny":
        return RewardSpec(family="tadpol", prompt="a stick figure walking", profile="local",
                          device=device)
    if name == "sd21-random":
        from tadpol.rewards.architectures import write_sd21_base_random

        folder = write_sd21_base_random(os.path.join(tmp, "sd21-random"))
        return RewardSpec(family="tadpol", prompt="a stick figure walking", model=str(folder),
                          device=device)
    raise SystemExit(f"unknown model {name!r}; choose stub, tiny or sd21-random")


def flops_per_frame(model, frames) -> float:
    """FLOPs of scoring one frame (counted on a batch of 2, divided by 2)."""
    try:
        from torch.utils.flop_counter import FlopCounterMode
    except ImportError:
        return float("nan")
    with FlopCounterMode(display=False) as counter:
        model.score(frames[:2], np.zeros(2, np.int64), np.arange(2))
    return counter.get_total_flops() / 2


def rate(fn, frames, batch: int) -> float:
    n = len(frames)
    ids, steps = np.zeros(n, np.int64), np.arange(n)
    fn(frames[:batch], ids[:batch], steps[:batch])  # warm-up (prompt cache, allocations)
    start = time.perf_counter()
    for i in range(0, n, batch):
        fn(frames[i:i + batch], ids[i:i + batch], steps[i:i + batch])
    return n / (time.perf_counter() - start)


def main() -> int:
    args = _parse()
    import tempfile

    import torch

    torch.set_num_threads(args.threads)
    import ray

    from tadpol.service import RewardClient, shutdown_services

    ray.init(include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"OMP_NUM_THREADS": str(args.threads)}})
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (args.frames, args.size, args.size, 3), dtype=np.uint8)
    lines = ["| model | batch | service frames/s | direct frames/s | service / direct | "
             "1 frame per call | batched / 1-per-call |", "|---|---|---|---|---|---|---|"]
    tmp = tempfile.mkdtemp()
    for name in args.models:
        spec = spec_for(name, args.device, tmp)
        served = RewardClient(spec, request_rows=max(args.batches))
        direct = RewardClient(spec, use_service=False)
        flops = flops_per_frame(direct.local_model, frames) if name != "stub" else 0.0
        one = rate(served.score, frames[: min(len(frames), 128)], 1)
        print(f"{name}: {flops / 1e9:.3f} GFLOP/frame, one frame per service call "
              f"{one:.1f} frames/s", flush=True)
        for batch in args.batches:
            # Alternate the two paths and keep each one's best round: on a shared 2-core machine
            # a neighbour's burst then slows one round, not one side of the comparison.
            s = d = 0.0
            for _ in range(args.rounds):
                s = max(s, rate(served.score, frames, batch))
                d = max(d, rate(direct.score, frames, batch))
            print(f"  batch {batch:4d}: service {s:9.1f}  direct {d:9.1f}  service/direct "
                  f"{s / d:5.2f}  batched/1-per-call {s / one:6.1f}x", flush=True)
            lines.append(f"| {name} | {batch} | {s:.1f} | {d:.1f} | {s / d:.2f} | {one:.1f} | "
                         f"{s / one:.1f}x |")
        stats = served.service_stats()[0]
        print(f"  service: mean batch {stats['mean_batch']:.1f} rows, busy "
              f"{stats['frames_per_s_busy']:.1f} frames/s while computing", flush=True)
        if torch.cuda.is_available() and name != "stub":
            peak = matmul_peak_tflops()
            achieved = flops * max(s, d) / 1e12
            print(f"  GPU: {achieved:.1f} TFLOP/s achieved, matmul peak {peak:.1f} TFLOP/s "
                  f"({100 * achieved / peak:.0f}%)", flush=True)
    shutdown_services()
    ray.shutdown()
    table = "\n".join(lines)
    print("\n" + table)
    if args.out:
        from tadpol.io import write_text

        write_text(args.out, f"command: {' '.join(sys.argv)}\n\ntorch threads: {args.threads}, "
                   f"{args.size}x{args.size} frames, {args.frames} per cell\n\n{table}\n")
    return 0


def matmul_peak_tflops(n: int = 8192) -> float:
    """The card's measured fp16 matmul rate: the ceiling a UNet's share is measured against."""
    import torch

    a = torch.randn(n, n, device="cuda", dtype=torch.float16)
    b = torch.randn(n, n, device="cuda", dtype=torch.float16)
    for _ in range(3):
        a @ b
    torch.cuda.synchronize()
    start = time.perf_counter()
    reps = 20
    for _ in range(reps):
        a @ b
    torch.cuda.synchronize()
    return 2 * n ** 3 * reps / (time.perf_counter() - start) / 1e12


if __name__ == "__main__":
    sys.exit(main())
