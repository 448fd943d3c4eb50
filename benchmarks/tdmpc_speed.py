"""TD-MPC agent steps per second on dog-run: planning (one agent step: encode + plan) and the
update (one gradient step of the learner) timed separately, per preset.

    python benchmarks/tdmpc_speed.py                         # CPU, presets small and dog
    python benchmarks/tdmpc_speed.py --device cuda --presets dog --out results/gpu/bench_tdmpc.md

An agent step of training costs  env step + planning + updates_per_step x gradient step;
agent steps/s is its inverse, env steps/s that times the action repeat (2 on the dog), and
"h per 1M env steps" compares with TD-MPC2's reported ~1.5 h per 1M env steps on one RTX 3090
(torch.compile, its own, larger 5M-parameter model). Planning is timed with the RLModule's own
`act()` (what env runners call through forward_exploration); the gradient step through the RLlib
TDMPC algorithm's learner on a replay of random dog transitions (weights do not change the cost).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

TDMPC2_H_PER_1M = 1.5


def _time(fn, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def bench_preset(name: str, device: str, plan_steps: int, updates: int, threads: int) -> dict:
    import torch

    import tadpol.envs as tenvs
    from tadpol.agents.tdmpc.config import preset, tdmpc_config

    torch.set_num_threads(threads)
    hp = preset(name).replace(seed_steps=0, torch_threads=threads)
    env = tenvs.make("dog-run", action_repeat=hp.action_repeat)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    env_s = _time(lambda: env.step(rng.uniform(-1, 1, 38).astype(np.float32)), 50)

    tenvs.register_rllib()
    config = tdmpc_config("tadpol/dog-run", {"action_repeat": hp.action_repeat}, hp, seed=0)
    if device == "cuda":
        config.learners(num_learners=0, num_gpus_per_learner=1)
    algo = config.build_algo()
    try:
        module = algo.learner_module()  # on the learner's device
        module.act_randomly.fill_(0.0)
        module.agent_steps.fill_(10**7)  # full horizon, final std
        x = np.asarray(obs, np.float32)[None]
        state = [None]

        def plan_once():
            _, state[0] = module.act(x, state[0], explore=True)
            if device == "cuda":
                torch.cuda.synchronize()

        plan_s = _time(plan_once, plan_steps)
        # A replay of random transitions, then `updates` gradient steps through the learner.
        n = max(4 * hp.batch_size, 2000)
        algo.replay.add_chunk("bench", 0, rng.standard_normal((n + 1, 223)).astype(np.float32),
                              rng.uniform(-1, 1, (n, 38)).astype(np.float32),
                              rng.uniform(0, 1, n).astype(np.float32), terminated=False, done=True)
        algo._update(2)  # warm-up (and CUDA init)
        start = time.perf_counter()
        algo._update(updates)
        if device == "cuda":
            torch.cuda.synchronize()
        update_s = (time.perf_counter() - start) / updates
    finally:
        algo.stop()
        env.close()
    step_s = env_s + plan_s + hp.updates_per_step * update_s
    agent_sps = 1.0 / step_s
    env_sps = agent_sps * hp.action_repeat
    return {"preset": name, "device": device, "threads": threads, "env_step_ms": env_s * 1e3,
            "plan_ms": plan_s * 1e3, "update_ms": update_s * 1e3,
            "agent_steps_per_s": agent_sps, "env_steps_per_s": env_sps,
            "plan_only_agent_steps_per_s": 1.0 / (env_s + plan_s),
            "h_per_1M_env_steps": 1e6 / env_sps / 3600.0,
            "batch_size": hp.batch_size, "samples": hp.num_samples, "iterations": hp.iterations,
            "horizon": hp.horizon, "latent": hp.latent_dim, "mlp": hp.mlp_dim}


def to_markdown(rows: list[dict], machine: str) -> str:
    lines = [f"# TD-MPC speed on dog-run ({machine})", "",
             "| preset | device | env step ms | planning ms | update ms | agent steps/s | "
             "env steps/s | h per 1M env steps |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['preset']} | {r['device']} | {r['env_step_ms']:.2f} | {r['plan_ms']:.2f} | "
                     f"{r['update_ms']:.2f} | {r['agent_steps_per_s']:.2f} | {r['env_steps_per_s']:.2f} | "
                     f"{r['h_per_1M_env_steps']:.1f} |")
    lines += ["", f"TD-MPC2 (its paper, one RTX 3090, torch.compile): ~{TDMPC2_H_PER_1M} h per 1M env "
              "steps. Planning: one agent step (B = 1, explore); update: one gradient step "
              "(batch x horizon sequences, model + policy optimisers, EMA)."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["small", "dog"])
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--plan-steps", type=int, default=None,
                        help="planning calls timed (default 50 small, 5 dog on CPU)")
    parser.add_argument("--updates", type=int, default=None,
                        help="gradient steps timed (default 20 small, 3 dog on CPU)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--out", type=Path, default=None, help="write a markdown table here")
    parser.add_argument("--json", type=Path, default=None, help="write the rows as JSON here")
    args = parser.parse_args(argv)

    import os
    import platform

    import ray

    from tadpol.cluster import init_ray

    init_ray(num_cpus=max(2, os.cpu_count() or 2), include_dashboard=False, log_to_driver=False,
             num_gpus=1 if args.device == "cuda" else 0)
    rows = []
    try:
        for name in args.presets:
            big = name != "small" and args.device == "cpu"
            rows.append(bench_preset(name, args.device,
                                     args.plan_steps or (5 if big else 50),
                                     args.updates or (3 if big else 20), args.threads))
            print(json.dumps(rows[-1]), flush=True)
    finally:
        ray.shutdown()
    machine = f"{platform.node()}, {os.cpu_count()} CPUs"
    if args.device == "cuda":
        import torch

        machine += f", {torch.cuda.get_device_name(0)}"
    table = to_markdown(rows, machine)
    print(table)
    from tadpol.io import write_text  # atomic: an interrupted run leaves the old file whole

    command = "python benchmarks/tdmpc_speed.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.out:
        write_text(args.out, f"{table}\ncommand: `{command.strip()}`\n")
    if args.json:
        write_text(args.json, json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
