"""The paper's Figure 3: one Walker2d trajectory scored by CLIP-SimPol and by TADPol under several
source-noise draws. CLIP gives every frame one fixed score, so one pose is "the" most aligned;
TADPol's most aligned frame moves with the noise (paper appendix A.1).

    python -m study figure3 [--profile local|paper] [--steps 200] [--noise-seeds 0 1 2]

The rewards are Table 2's own (its sweep's CLIP-SimPol and TADPol specs under the profile, so the
local profile scores with the tiny CLIP and the Walker2d pocket model); the trajectory is Table
2's TADPol policy (seed 0 of the profile) when that trial has finished, random actions otherwise.
Writes results/<profile>/figure3.png (reward curves over the trajectory and the frame each curve
ranks highest), figure3.csv (one row per frame and curve) and figure3.md (per curve: its top
frame; across noise draws: how far their rankings agree).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd

from study.run import is_finished, reward_spec_for, trial_run_dir
from study.sweep import SWEEPS_DIR, load_sweep, profile_named

SWEEP = "table2"
# The paper's columns the figure compares; the sweep names the methods compared with them.
CLIP_METHOD, TADPOL_METHOD = "CLIP-SimPol", "TADPol"


def _trial(trials, method):
    found = [t for t in trials if t.method == method]
    if not found:
        from tadpol.errors import TadpolError

        raise TadpolError(f"sweeps/{SWEEP}.yaml has no {method!r} method for Figure 3")
    return sorted(found, key=lambda t: t.seed)[0]


def figure3(profile_name: str, results: Path, steps: int = 200, noise_seeds=(0, 1, 2),
            seed: int = 0, command: str | None = None) -> Path:
    from tadpol.errors import TadpolError
    from tadpol.io import atomic_path, write_text

    if steps <= 1:
        raise TadpolError(f"--steps must be at least 2, got {steps}")
    if len(set(noise_seeds)) < 2:
        raise TadpolError("give at least two distinct --noise-seeds: the figure compares noise draws")
    profile = profile_named(profile_name)
    tadpol_trial, series = _series(profile, noise_seeds)
    run_dir = trial_run_dir(results, profile, tadpol_trial)
    policy = run_dir if is_finished(run_dir) else None
    actor = f"Table 2's TADPol policy (seed {tadpol_trial.seed})" if policy else "random actions"
    trajectory = _trajectory(tadpol_trial, policy, steps, seed, profile.frame_size,
                             [spec for _, _, spec in series])
    curves = _score(series, trajectory)
    top = {key: int(np.argmax(values)) for key, values in curves.items()}

    out_dir = Path(results) / profile.name
    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_dir / "figure3.csv") as tmp:
        _rows(curves, trajectory).to_csv(tmp, index=False)
    notes = _notes(profile, series)
    source = f"{tadpol_trial.env}, {actor}, {steps} steps, rollout seed {seed}"
    frames, episode_ids, step_ids, _ = trajectory
    _plot(curves, top, frames, episode_ids, step_ids, noise_seeds, out_dir / "figure3.png",
          title=f'Figure 3: "{tadpol_trial.prompt}" over one trajectory ({source})', notes=notes)
    md = out_dir / "figure3.md"
    write_text(md, _markdown(profile, tadpol_trial, series, curves, top, trajectory, notes, source, command))
    return md


def _series(profile, noise_seeds):
    """Table 2's TADPol trial under the profile, and the curves to draw: (method, noise seed,
    reward spec), CLIP-SimPol's first (no noise seed), then TADPol's under each noise seed."""
    sweep = load_sweep(SWEEPS_DIR / f"{SWEEP}.yaml")
    trials = sweep.trials(profile)
    clip_trial, tadpol_trial = (_trial(trials, getattr(sweep.paper_method(column), "label", column))
                                for column in (CLIP_METHOD, TADPOL_METHOD))
    tadpol_spec = reward_spec_for(tadpol_trial, profile)
    return tadpol_trial, [(CLIP_METHOD, None, reward_spec_for(clip_trial, profile))] + [
        (TADPOL_METHOD, s, dataclasses.replace(tadpol_spec, seed=int(s))) for s in noise_seeds]


def _trajectory(trial, policy, steps: int, seed: int, size: int, specs):
    """One rollout of the trial's env (its policy, or random actions where `policy` is None):
    (frames, episode ids, step ids, per-frame state columns)."""
    from tadpol.rewards.commands import rollout_frames

    options = SimpleNamespace(env=trial.env, env_options=trial.env_options, steps=steps, seed=seed,
                              policy=policy, size=size, quality="fast", camera=None, floor=None)
    return rollout_frames(options, specs=specs)


def _score(series, trajectory) -> dict:
    """{(method, noise seed): the reward of every frame of the trajectory}."""
    from tadpol.service import RewardClient

    frames, episode_ids, step_ids, _ = trajectory
    return {(method, noise_seed): np.asarray(
        RewardClient(spec, use_service=False).score(frames, episode_ids, step_ids), np.float64)
        for method, noise_seed, spec in series}


def _rows(curves, trajectory) -> pd.DataFrame:
    """figure3.csv: one row per frame and curve, with the frame's state columns."""
    _, episode_ids, step_ids, extra = trajectory
    return pd.DataFrame([{"frame": i, "episode_id": int(episode_ids[i]), "step": int(step_ids[i]),
                          "method": method, "noise_seed": noise_seed, "reward": float(r), **extra[i]}
                         for (method, noise_seed), rewards in curves.items()
                         for i, r in enumerate(rewards)])


def _notes(profile, series) -> list[str]:
    """What the figure was made with that is not the paper's: the rehearsal, stand-in weights."""
    from study.sweep import rehearsal_note
    from tadpol.rewards.profiles import stand_in_note

    clip_spec, tadpol_spec = series[0][2], series[1][2]
    return [n for n in dict.fromkeys([rehearsal_note(profile), stand_in_note(clip_spec),
                                      stand_in_note(tadpol_spec)]) if n]


def _markdown(profile, tadpol_trial, series, curves, top, trajectory, notes, source, command) -> str:
    """figure3.md: provenance, each curve's mean and top frame, and how far the noise draws'
    rankings agree."""
    from study.sweep import rehearsal_note
    from study.tables import git_commit, this_command, utc_now
    from tadpol.rewards.profiles import describe_model

    _, episode_ids, step_ids, _ = trajectory
    clip_spec, tadpol_spec = series[0][2], series[1][2]
    noise_seeds = [noise_seed for method, noise_seed, _ in series if method == TADPOL_METHOD]
    rehearsal = bool(rehearsal_note(profile))
    lines = [f"> **{notes[0]}**", ""] if rehearsal else []
    lines += [f"# Figure 3: one {tadpol_trial.env} trajectory, CLIP-SimPol against TADPol under "
              f"{len(noise_seeds)} source-noise draws", ""]
    lines += [f"> **{n}**" for n in notes[rehearsal:]] + ([""] if notes else [])
    lines += [f"- profile `{profile.name}`; trajectory: {source}; prompt \"{tadpol_trial.prompt}\"",
              f"- CLIP-SimPol: {describe_model(clip_spec)}; TADPol: {describe_model(tadpol_spec)}, "
              f"t_noise {tadpol_spec.noise_level}, noise seeds {', '.join(map(str, noise_seeds))}",
              f"- made by `{command or this_command()}` at commit `{git_commit()}`, {utc_now()}", "",
              "| curve | mean reward | std | top frame (episode, step) |", "|---|---|---|---|"]
    for (method, noise_seed), values in curves.items():
        i = top[(method, noise_seed)]
        label = method if noise_seed is None else f"{method}, noise seed {noise_seed}"
        lines.append(f"| {label} | {values.mean():.4g} | {values.std():.3g} | {i} "
                     f"({episode_ids[i]}, {step_ids[i]}) |")
    tadpol_curves = [curves[(TADPOL_METHOD, s)] for s in noise_seeds]
    pairwise = [pd.Series(a).corr(pd.Series(b), method="spearman")
                for i, a in enumerate(tadpol_curves) for b in tadpol_curves[i + 1:]]
    distinct = len({top[(TADPOL_METHOD, s)] for s in noise_seeds})
    lines += ["", f"TADPol's top frame differs between noise draws: {distinct} distinct top frames "
              f"over {len(noise_seeds)} draws (CLIP-SimPol has one, whatever the noise); Spearman "
              f"rank correlation between the draws' curves: mean {np.mean(pairwise):.2f} "
              f"(min {np.min(pairwise):.2f}, max {np.max(pairwise):.2f})."]
    return "\n".join(lines) + "\n"


def _plot(curves, top, frames, episode_ids, step_ids, noise_seeds, out: Path, title: str, notes):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    from tadpol.io import write_figure

    sns.set_theme(style="whitegrid", context="notebook")
    n_thumbs = 1 + len(noise_seeds)
    fig = plt.figure(figsize=(10, 7.2))
    grid = fig.add_gridspec(3, n_thumbs, height_ratios=[1, 1.25, 0.9])
    ax_clip, ax_tadpol = fig.add_subplot(grid[0, :]), fig.add_subplot(grid[1, :])
    palette = sns.color_palette("deep", len(noise_seeds) + 1)
    x = np.arange(len(frames))
    ax_clip.plot(x, curves[(CLIP_METHOD, None)], color=palette[0], linewidth=1.3)
    ax_clip.axvline(top[(CLIP_METHOD, None)], color=palette[0], linestyle="--", linewidth=1)
    ax_clip.set_ylabel("CLIP-SimPol\ncosine similarity")
    for k, s in enumerate(noise_seeds):
        ax_tadpol.plot(x, curves[(TADPOL_METHOD, s)], color=palette[k + 1], linewidth=1.2,
                       label=f"noise seed {s}")
        ax_tadpol.axvline(top[(TADPOL_METHOD, s)], color=palette[k + 1], linestyle="--", linewidth=1)
    ax_tadpol.set_ylabel("TADPol reward")
    ax_tadpol.set_xlabel("frame of the trajectory (dashed: each curve's top frame; dotted: a new episode)")
    ax_tadpol.legend(fontsize=8, loc="best")
    for ax in (ax_clip, ax_tadpol):
        for start in np.flatnonzero((step_ids == 0) & (x > 0)):
            ax.axvline(start - 0.5, color="0.6", linewidth=0.8, linestyle=":")
        ax.set_xlim(0, len(frames) - 1)
    thumbs = [(CLIP_METHOD, None, "CLIP-SimPol top")] + [
        (TADPOL_METHOD, s, f"TADPol top, seed {s}") for s in noise_seeds]
    for k, (method, s, label) in enumerate(thumbs):
        ax = fig.add_subplot(grid[2, k])
        i = top[(method, s)]
        ax.imshow(frames[i], interpolation="nearest")
        ax.set_title(f"{label}\nframe {i}", fontsize=8)
        ax.axis("off")
    import textwrap

    heading = "\n".join([textwrap.fill(title, 120)] + [textwrap.fill(n.upper(), 120) for n in notes])
    fig.suptitle(heading, fontsize=8.5)
    fig.tight_layout()
    write_figure(out, fig, dpi=130)
