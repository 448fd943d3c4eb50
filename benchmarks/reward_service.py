"""Reward scoring throughput: through the shared service against in-process, batched against one
frame per call (the authors' later code scores one frame per env step).

Printed side by side in one run, for each model: frames/s at batch 1, 8, 64, 256
- `service`: RewardClient -> named Ray actor (the path training uses),
- `direct`: the same RewardModel called in this process,
- `1/call`: the service called once per frame (the chunk's first two frames, scaled),
plus the model's FLOPs per frame (torch's FlopCounterMode). The service and direct paths are
called in turn, call by call, on the same chunks, and rates come from median call times
(`paired_call_times`). Beside them: the service's own cost per call (the caller's wait minus the
actor's compute), and two noise floors paired the same way, the direct path against itself and
against the same model in a bare actor (what a second process alone costs on this machine), so a
ratio can be read against what the machine does without any service. All of it is repeated
with fresh service actors (`--processes`, 3): on a virtual machine with shared cores a process
keeps its speed for its whole life, so one actor is one draw, and the table gives the median and
range over draws. Ratios are what carry across machines. On a CPU the model is compute-bound, so
batching gains little for a real model; what the CPU run shows is the service's own cost
(service / direct) and, with the stub, the per-call cost.

    python benchmarks/reward_service.py [--models stub tiny] [--frames 512] [--size 64]
    python benchmarks/reward_service.py --models sd21-random --device cuda --size 512 --processes 1  # GPU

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
    p.add_argument("--size", type=int, nargs="+", default=[64], help="frame sides in pixels")
    p.add_argument("--direct-only", action="store_true",
                   help="no Ray: the in-process model batched against one frame per call, and the "
                        "UNet's share of the matmul peak (for a GPU machine without Ray)")
    p.add_argument("--rounds", type=int, default=3, help="passes over the frames per cell")
    p.add_argument("--processes", type=int, default=3,
                   help="fresh service actors per model (each a draw of the VM's process speed)")
    p.add_argument("--max-calls", type=int, default=32,
                   help="calls per path and pass at most (bounds the batch-1 cells)")
    p.add_argument("--device", default="auto")
    p.add_argument("--threads", type=int, default=1, help="torch threads (1: one core)")
    p.add_argument("--out", default=None, help="also write the table as markdown here")
    return p.parse_args()


def spec_for(name: str, device: str, tmp: str, size: int):
    from tadpol.rewards import RewardSpec

    if name == "stub":
        return RewardSpec(family="stub", prompt="a stick figure walking", profile="local")
    if name == "tiny":
        return RewardSpec(family="tadpol", prompt="a stick figure walking", profile="local",
                          device=device)
    if name == "sd21-random":
        from tadpol.rewards.architectures import write_sd21_base_random

        # Written once per run (a second call finds it); scored at the frames' size, so 256^2
        # frames are 256^2 of compute, not 512^2 after an upsampling.
        folder = write_sd21_base_random(os.path.join(tmp, "sd21-random"))
        return RewardSpec(family="tadpol", prompt="a stick figure walking", model=str(folder),
                          device=device, resolution=size)
    raise SystemExit(f"unknown model {name!r}; choose stub, tiny or sd21-random")


def flops_per_frame(model, frames) -> float:
    """FLOPs of scoring one frame, counted on one full fixed-shape batch (`at_fixed_batch` pads
    every call to the backbone's max_batch rows, so counting two frames would count 32)."""
    try:
        from torch.utils.flop_counter import FlopCounterMode
    except ImportError:
        return float("nan")
    rows = getattr(model.backbone, "max_batch", 2)
    batch = frames[np.arange(rows) % len(frames)]
    with FlopCounterMode(display=False) as counter:
        model.score(batch, np.zeros(rows, np.int64), np.arange(rows))
    return counter.get_total_flops() / rows


def model_flops(name: str, size: int, model, frames, notes: list) -> float:
    """The FLOPs per frame scored (0 for the stub, which has no network), printed and noted."""
    if name == "stub":
        return 0.0
    flops = flops_per_frame(model, frames)
    notes.append(f"{name} at {size}x{size}: {flops / 1e9:.3g} GFLOP per frame scored "
                 f"(torch's FlopCounterMode)")
    print(notes[-1], flush=True)
    return flops


def warm_up(paths: dict, frames, batch: int) -> None:
    """One call of each path (prompt cache, allocations), untimed."""
    ids, steps = np.zeros(batch, np.int64), np.arange(batch)
    for fn in paths.values():
        fn(frames[:batch], ids, steps)


def paired_call_times(paths: dict, frames, batch: int, rounds: int, max_calls: int) -> dict:
    """Seconds per call of each path, the paths called in turn on the same chunk of frames.

    A path is `fn(frames, episode_ids, steps)`; it is timed by the wall clock around the call,
    unless it returns a float: the seconds it measured itself (the bare actor's compute).
    Why in turn, call by call, and medians: this shared 2-core machine has bursts lasting
    seconds (one batch-64 call of the tiny model ranges 100-220 ms). Timing each path in rounds
    of consecutive calls lets a burst land on one side of the comparison; alternating every call
    (the order rotated, so neither side always goes first) exposes both to the same conditions,
    and the median drops the calls a burst hit.
    """
    n = min(len(frames), batch * max_calls)
    ids, steps = np.zeros(n, np.int64), np.arange(n)
    names = list(paths)
    seconds = {name: [] for name in names}
    calls = 0
    for _ in range(rounds):
        for i in range(0, n, batch):
            order = names[calls % len(names):] + names[:calls % len(names)]
            calls += 1
            for name in order:
                start = time.perf_counter()
                own = paths[name](frames[i:i + batch], ids[i:i + batch], steps[i:i + batch])
                wall = time.perf_counter() - start
                seconds[name].append(own if isinstance(own, float) else wall)
    return {name: np.asarray(t) for name, t in seconds.items()}


class BareActor:
    """The direct path in another process: the same model, called on frames the actor already
    holds, timed inside. Paired with the driver's direct path it measures what running in a
    second process alone does to the compute (on a virtual machine with shared cores two identical
    processes can differ in speed for their whole life: the report's noise-floor lines measure it),
    which no service can do better than."""

    def __init__(self, spec_dict: dict, frames, threads: int):
        import torch

        from tadpol.rewards import RewardSpec
        from tadpol.service import RewardClient

        torch.set_num_threads(threads)
        self.client = RewardClient(RewardSpec.from_dict(spec_dict), use_service=False)
        self.frames = frames

    def time_score(self, rows: int, offset: int) -> float:
        ids, steps = np.zeros(rows, np.int64), np.arange(offset, offset + rows)
        start = time.perf_counter()
        self.client.score(self.frames[offset:offset + rows], ids, steps)
        return time.perf_counter() - start


def compare(times_a, times_b) -> tuple[float, float, float]:
    """a's rate over b's (ratio of median call times), and the per-pair ratios' quartiles."""
    pair = times_b / times_a
    return (float(np.median(times_b) / np.median(times_a)), float(np.percentile(pair, 25)),
            float(np.percentile(pair, 75)))


def one_frame_per_call(score):
    """A path scoring a chunk the authors' way, one frame per call: timed on the chunk's first
    two frames (a model padded to a fixed batch makes each call cost a batch) and scaled to what
    the whole chunk would take."""

    def path(chunk, episode_ids, steps) -> float:
        rows = min(len(chunk), 2)
        start = time.perf_counter()
        for j in range(rows):
            score(chunk[j:j + 1], episode_ids[j:j + 1], steps[j:j + 1])
        return (time.perf_counter() - start) / rows * len(chunk)

    return path


def measure_cell(served, direct, frames, batch: int, args) -> dict:
    """One table cell: the service batched, the direct path, and the service one frame per
    call, paired call by call (`paired_call_times`) on the same chunks."""
    own_seconds = []

    def busy_s() -> float:
        return served.service_stats()[0]["busy_s"]

    def service(chunk, episode_ids, steps) -> float:
        # Timed here so the two stats calls around it stay outside: the service's own cost is
        # the caller's wait minus the actor's compute (forward + finish, `busy_s`), i.e.
        # messaging, queueing and checks.
        before = busy_s()
        start = time.perf_counter()
        served.score(chunk, episode_ids, steps)
        wall = time.perf_counter() - start
        own_seconds.append(wall - (busy_s() - before))
        return wall

    paths = {"service": service, "direct": direct.score, "one": one_frame_per_call(served.score)}
    warm_up(paths, frames, batch)
    own_seconds.clear()
    times = paired_call_times(paths, frames, batch, args.rounds, args.max_calls)
    rates = {name: batch / float(np.median(t)) for name, t in times.items()}
    return {**rates, "ratio": compare(times["service"], times["direct"]),
            "pairs": len(times["service"]), "own_ms": 1000 * float(np.median(own_seconds))}


def noise_floors(spec, direct, frames, batch: int, args) -> dict:
    """What the machine alone does to a ratio, paired the same way as the table's cells: the
    direct path against itself (same process), and against the same model in a fresh bare actor.
    Returns each floor's ratio."""
    import ray

    times = paired_call_times({"a": direct.score, "b": direct.score}, frames, batch,
                              args.rounds, args.max_calls)
    floors = {"same process": compare(times["a"], times["b"])[0]}
    bare = ray.remote(num_cpus=0)(BareActor).remote(spec.to_dict(), frames, args.threads)

    def bare_path(chunk, episode_ids, steps) -> float:
        # paired_call_times numbers the steps from 0 over its frames: steps[0] is the offset.
        return ray.get(bare.time_score.remote(len(chunk), int(steps[0])))

    paths = {"bare actor": bare_path, "direct": direct.score}
    warm_up(paths, frames, batch)
    times = paired_call_times(paths, frames, batch, args.rounds, args.max_calls)
    ray.kill(bare)
    floors["bare actor"] = compare(times["bare actor"], times["direct"])[0]
    return floors


def spread(values, digits: int = 2) -> str:
    """Per-process values, as the table shows them: '0.91 (0.87-0.96)', median and range."""
    values = np.asarray(values, dtype=float)
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return (f"{np.median(values):.{digits}f} "
            f"({values.min():.{digits}f}-{values.max():.{digits}f})")


def unet_share(model, peak_tflops: float | None) -> str:
    """The model's UNet alone, at its backbone's fixed batch and its resolution: FLOPs per frame,
    frames/s and the fraction of the matmul peak it reaches (the GPU target is on the
    UNet, not on the VAE and the bookkeeping around it)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    backbone, batch, resolution = model.backbone, model.backbone.max_batch, model.resolution
    device, dtype = backbone.device, backbone.dtype
    channels, side, _ = backbone.latent_shape(resolution)
    latents = torch.randn(batch, channels, side, side, device=device, dtype=dtype)
    t = torch.full((batch,), 450, device=device, dtype=torch.long)
    text = backbone.embed_prompt("a stick figure walking").unsqueeze(0).expand(batch, -1, -1)

    def forward():
        with torch.no_grad():
            backbone.denoise(latents, t, text)
        if device.type == "cuda":
            torch.cuda.synchronize()

    with FlopCounterMode(display=False) as counter:
        forward()
    flops = counter.get_total_flops() / batch
    seconds = _median_seconds(forward, repeats=10)
    tflops = flops * batch / seconds / 1e12
    share = f", {100 * tflops / peak_tflops:.0f}% of the measured matmul peak " \
            f"{peak_tflops:.1f} TFLOP/s" if peak_tflops else ""
    return (f"UNet alone at {resolution}x{resolution} (latent {side}x{side}), batch {batch}: "
            f"{flops / 1e9:.3g} GFLOP/frame, {batch / seconds:.1f} frames/s, "
            f"{tflops:.2f} TFLOP/s{share}")


def _median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> int:
    args = _parse()
    import tempfile

    import torch

    torch.set_num_threads(args.threads)
    on_gpu = torch.cuda.is_available() and args.device != "cpu"
    peak = matmul_peak_tflops() if on_gpu else None
    if peak:
        print(f"GPU: {torch.cuda.get_device_name()}, fp16 matmul peak {peak:.1f} TFLOP/s "
              f"(measured)", flush=True)
    tmp = tempfile.mkdtemp()
    if args.direct_only:
        body, notes = direct_rows(args, tmp, peak)
        what = ("no Ray: the in-process model batched against one frame per call, called in turn, "
                "call by call; rates from median call times")
    else:
        body, notes = service_rows(args, tmp, on_gpu, peak)
        what = (f"{args.processes} fresh service actor(s) per model, each cell {args.rounds} rounds "
                f"over up to {args.frames} frames ({args.max_calls} calls at most), the paths called "
                f"in turn, call by call; rates are medians (of call times, then over actors); a "
                f"ratio reads 'median (range over actors)'")
    table = "\n".join(body)
    print("\n" + table + "\n" + "\n".join(f"- {line}" for line in notes))
    if args.out:
        from tadpol.io import write_text

        device = torch.cuda.get_device_name() if on_gpu else "CPU"
        note_text = "\n".join(f"- {line}" for line in notes)
        write_text(args.out, f"command: {' '.join(sys.argv)}\n\n{device}, torch threads: "
                   f"{args.threads}; {what}\n\n{table}\n\n{note_text}\n")
    return 0


def direct_rows(args, tmp: str, peak: float | None) -> tuple[list[str], list[str]]:
    """The in-process rows: what a GPU machine without Ray can measure of the targets
    (batched against one frame per call; service / direct needs the service rows)."""
    from tadpol.rewards import build, load_backbone
    from tadpol.service import RewardClient

    lines = ["| model | frames | batch | frames/s batched | 1 frame per call | batched / 1-per-call "
             "| TFLOP/s (scoring) |", "|---|---|---|---|---|---|---|"]
    notes = []
    for size in args.size:
        frames = _frames(args.frames, size)
        for name in args.models:
            spec = spec_for(name, args.device, tmp, size)
            direct = RewardClient(spec, use_service=False)
            # The authors' pattern without our fixed-shape padding: a backbone of max_batch 1,
            # so a one-frame call computes one frame (through `direct` it would compute 32).
            single = build(spec, load_backbone(spec, max_batch=1))
            flops = model_flops(name, size, direct.local_model, frames, notes)
            for batch in args.batches:
                paths = {"batched": direct.score, "one": one_frame_per_call(single.score)}
                warm_up(paths, frames, batch)
                times = paired_call_times(paths, frames, batch, args.rounds, args.max_calls)
                rate = batch / float(np.median(times["batched"]))
                one = batch / float(np.median(times["one"]))
                print(f"  batch {batch:4d}: {rate:9.1f} frames/s batched, {one:9.1f} one per call, "
                      f"{rate / one:6.1f}x", flush=True)
                lines.append(f"| {name} | {size}x{size} | {batch} | {rate:.1f} | {one:.1f} | "
                             f"{rate / one:.1f}x | {flops * rate / 1e12:.2f} |")
            if name != "stub":
                notes.append(f"{name}: " + unet_share(direct.local_model, peak))
                print("  " + notes[-1], flush=True)
    return lines, notes


def _frames(n: int, size: int) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (n, size, size, 3), dtype=np.uint8)


def service_rows(args, tmp: str, on_gpu: bool, peak: float | None) -> tuple[list[str], list[str]]:
    """The service rows: the shared Ray actor against the same model in-process."""
    import ray

    from tadpol.cluster import init_ray
    from tadpol.service import RewardClient, shutdown_services

    init_ray(include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"OMP_NUM_THREADS": str(args.threads)}})
    lines = ["| model | frames | batch | service frames/s | direct frames/s | service / direct | "
             "service's own cost, ms/call | 1 frame per call | batched / 1-per-call |",
             "|---|---|---|---|---|---|---|---|---|"]
    notes = []
    floor_batch = 64 if 64 in args.batches else max(args.batches)
    for size in args.size:
        frames = _frames(args.frames, size)
        for name in args.models:
            spec = spec_for(name, args.device, tmp, size)
            direct = RewardClient(spec, use_service=False)
            model_flops(name, size, direct.local_model, frames, notes)
            cells = {batch: [] for batch in args.batches}
            floors = []
            # Each pass scores through a fresh service actor: on a shared-core VM a process keeps its
            # speed for its whole life (two identical processes can differ by several percent), so one
            # actor is one draw; the table reports the median and range over the draws.
            for process in range(args.processes):
                served = RewardClient(spec, request_rows=max(args.batches))
                # The floors measure CPU processes; on a GPU the service actor holds the card,
                # and a bare actor would wait for it (or run an 866M UNet on the CPU).
                if name != "stub" and not on_gpu:
                    floors.append(noise_floors(spec, direct, frames, floor_batch, args))
                    print(f"  process {process}: noise floors at batch {floor_batch}: "
                          + ", ".join(f"{k} {v:.2f}" for k, v in floors[-1].items()), flush=True)
                for batch in args.batches:
                    cell = measure_cell(served, direct, frames, batch, args)
                    cells[batch].append(cell)
                    ratio, low, high = cell["ratio"]
                    print(f"  process {process} batch {batch:4d}: service {cell['service']:9.1f}  "
                          f"direct {cell['direct']:9.1f}  service/direct {ratio:5.2f} (per-call "
                          f"IQR {low:.2f}-{high:.2f}, {cell['pairs']} pairs)  own cost "
                          f"{cell['own_ms']:.1f} ms/call  1 frame per call {cell['one']:.1f}",
                          flush=True)
                stats = served.service_stats()[0]
                print(f"  process {process} service: mean batch {stats['mean_batch']:.1f} rows, "
                      f"busy {stats['frames_per_s_busy']:.1f} frames/s while computing", flush=True)
                shutdown_services()  # the next pass gets a fresh actor
            for batch, draws in cells.items():
                s = float(np.median([c["service"] for c in draws]))
                d = float(np.median([c["direct"] for c in draws]))
                one = float(np.median([c["one"] for c in draws]))
                lines.append(
                    f"| {name} | {size}x{size} | {batch} | {s:.1f} | {d:.1f} | "
                    f"{spread([c['ratio'][0] for c in draws])} | "
                    f"{spread([c['own_ms'] for c in draws], 1)} | {one:.1f} | "
                    f"{spread([c['service'] / c['one'] for c in draws], 1)}x |")
            if name != "stub":
                notes.append(f"{name}: one frame per call through the service computes the "
                             f"backbone's fixed batch ({direct.local_model.backbone.max_batch} rows, "
                             f"the price of scores that do not depend on the batching), so its "
                             f"batched / 1-per-call mostly counts that padding; `--direct-only` "
                             f"compares against an unpadded one-frame backbone")
            if floors:
                for key, label in (("same process", "the direct path against itself"),
                                   ("bare actor", "the same model in a bare Ray actor, its "
                                                  "compute only, against the direct path")):
                    notes.append(f"noise floor, {name} at {size}x{size}, batch {floor_batch}: "
                                 f"{label}: {spread([f[key] for f in floors])}")
            if on_gpu and name != "stub":
                notes.append(f"{name}: " + unet_share(direct.local_model, peak))
                print("  " + notes[-1], flush=True)
    ray.shutdown()
    return lines, notes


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
