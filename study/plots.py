"""Plots next to the tables: ground-truth learning curves per method (seaborn, PNG)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from study.run import trial_run_dir
from study.sweep import Profile, Sweep


def _steps_label(value, _position) -> str:
    return f"{value / 1e6:g}M" if value >= 1e6 else f"{value / 1e3:g}k" if value >= 1e3 else f"{value:g}"


def learning_curves(sweep: Sweep, profile: Profile, results: Path, out: Path,
                    note: str | None = None) -> Path | None:
    """One panel per env: training gt return (mean over seeds, band = spread) vs env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
    import seaborn as sns

    from tadpol.agents.metrics import read_rows
    from tadpol.io import atomic_path

    rows = []
    for trial in sweep.trials(profile):
        run_dir = trial_run_dir(results, profile, trial)
        for r in read_rows(run_dir):
            if r.get("charts/gt_return_mean") is not None:
                rows.append({"env": trial.env, "method": trial.method, "seed": trial.seed,
                             "prompt": trial.prompt, "env_steps": r["env_steps"],
                             "gt return": r["charts/gt_return_mean"]})
    if not rows:
        return None
    data = pd.DataFrame(rows)
    sns.set_theme(style="whitegrid", context="notebook")
    envs = list(dict.fromkeys(data["env"]))
    fig, axes = plt.subplots(1, len(envs), figsize=(4.6 * len(envs), 3.8), squeeze=False)
    for ax, env in zip(axes[0], envs):
        sns.lineplot(data=data[data["env"] == env], x="env_steps", y="gt return", hue="method",
                     errorbar=("pi", 100), ax=ax, linewidth=1.6)
        ax.set_title(env)
        ax.set_xlabel("env steps")
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(_steps_label))
        ax.legend(fontsize=8)
    title = f"{sweep.title} ({profile.name} profile)"
    if note:
        title += "\n" + note.upper()
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return out
