"""Training throughput: tadpol's RPO on RLlib against RLlib's PPO as shipped, and batched text
relabelling against scoring one frame per env step, side by side in one run.

    python benchmarks/train_speed.py [--env hopper] [--steps 6144] [--no-tiny] [--out FILE.md]

Rows (env steps per second over `--steps` steps, after one warm-up iteration; peak and growth of
this process's resident memory over the measured iterations):

  rllib-shipped         PPOConfig with CleanRL's hyperparameters (64-64 tanh, 2048-step batch,
                        minibatch 64, 10 epochs, lr 3e-4, gamma 0.99, lambda 0.95, clip 0.2,
                        grad clip 0.5), 1 env, local sampling; torch threads as the process has
  rllib-shipped-1thread the same with torch.set_num_threads(1)
  tadpol-gt             tadpol train --reward gt --preset cleanrl (obs/reward normalisation on)
  tadpol-gt-render      the same with frames rendered each step (and dropped)
  stub-batched          --reward stub through the service, one score call per sample()
  stub-per-step         the same env and agent, but a wrapper scores each frame synchronously
                        through the service inside env.step (the authors' later pattern)
  tiny-batched / tiny-per-step   the same two with the tiny TADPol model (CPU: the model dominates),
                        over --tiny-steps steps
  (the per-step rows' service runs its networks at batch one, as that pattern does)

  cleanrl-rpo           CleanRL's own single-file `rpo_continuous_action.py` (its defaults: the
                        same hyperparameters, RPO alpha 0.5, Hopper-v4, CPU), run as shipped in a
                        subprocess, with `--cleanrl-script PATH` (from a clone of
                        github.com/vwxyzjn/cleanrl; nothing of it is copied here). It needs
                        gymnasium 0.29, which `make cleanrl-deps` installs into .cleanrl-deps/
                        (put first on its PYTHONPATH; torch and mujoco come from this venv).
                        Rate over its iterations after the first, from the SPS lines it prints.
  cleanrl-rpo-1thread   the same with OMP_NUM_THREADS=1 (tadpol's rows run torch on one thread)

Besides the rows' ratios it prints the stub's scoring cost per env step beyond rendering (each
text row's seconds per step minus tadpol-gt-render's), per-step over batched: what batching
saves of the pipeline's own cost. On a CPU the software renderer's few ms per frame are paid by
both patterns and bound their steps/s ratio; this one is not bounded by it.

Only ratios measured in one run mean anything: machines and their load differ.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

import tadpol.envs as tenvs  # chooses the GL backend before anything imports mujoco

ROWS_HELP = __doc__


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="hopper")
    parser.add_argument("--steps", type=int, default=6144, help="measured env steps per row")
    parser.add_argument("--text-steps", type=int, default=4096,
                        help="measured env steps for the text-reward rows")
    parser.add_argument("--size", default="64", help="frame size for the text-reward rows")
    parser.add_argument("--tiny-steps", type=int, default=2048,
                        help="measured env steps for the tiny-model rows")
    parser.add_argument("--no-tiny", dest="tiny", action="store_false",
                        help="skip the tiny TADPol model rows")
    parser.add_argument("--only", nargs="+", default=None, help="run only these rows")
    parser.add_argument("--cleanrl-script", default=None,
                        help="CleanRL's cleanrl/rpo_continuous_action.py, to run it side by side")
    parser.add_argument("--cleanrl-deps", default=".cleanrl-deps",
                        help="folder with gymnasium 0.29 for CleanRL's script (make cleanrl-deps)")
    parser.add_argument("--out", default=None, help="also write the table as markdown here")
    return parser.parse_args(argv)


def rss_mb(pid: int | None = None) -> float:
    with open(f"/proc/{pid or 'self'}/statm") as handle:
        pages = int(handle.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def measure(name: str, algo, steps: int, service_pid=None) -> dict:
    """Warm up one iteration, then time algo.train() until `steps` env steps were sampled."""
    def lifetime():
        return int(algo.env_runner.num_env_steps_sampled_lifetime)

    algo.train()
    first = lifetime()
    samples = [rss_mb()]
    start = time.perf_counter()
    while lifetime() - first < steps:
        algo.train()
        samples.append(rss_mb())
    elapsed = time.perf_counter() - start
    done = lifetime() - first
    row = {"row": name, "steps": done, "seconds": elapsed, "steps_per_s": done / elapsed,
           "peak_rss_mb": max(samples), "rss_growth_mb": samples[-1] - samples[1 if len(samples) > 1 else 0]}
    if service_pid:
        row["service_rss_mb"] = rss_mb(service_pid)
    algo.stop()
    print(f"  {name:24s} {row['steps_per_s']:8.0f} steps/s  ({done} steps in {elapsed:.1f} s, "
          f"peak RSS {row['peak_rss_mb']:.0f} MB, growth {row['rss_growth_mb']:+.0f} MB)", flush=True)
    return row


CLEANRL_ENV_IDS = {"hopper": "Hopper-v4", "walker2d": "Walker2d-v4",
                   "inverted-double-pendulum": "InvertedDoublePendulum-v4"}
CLEANRL_BATCH = 2048  # its num_steps x num_envs


def cleanrl(name: str, env: str, steps: int, script: str | None, deps: str, threads: int | None = None) -> dict | None:
    """CleanRL's script as shipped, in a subprocess: one warm-up iteration, then `steps` steps;
    `deps` is the folder with its gymnasium 0.29."""
    import re
    import subprocess
    import tempfile

    deps = os.path.abspath(deps)
    if script is None:
        print(f"  {name:24s} not measured: pass --cleanrl-script PATH (CleanRL's rpo_continuous_action.py)")
        return None
    if not os.path.isfile(script) or not os.path.isdir(os.path.join(deps, "gymnasium")):
        raise SystemExit(f"train_speed: {name} needs {script} and gymnasium 0.29 in {deps} "
                         "(make cleanrl-deps)")
    iterations = 1 + -(-steps // CLEANRL_BATCH)
    child_env = dict(os.environ, PYTHONPATH=os.pathsep.join([deps] + sys.path[1:]))
    if threads:
        child_env["OMP_NUM_THREADS"] = str(threads)
    with tempfile.TemporaryDirectory() as cwd:  # it writes runs/ (TensorBoard) where it starts
        proc = subprocess.Popen(
            [sys.executable, os.path.abspath(script), "--env-id", CLEANRL_ENV_IDS[env], "--seed", "1",
             "--total-timesteps", str(iterations * CLEANRL_BATCH), "--no-cuda"],
            cwd=cwd, env=child_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        peak = 0.0
        lines = []
        for line in proc.stdout:  # its output, line by line, while sampling its memory
            lines.append(line)
            try:
                peak = max(peak, rss_mb(proc.pid))
            except OSError:
                pass
        if proc.wait() != 0:
            raise SystemExit(f"train_speed: CleanRL's script failed:\n{''.join(lines[-20:])}")
    # "SPS: N" after iteration k is k * batch / (time since its start): recover each end time.
    sps = [int(m.group(1)) for m in map(re.compile(r"^SPS: (\d+)").match, lines) if m]
    ends = [(k + 1) * CLEANRL_BATCH / v for k, v in enumerate(sps)]
    done = (len(ends) - 1) * CLEANRL_BATCH
    elapsed = ends[-1] - ends[0]
    row = {"row": name, "steps": done, "seconds": elapsed, "steps_per_s": done / elapsed,
           "peak_rss_mb": peak, "rss_growth_mb": float("nan")}
    print(f"  {name:24s} {row['steps_per_s']:8.0f} steps/s  ({done} steps in {elapsed:.1f} s, "
          f"peak RSS {peak:.0f} MB)", flush=True)
    return row


def shipped_ppo(env: str):
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    config = (
        PPOConfig()
        .environment(f"tadpol/{env}", env_config={})
        .env_runners(num_env_runners=0, num_envs_per_env_runner=1)
        .training(lr=3e-4, gamma=0.99, lambda_=0.95, train_batch_size_per_learner=2048,
                  minibatch_size=64, num_epochs=10, clip_param=0.2, vf_clip_param=10.0,
                  entropy_coeff=0.0, vf_loss_coeff=0.5, grad_clip=0.5,
                  grad_clip_by="global_norm", use_kl_loss=False)
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=[64, 64], fcnet_activation="tanh",
                                                   vf_share_layers=False))
        .debugging(seed=0)
    )
    return config.build_algo()


class PerStepScored:
    """gym wrapper factory: the authors' pattern, one synchronous service call per env step."""

    @staticmethod
    def make(env_name: str, options: dict, spec_dict: dict):
        import gymnasium as gym

        from tadpol.rewards.spec import RewardSpec
        from tadpol.service import RewardClient

        class Wrapper(gym.Wrapper):
            def __init__(self, env):
                super().__init__(env)
                self.client = RewardClient(RewardSpec.from_dict(spec_dict), use_service=True)
                self.episode, self.t = 0, 0

            def reset(self, **kwargs):
                self.episode += 1
                self.t = 0
                obs, info = self.env.reset(**kwargs)
                info.pop("frame", None)
                return obs, info

            def step(self, action):
                obs, _, terminated, truncated, info = self.env.step(action)
                frame = info.pop("frame")
                score = self.client.score(frame[None], np.array([self.episode]), np.array([self.t]))
                self.t += 1
                return obs, float(score[0]), terminated, truncated, info

        return Wrapper(tenvs.make(env_name, **options))


def ours(env_name: str, reward: str, render: bool, spec=None, env_id=None, options=None):
    from tadpol.agents.relabel import relabel_callback
    from tadpol.agents.rpo.config import CLEANRL, rpo_config

    env_config = dict(options or {}, render=render)
    return rpo_config(env_id or f"tadpol/{env_name}", env_config, CLEANRL, total_steps=1_000_000,
                      seed=0, callbacks=relabel_callback(spec)).build_algo()


def wanted(args: argparse.Namespace, name: str) -> bool:
    return args.only is None or name in args.only


def cleanrl_rows(args: argparse.Namespace) -> list[dict]:
    """CleanRL's script as shipped, with its own thread count and with one thread."""
    rows = []
    for name, threads in [("cleanrl-rpo", None), ("cleanrl-rpo-1thread", 1)]:
        if wanted(args, name) and args.env in CLEANRL_ENV_IDS:
            row = cleanrl(name, args.env, args.steps, args.cleanrl_script, args.cleanrl_deps, threads)
            rows += [row] if row else []
    return rows


def ground_truth_rows(args: argparse.Namespace) -> list[dict]:
    """RLlib's PPO as shipped (the process's threads, then one), and ours on the env's reward
    (one thread, as tadpol's runs), without and with rendering. Leaves torch on one thread."""
    import torch

    env, rows = args.env, []
    if wanted(args, "rllib-shipped"):
        rows.append(measure("rllib-shipped", shipped_ppo(env), args.steps))
    torch.set_num_threads(1)
    if wanted(args, "rllib-shipped-1thread"):
        rows.append(measure("rllib-shipped-1thread", shipped_ppo(env), args.steps))
    if wanted(args, "tadpol-gt"):
        rows.append(measure("tadpol-gt", ours(env, "gt", False), args.steps))
    if wanted(args, "tadpol-gt-render"):
        rows.append(measure("tadpol-gt-render", ours(env, "gt", True, options={"size": args.size}),
                            args.text_steps))
    return rows


def text_reward_rows(args: argparse.Namespace) -> list[dict]:
    """The stub (and the tiny TADPol model) scored through the service: batched per sample()
    against one call per env step."""
    import ray
    from ray.tune.registry import register_env

    from tadpol.rewards.spec import RewardSpec
    from tadpol.service import RewardClient, ServiceOptions, get_or_create, shutdown_services

    env, frame_options, rows = args.env, {"size": args.size}, []
    families = [("stub", RewardSpec(family="stub", prompt="a person hopping", profile="local"))]
    if args.tiny:
        families.append(("tiny", RewardSpec(family="tadpol", prompt="a person hopping",
                                            profile="local", device="cpu")))
    for label, spec in families:
        steps = args.tiny_steps if label == "tiny" else args.text_steps
        client = RewardClient(spec)
        service_pid = ray.get(client.handles[0].ping.remote())  # starts (and loads) it first
        if wanted(args, f"{label}-batched"):
            rows.append(measure(f"{label}-batched", ours(env, label, True, spec=spec,
                                                          options=frame_options),
                                steps, service_pid))
        if wanted(args, f"{label}-per-step"):
            # The per-step pattern scores batches of one: its service runs the networks at batch
            # one too. The default one pads every call to its fixed chunk (32 rows for the
            # diffusion model; rewards do not depend on how requests were batched), which would
            # charge the per-step pattern 32 rows of compute per frame.
            shutdown_services()
            service_pid = ray.get(get_or_create(spec, ServiceOptions(max_batch=1))[0].ping.remote())
            env_id = f"tadpol-bench/{label}-per-step-{env}"
            spec_dict = spec.to_dict()
            register_env(env_id, lambda cfg, _d=spec_dict: PerStepScored.make(
                env, dict(cfg), _d))
            rows.append(measure(f"{label}-per-step", ours(env, "gt", True, env_id=env_id,
                                                           options=frame_options),
                                steps, service_pid))
    shutdown_services()
    return rows


def report(rows: list[dict], env: str) -> str:
    """The rows as a markdown table, then each ratio beside its target."""
    by = {r["row"]: r["steps_per_s"] for r in rows}

    def ratio(a, b):
        return f"{by[a] / by[b]:.2f}x" if a in by and b in by else "n/a"

    def scoring_overhead(label):
        # Seconds per env step that scoring adds beyond rendering, per-step pattern over batched:
        # the pipeline's own cost, with the renderer's (the same in both) taken out.
        rows_needed = (f"{label}-per-step", f"{label}-batched", "tadpol-gt-render")
        if not all(r in by for r in rows_needed) or by[rows_needed[1]] >= by[rows_needed[2]]:
            return "n/a"
        per_step, batched = (1 / by[r] - 1 / by["tadpol-gt-render"] for r in rows_needed[:2])
        return (f"{per_step / batched:.1f}x ({per_step * 1e3:.2f} ms against {batched * 1e3:.2f} ms "
                "per step)")

    lines = ["| row | env steps/s | steps | peak RSS MB | RSS growth MB |", "|---|---|---|---|---|"]
    lines += [f"| {r['row']} | {r['steps_per_s']:.0f} | {r['steps']} | {r['peak_rss_mb']:.0f} | "
              + ("n/a |" if np.isnan(r["rss_growth_mb"]) else f"{r['rss_growth_mb']:+.0f} |") for r in rows]
    lines += ["", "ratios (each with its target):",
              f"- tadpol-gt / rllib-shipped: {ratio('tadpol-gt', 'rllib-shipped')} (target >= 2.2x)",
              f"- tadpol-gt / rllib-shipped-1thread: {ratio('tadpol-gt', 'rllib-shipped-1thread')}",
              f"- stub-batched / stub-per-step: {ratio('stub-batched', 'stub-per-step')} (target >= 5x)",
              f"- stub scoring cost per step beyond rendering, per-step / batched: "
              f"{scoring_overhead('stub')}",
              f"- stub-batched / tadpol-gt-render: {ratio('stub-batched', 'tadpol-gt-render')} (target >= 0.75x)",
              f"- tiny-batched / tiny-per-step: {ratio('tiny-batched', 'tiny-per-step')}",
              f"- tiny scoring cost per step beyond rendering, per-step / batched: "
              f"{scoring_overhead('tiny')}",
              f"- tiny-batched / tadpol-gt-render: {ratio('tiny-batched', 'tadpol-gt-render')}",
              f"- tadpol-gt / cleanrl-rpo: {ratio('tadpol-gt', 'cleanrl-rpo')} (target >= 1.5x)",
              f"- tadpol-gt / cleanrl-rpo-1thread: {ratio('tadpol-gt', 'cleanrl-rpo-1thread')}",
              f"- rllib-shipped / cleanrl-rpo: {ratio('rllib-shipped', 'cleanrl-rpo')} "
              "(0.6-0.7x in earlier runs on 2 cores)"]
    if "cleanrl-rpo" in by:
        lines.append(f"- CleanRL steps {CLEANRL_ENV_IDS[env]} (gymnasium 0.29); the other rows the env as "
                     "tadpol registers it (Gymnasium v5 unless told)")
    if "cleanrl-rpo" not in by:
        lines.append("- CleanRL not measured in this run (--cleanrl-script); its script ran "
                     "840-1500 steps/s on 2 cores in earlier runs")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import ray
    import torch

    from tadpol.cluster import init_ray

    init_ray(include_dashboard=False, log_to_driver=False, configure_logging=False)
    tenvs.register_rllib()
    print(f"train speed, env {args.env}, {os.cpu_count()} CPUs, torch threads {torch.get_num_threads()}")
    threads_before = torch.get_num_threads()
    rows = cleanrl_rows(args) + ground_truth_rows(args) + text_reward_rows(args)
    ray.shutdown()
    torch.set_num_threads(threads_before)
    table = report(rows, args.env)
    print("\n" + table)
    if args.out:
        from tadpol.io import write_text

        command = "python benchmarks/train_speed.py " + " ".join(sys.argv[1:])
        write_text(args.out, f"# benchmarks/train_speed.py ({args.env})\n\ncommand: `{command}`\n\n{table}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
