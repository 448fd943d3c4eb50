"""The reward landscape of a trajectory (the paper's Figure 3 view): reward per step, per prompt."""

from __future__ import annotations

from pathlib import Path

import pandas as pd


def plot_reward_landscape(table: pd.DataFrame, out: Path, title: str, note: str | None = None):
    """One line per (prompt, noise seed) over the frames of the trajectory, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    from tadpol.io import write_figure

    sns.set_theme(style="whitegrid", context="notebook")
    fig, ax = plt.subplots(figsize=(9, 4.2))
    several_seeds = table["noise_seed"].nunique() > 1
    sns.lineplot(data=table, x="frame", y="reward", hue="prompt",
                 style="noise_seed" if several_seeds else None, ax=ax, linewidth=1.4)
    # Episode boundaries, where the per-episode source noise is redrawn.
    starts = table.loc[(table["step"] == 0) & (table["frame"] > 0), "frame"].unique()
    for frame in starts:
        ax.axvline(frame - 0.5, color="0.6", linewidth=0.8, linestyle=":")
    ax.set_xlabel("frame of the trajectory (dotted: a new episode)")
    ax.set_ylabel("reward")
    ax.set_title(title if not note else f"{title}\n{note.upper()}", fontsize=11)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    write_figure(out, fig, dpi=130)
