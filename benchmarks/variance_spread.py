"""How much does the TADPol reward vary within an episode? The measurement behind the variance
penalty's constants (paper appendix A.2: r_t - c1 * exp(-c2 * Var(r_<=t))).

Hopper episodes (termination on, as trained) from simple policies are rendered from the pocket
model's own camera and scored through the TADPol reward code exactly as a sweep's "TADPol
(paper)" trial scores them: the committed single-frame pocket model, the raw reward
exp(-kappa * mse) with the model card's kappa, noise level 450, source noise drawn once per
episode. Per episode, the running population variance of the rewards (the penalty's Var, from
tadpol.rewards.shaping) is read after k rewards; the table gives its median over episodes, per
prompt and policy. From the medians it derives the constants (see `implied_constants`).

    python benchmarks/variance_spread.py --out results/local/variance_spread.md

Policies: `random` (uniform actions), `quiet` (actions ~ N(0, 0.1^2): stands, slowly collapses),
`hold` (a PD controller holding the start pose, plus a little noise: stands longest).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ENV = "hopper"
NOISE_LEVEL = 450
POLICIES = ("random", "quiet", "hold")
ALIGNED = "a one-legged stick figure jumping forward over a grid floor"
# Known to the pocket model, yet a live hopper cannot look like it: Hopper's health check ends the
# episode (|torso angle| > 0.2 rad, height < 0.7 m) before most frames the model captions
# "falling down" (|angle| > 0.5 rad or height < 0.75 m), so the only way to satisfy it is to end
# the episode. "standing still" and "moving backward" could both be met by an agent that stays alive.
UNALIGNED = "falling down"
CHECKPOINTS = (2, 3, 5, 10, 20)
# Episodes are cut here (truncated): the constants come from the first few rewards, and a policy
# that stands for Hopper's full 1000 steps would cost 1000 scored frames an episode.
MAX_STEPS = 100


@dataclass(frozen=True)
class SpreadTargets:
    """What the derived constants aim for; the variance penalty's shape fixes the rest.

    warmup: rewards an episode has scored before the penalty applies (the variance of one reward
        is 0, so without it every episode pays the full c1 at its first step); the medians are
        read after this many rewards.
    aligned_penalty: the fraction of c1, exp(-c2 * v), the aligned prompt's typical episode
        should pay after the warm-up (small: its variance turns the penalty off).
    unaligned_penalty: the fraction the unaligned prompt's should still pay (near 1).
    """

    warmup: int = 5
    aligned_penalty: float = 0.1
    unaligned_penalty: float = 0.9


def _action(policy: str, env, rng: np.random.Generator, start_pose: np.ndarray) -> np.ndarray:
    n = env.action_space.shape[0]
    if policy == "random":
        return rng.uniform(-1.0, 1.0, n)
    if policy == "quiet":
        return np.clip(rng.normal(0.0, 0.1, n), -1.0, 1.0)
    data = env.unwrapped.data  # hold: PD towards the start pose of the joints
    return np.clip(3.0 * (start_pose - data.qpos[3:]) - 0.2 * data.qvel[3:] + rng.normal(0.0, 0.05, n), -1.0, 1.0)


def rollouts(policy: str, episodes: int, seed: int, camera: str, size: int) -> list[np.ndarray]:
    """Frames uint8 [T, H, W, 3] of each episode: o_1..o_T, the frames its rewards score."""
    from tadpol.envs import make

    env = make(ENV, size=size, render=True, camera=camera, max_episode_steps=MAX_STEPS)
    rng = np.random.default_rng(seed)
    out = []
    try:
        for i in range(episodes):
            env.reset(seed=seed + i)
            start_pose = env.unwrapped.data.qpos[3:].copy()
            frames = []
            while True:
                _, _, term, trunc, info = env.step(_action(policy, env, rng, start_pose))
                frames.append(info["frame"])
                if term or trunc:
                    break
            out.append(np.stack(frames))
    finally:
        env.close()
    return out


def score(episodes: list[np.ndarray], prompts: list[str], model: str, seed: int) -> dict[str, list[np.ndarray]]:
    """Per prompt, the raw TADPol reward of every step of every episode (per-episode noise)."""
    from tadpol.rewards import RewardSpec, build, load_backbone

    frames = np.concatenate(episodes)
    episode_ids = np.concatenate([np.full(len(e), i) for i, e in enumerate(episodes)])
    steps = np.concatenate([np.arange(len(e)) for e in episodes])
    bounds = np.cumsum([0] + [len(e) for e in episodes])
    specs = [RewardSpec(family="tadpol", prompt=p, model=model, noise_level=NOISE_LEVEL,
                        schedule="per-episode", seed=seed, device="cpu") for p in prompts]
    backbone = load_backbone(specs[0])
    out = {}
    for prompt, spec in zip(prompts, specs):
        rewards = np.asarray(build(spec, backbone).score(frames, episode_ids, steps), np.float64)
        out[prompt] = [rewards[a:b] for a, b in zip(bounds[:-1], bounds[1:])]
    return out


def spread(rewards: list[np.ndarray]) -> dict:
    """Median reward, and the median over episodes of the running variance after k rewards
    (episodes shorter than k left out; `n@k` says how many remained)."""
    from tadpol.rewards.shaping import running_variance

    variances = [running_variance(r)[0] for r in rewards]
    row = {"median reward": float(np.median(np.concatenate(rewards))),
           "median length": float(np.median([len(r) for r in rewards]))}
    for k in CHECKPOINTS:
        reached = [v[k - 1] for v in variances if len(v) >= k]
        row[f"var@{k}"] = float(np.median(reached)) if reached else float("nan")
        row[f"n@{k}"] = len(reached)
    row["var@end"] = float(np.median([v[-1] for v in variances]))
    return row


def largest_variance(row: dict, warmup: int) -> float:
    """The largest median variance an episode reaches from the warm-up on (the variance of an
    episode's rewards grows as it goes on: the penalty is weakest at its end)."""
    keys = [f"var@{k}" for k in CHECKPOINTS if k >= warmup] + ["var@end"]
    return max(row[k] for k in keys if k in row and np.isfinite(row[k]))


def implied_constants(aligned: dict, unaligned: dict, targets: SpreadTargets) -> dict:
    """c1, c2 from the two prompts' median variances (after the warm-up: v_a, v_u; the largest an
    episode reaches: V_a, V_u) and median rewards (r_a, r_u).

    c2: where the variance separates the prompts, the paper's mechanism: c2 = ln(1 /
    aligned_penalty) / v_a turns the aligned prompt's penalty off after the warm-up, and the
    unaligned one still pays at least `unaligned_penalty` of c1 all episode long (at V_u): rule
    `variance`. Where it does not, a c2 that turns one off turns both off; then c2 = ln(1 /
    unaligned_penalty) / max(V_a, V_u) keeps both paying nearly c1 all episode long, and the
    prompts differ by their rewards alone, as the paper says an unaligned prompt's do (low
    mean): rule `mean`. Either way the penalty still falls for an episode whose rewards vary
    more than a fresh policy's.
    c1 = (r_a + r_u) / (p_a + p_u), with p = exp(-c2 V) what each pays where it pays least: the
    break-even between the prompts, where a step earns r_a - p_a c1 > 0 under the aligned prompt
    and the same amount less than nothing under the unaligned one (staying alive pays for one only).
    """
    key = f"var@{targets.warmup}"
    v_a, v_u = aligned[key], unaligned[key]
    big_a, big_u = largest_variance(aligned, targets.warmup), largest_variance(unaligned, targets.warmup)
    r_a, r_u = aligned["median reward"], unaligned["median reward"]
    c2 = math.log(1.0 / targets.aligned_penalty) / v_a
    rule = "variance"
    if math.exp(-c2 * big_u) < targets.unaligned_penalty:
        c2, rule = math.log(1.0 / targets.unaligned_penalty) / max(big_a, big_u), "mean"
    p_a = math.exp(-c2 * (v_a if rule == "variance" else big_a))
    p_u = math.exp(-c2 * big_u)
    c1 = (r_a + r_u) / (p_a + p_u)
    return {"warmup": targets.warmup, "rule": rule, "v_aligned": v_a, "v_unaligned": v_u,
            "largest v_aligned": big_a, "largest v_unaligned": big_u,
            "r_aligned": r_a, "r_unaligned": r_u, "c2": c2, "c1": c1,
            "aligned pays (fraction of c1)": p_a, "unaligned pays (fraction of c1)": p_u,
            "aligned net per step": r_a - p_a * c1, "unaligned net per step": r_u - p_u * c1}


def earnings(rewards: list[np.ndarray], constants: dict) -> dict:
    """Mean per-episode return of the raw rewards and of the shaped ones (the derived penalty
    subtracted, tadpol.rewards.shaping): whether staying alive pays under each prompt."""
    from tadpol.rewards.shaping import ShapingSpec

    spec = ShapingSpec(c1=constants["c1"], c2=constants["c2"], variance_warmup=constants["warmup"])
    shaped = [spec.apply(r)[0].astype(np.float64) for r in rewards]
    return {"raw return": float(np.mean([r.sum() for r in rewards])),
            "shaped return": float(np.mean([s.sum() for s in shaped])),
            "shaped reward per step": float(np.concatenate(shaped).mean())}


def _fmt(x) -> str:
    if isinstance(x, (int, str)):
        return str(x)
    return f"{x:.3g}" if np.isfinite(x) else "n/a"


def report(rows: list[dict], constants: dict, derived_from: str, targets: SpreadTargets, command: str,
           seconds: float, model: str) -> str:
    cols = ["policy", "prompt", "episodes", "median length", "median reward"] + \
        [f"var@{k}" for k in CHECKPOINTS] + ["var@end"]
    lines = [f"# Within-episode spread of the TADPol reward: {ENV}, single-frame pocket model",
             "",
             f"command: `{command}` ({seconds:.0f} s)",
             "",
             f"Reward: TADPol (paper): one frame, raw exp(-kappa mse), the pocket model `{model}` "
             f"(kappa from its card), noise level {NOISE_LEVEL}, source noise drawn once per episode. "
             "These are a pocket model's numbers (a small diffusion model trained on this project's "
             "frames), not Stable Diffusion's. `var@k`: median over episodes of the population "
             "variance of an episode's first k rewards (the variance penalty's Var; episodes shorter "
             f"than k left out); `var@end`: over the whole episode (episodes cut at {MAX_STEPS} steps).",
             "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in rows:
        cells = [row["policy"], f"\"{row['prompt']}\"", str(row["episodes"])] + \
            [_fmt(row[c]) + (f" (n={row['n@' + c[4:]]})" if c.startswith("var@") and c != "var@end"
                             and row["n@" + c[4:]] < row["episodes"] else "") for c in cols[3:]]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["",
              "## Constants this implies",
              "",
              f"From the `{derived_from}` policy's rows (the policy a fresh agent starts closest to), "
              f"after a warm-up of {targets.warmup} rewards (`variance_warmup`: no penalty before the "
              "episode has that many):",
              "",
              f"- var@{targets.warmup}: aligned {constants['v_aligned']:.3g}, unaligned "
              f"{constants['v_unaligned']:.3g}; median reward: aligned {constants['r_aligned']:.3g}, "
              f"unaligned {constants['r_unaligned']:.3g}",
              (f"- rule `variance`: the variance separates the prompts. c2 = ln(1 / {targets.aligned_penalty}) "
               f"/ var@{targets.warmup}(aligned)" if constants["rule"] == "variance" else
               f"- rule `mean`: the variance does NOT separate the prompts (a c2 that turns the aligned "
               f"prompt's penalty down to {targets.aligned_penalty} of c1 leaves the unaligned one less than "
               f"{targets.unaligned_penalty}); the penalty can only tell them apart by their rewards. "
               f"c2 = ln(1 / {targets.unaligned_penalty}) / (the largest median variance an episode reaches: "
               f"aligned {constants['largest v_aligned']:.3g}, unaligned {constants['largest v_unaligned']:.3g})")
              + f" = **{constants['c2']:.4g}**: a typical episode pays at least "
              f"{constants['aligned pays (fraction of c1)']:.2f} "
              f"of c1 (aligned) and {constants['unaligned pays (fraction of c1)']:.2f} (unaligned)",
              f"- c1 = (r_aligned + r_unaligned) / (p_aligned + p_unaligned) = **{constants['c1']:.4g}**, the "
              f"break-even between the prompts: a typical step nets {constants['aligned net per step']:+.3g} "
              f"under the aligned prompt and {constants['unaligned net per step']:+.3g} under the unaligned one",
              f"- variance_warmup = **{targets.warmup}**",
              "",
              "## What an episode of each policy earns with these constants",
              "",
              "Mean per-episode return of the raw rewards and of the shaped ones (penalty subtracted): "
              "a positive shaped reward per step means staying alive pays.",
              "",
              "| policy | prompt | raw return | shaped return | shaped reward per step |", "|---|---|---|---|---|"]
    lines += [f"| {row['policy']} | \"{row['prompt']}\" | {_fmt(row['raw return'])} | {_fmt(row['shaped return'])} | "
              f"{row['shaped reward per step']:+.3g} |" for row in rows]
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from tadpol.errors import exit_status

    return exit_status(lambda: _derive(argv), "benchmarks/variance_spread.py")


def _derive(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=20, help="episodes per policy")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--derive-from", default="random", choices=POLICIES,
                   help="the policy whose rows the constants come from")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", type=Path, default=None, help="markdown results file")
    args = p.parse_args(argv)

    import torch

    from tadpol.io import write_text
    from tadpol.rewards.pocket import resolve_model
    from tadpol.rewards.pocket.model import read_info

    torch.set_num_threads(args.threads)
    started = time.time()
    targets = SpreadTargets()
    model = resolve_model("pocket:frame", ENV)
    info = read_info(model)
    prompts = [ALIGNED, UNALIGNED]
    rows, scored = [], []
    for policy in POLICIES:
        episodes = rollouts(policy, args.episodes, args.seed, info.camera, int(info.resolution))
        for prompt, rewards in score(episodes, prompts, model, args.seed).items():
            rows.append({"policy": policy, "prompt": prompt, "episodes": len(rewards), **spread(rewards)})
            scored.append(rewards)
            print(f"{policy:6s} {prompt!r}: " + ", ".join(f"{k} {_fmt(v)}" for k, v in rows[-1].items()
                                                        if k not in ("policy", "prompt")), flush=True)
    by = {(r["policy"], r["prompt"]): r for r in rows}
    constants = implied_constants(by[(args.derive_from, ALIGNED)], by[(args.derive_from, UNALIGNED)], targets)
    print("implied: " + ", ".join(f"{k} {_fmt(v)}" for k, v in constants.items()))
    for row, rewards in zip(rows, scored):
        row.update(earnings(rewards, constants))
        print(f"{row['policy']:6s} {row['prompt']!r}: raw return {row['raw return']:.3g}, shaped return "
              f"{row['shaped return']:.3g}, shaped per step {row['shaped reward per step']:+.3g}")
    command = "python benchmarks/variance_spread.py " + " ".join(sys.argv[1:] if argv is None else argv)
    text = report(rows, constants, args.derive_from, targets, command.strip(), time.time() - started,
                  Path(model).name)
    if args.out:
        write_text(args.out, text)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
