"""Plots next to the tables: ground-truth learning curves per method (seaborn, PNG), and the
numbers they draw (csv)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pandas as pd

from study.run import trial_run_dir
from study.sweep import Profile, Sweep
from tadpol.io import write_figure


def _steps_label(value, _position) -> str:
    return f"{value / 1e6:g}M" if value >= 1e6 else f"{value / 1e3:g}k" if value >= 1e3 else f"{value:g}"


CURVES_DPI = 120
CURVES = {"gt return": "charts/gt_return_mean", "displacement x_T - x_0": "charts/displacement_mean"}


def curve_rows(sweep: Sweep, profile: Profile, results: Path, curves: tuple[str, ...] = ("gt return",)) -> pd.DataFrame:
    """The learning curves' data in long form, one row per training iteration of every trial:
    env, method, prompt, line (the legend's label: the method, and its prompt where an env has
    several), seed, env_steps, and one column per curve (CURVES). Empty when no trial has run."""
    from tadpol.agents.metrics import read_rows

    rows = []
    for trial in sweep.trials(profile):
        run_dir = trial_run_dir(results, profile, trial)
        several = len(sweep.prompts.get(trial.env, [])) > 1 and trial.prompt is not None
        line = f"{trial.method} / \"{trial.prompt}\"" if several else trial.method
        for r in read_rows(run_dir):
            if r.get("charts/gt_return_mean") is not None:
                rows.append({"env": trial.env, "method": trial.method, "prompt": trial.prompt, "line": line,
                             "seed": trial.seed, "env_steps": r["env_steps"],
                             **{name: r.get(CURVES[name]) for name in curves}})
    return pd.DataFrame(rows, columns=["env", "method", "prompt", "line", "seed", "env_steps", *curves])


def draw_curves(data: pd.DataFrame, curves: tuple[str, ...], title: str, note: str | None = None):
    """One panel per env and curve: training episodes' mean (over seeds; band = spread) vs env
    steps, one line per `line` label (curve_rows' columns). Returns the matplotlib figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
    import seaborn as sns

    sns.set_theme(style="whitegrid", context="notebook")
    envs = list(dict.fromkeys(data["env"]))
    fig, axes = plt.subplots(len(curves), len(envs), figsize=(5.6 * len(envs), 3.8 * len(curves)),
                             squeeze=False)
    for i, curve in enumerate(curves):
        for ax, env in zip(axes[i], envs):
            sns.lineplot(data=data[data["env"] == env].dropna(subset=[curve]), x="env_steps", y=curve,
                         hue="line", errorbar=("pi", 100), ax=ax, linewidth=1.6)
            ax.set_title(env)
            ax.set_xlabel("env steps")
            ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(_steps_label))
            ax.legend(fontsize=7)
    width = int(11 * fig.get_figwidth())  # characters that fit across the figure at this font size
    title = textwrap.fill(title, width)
    if note:
        title += "\n" + textwrap.fill(note.upper(), width)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def learning_curves(sweep: Sweep, profile: Profile, results: Path, out: Path,
                    note: str | None = None, curves: tuple[str, ...] = ("gt return",)) -> Path | None:
    """The learning curves (draw_curves) as `out` (png) and the data they draw beside it
    (curve_rows, as `out` with .csv: a reader can replot them without rerunning). A note (stand-in
    models, a rehearsal) goes in the title and in the csv's first column."""
    from tadpol.io import atomic_path

    data = curve_rows(sweep, profile, results, curves)
    if data.empty:
        return None
    write_figure(out, draw_curves(data, curves, f"{sweep.title} ({profile.name} profile)", note), CURVES_DPI)
    if note:
        data.insert(0, "note", note)
    with atomic_path(Path(out).with_suffix(".csv")) as tmp:
        data.to_csv(tmp, index=False)
    return out


def redraw_curves(sweep: Sweep, profile: Profile, out: Path, curves: tuple[str, ...] = ("gt return",)) -> Path | None:
    """`learning_curves`' png drawn again from the data it wrote beside it (`out` with .csv), which
    is left as it is: the curves of trials whose run folders are elsewhere. None without that file."""
    source = Path(out).with_suffix(".csv")
    if not source.exists():
        return None
    data = pd.read_csv(source, keep_default_na=False, na_values=[""])
    note = str(data["note"].iloc[0]) if "note" in data and len(data) else None
    write_figure(out, draw_curves(data.drop(columns=["note"], errors="ignore"), curves,
                                  f"{sweep.title} ({profile.name} profile)", note), CURVES_DPI)
    return out


def short_name(trial) -> str:
    """A trial's name short enough to label a frame: its prompt without "a dog" and the words a
    caption repeats, or its method."""
    if not trial.prompt:
        return "env reward" if trial.reward == "gt" else trial.method[:14]
    text = trial.prompt.removeprefix("a dog ")
    return text.replace("standing on its hind legs", "hind legs").replace("rolling on the ground", "rolling")


def policy_sheet(sweep: Sweep, profile: Profile, results: Path, out: Path,
                 fractions=(0.1, 0.3, 0.5, 0.7, 0.9)) -> Path | None:
    """A contact sheet of every finished trial's final policy: the frames of its film (the run
    folder's video.mp4, `video_frames` in the sweep) at `fractions` of its length, one row per
    trial, each frame labelled with the trial and its frame index. None when no trial has a film."""
    import imageio.v2 as imageio
    from PIL import Image

    from study.run import is_finished
    from tadpol.envs.sheet import contact_sheet
    from tadpol.io import atomic_path

    tiles = {}
    for trial in sweep.trials(profile):
        run_dir = trial_run_dir(results, profile, trial)
        film = run_dir / "video.mp4"
        if not (is_finished(run_dir) and film.exists()):
            continue
        frames = imageio.mimread(film, memtest=False)
        for fraction in fractions:
            i = min(int(fraction * len(frames)), len(frames) - 1)
            tiles[f"{short_name(trial)} s{trial.seed} t={i}"] = frames[i]
    if not tiles:
        return None
    with atomic_path(out) as tmp:
        Image.fromarray(contact_sheet(tiles, columns=len(fractions))).save(tmp)
    return out
