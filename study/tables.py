"""Aggregate a sweep's trials into the paper's tables: markdown + csv, with provenance.

    python -m study table table1 [--profile local] [--from-trials]

Numbers come from the trials' own run folders (metrics.jsonl, summary.json), never from Tune's
bookkeeping, so a table equals what its trials logged; the per-trial rows read from them are kept
beside the table (<name>_trials.csv), and `--from-trials` remakes the table from those rows where
the run folders are not. Per trial:

- `best`:  the best ground-truth episode return reached during training. The paper's section 4.4
  reports this measure ("the best performance achieved during training"); its Table 1 numbers look
  like the same measure, so the paper's columns are compared with ours here.
- `final`: the mean ground-truth return of the training episodes in the last 10% of the budget.
- `eval`:  the final deterministic evaluation's mean ground-truth return.
- `distance`, `displacement`: the final evaluation's mean |x_T - x_0| and x_T - x_0 (signed);
  `speed_sum`, `velocity`: its mean sum_t |v_x| and sum_t v_x (Table 2; `table2` says which one
  the paper's "total velocity" is compared with, and why).

Across seeds: mean +- std (sample std; 0 for one seed) and the number of seeds. A cell whose
trials are not all finished says which are missing instead of averaging what is there.
"""

from __future__ import annotations

import datetime
import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from study import paper
from study.run import DEFAULT_RESULTS, is_finished, trial_run_dir
from study.sweep import Profile, Sweep, load_sweep, profile_named, rehearsal_note
from tadpol.rewards.kinds import CONSTANT, DESCRIPTIONS
from tadpol.rewards.pocket.captions import POSTURE, rules_for

# The dog's posture in its final evaluation, by the caption rules of its pocket model
# (tadpol.agents.tdmpc.evaluate): only dog trials have these, and only their tables list them.
DOG_RULES = rules_for("dog-stand")
POSTURE_METRICS = {
    **{key: f"final evaluation, mean {label}" for key, (_, label) in POSTURE.items()},
    **{f"share:{c}": f"share of steps \"{c}\"" for c in DOG_RULES.captions},
}

METRICS = {
    "best": "best gt return during training",
    "final": "mean gt return, last 10% of training",
    "eval": "final deterministic evaluation, mean gt return",
    "distance": "final evaluation, mean distance abs(x_T - x_0)",
    "velocity": "final evaluation, mean sum_t v_x",
    "speed_sum": "final evaluation, mean sum_t abs(v_x)",
    "displacement": "final evaluation, mean x_T - x_0 (signed)",
    "train_displacement": "training episodes, mean x_T - x_0 (signed), last 10% of training",
    "length": "final evaluation, mean episode length",
    "train_length": "training episodes, mean length, last 10% of training",
    "dog_run": "final evaluation, gt dog-run return",
    "dog_walk": "final evaluation, gt dog-walk return",
    "dog_stand": "final evaluation, gt dog-stand return",
    **POSTURE_METRICS,
}
FINAL_FRACTION = 0.1


def trial_metrics(run_dir: Path) -> dict:
    """The per-trial numbers (see module doc) from one finished run folder."""
    from tadpol.agents.metrics import read_rows

    summary = json.loads((run_dir / "summary.json").read_text())
    rows = read_rows(run_dir)
    train_rows = [r for r in rows if r.get("charts/gt_return_max") is not None]
    best = max((r["charts/gt_return_max"] for r in train_rows), default=None)
    total = summary["env_steps"]
    last = [r for r in train_rows if r["env_steps"] >= (1 - FINAL_FRACTION) * total] or train_rows[-1:]
    weights = np.array([r.get("charts/episodes") or 1 for r in last], float)
    final = (float(np.average([r["charts/gt_return_mean"] for r in last], weights=weights))
             if last else None)
    # The stochastic policy's episodes, as trained: a deterministic evaluation of a few episodes
    # can end elsewhere (the mean action of an RPO policy is not what it was trained acting with).
    def last_mean(key):
        values = np.array([np.nan if r.get(key) is None else r[key] for r in last], float)
        logged = ~np.isnan(values)
        return float(np.average(values[logged], weights=weights[logged])) if logged.any() else None
    evaluation = summary.get("final_eval") or {}
    return {
        "best": best, "final": final,
        "eval": evaluation.get("eval/gt_return_mean"),
        "distance": evaluation.get("eval/distance_mean"),
        "velocity": evaluation.get("eval/total_velocity_mean"),
        "speed_sum": evaluation.get("eval/speed_sum_mean"),
        "displacement": evaluation.get("eval/displacement_mean"),
        "train_displacement": last_mean("charts/displacement_mean"),
        "train_length": last_mean("charts/episode_length_mean"),
        "length": evaluation.get("eval/episode_length_mean"),
        # TD-MPC dog runs evaluate the same episodes under each dog task's reward.
        "dog_run": evaluation.get("eval/dog-run_return_mean"),
        "dog_walk": evaluation.get("eval/dog-walk_return_mean"),
        "dog_stand": evaluation.get("eval/dog-stand_return_mean"),
        **{m: evaluation[f"eval/posture/{m}_mean"] for m in POSTURE_METRICS if f"eval/posture/{m}_mean" in evaluation},
        "env_steps": total,
        "note": summary.get("note"),
    }


def collect(sweep: Sweep, profile: Profile, results: Path = DEFAULT_RESULTS) -> pd.DataFrame:
    """One row per trial of the sweep: its keys, whether it finished, and its metrics."""
    rows = []
    for trial in sweep.trials(profile):
        run_dir = trial_run_dir(results, profile, trial)
        row = {"env": trial.env, "method": trial.method, "prompt": trial.prompt,
               "seed": trial.seed, "trial_id": trial.trial_id, "finished": is_finished(run_dir)}
        if row["finished"]:
            row.update(trial_metrics(run_dir))
        rows.append(row)
    return pd.DataFrame(rows)


def trials_file(results: Path, profile: Profile, name: str) -> Path:
    """Where `study table` writes a sweep's trials, one row each: the table's own inputs."""
    return Path(results) / profile.name / f"{name}_trials.csv"


def read_trials(path: Path) -> pd.DataFrame:
    """A trials file as `collect` returns it: `collect`'s rows round-trip through the csv exactly
    (floats are written with every digit), and an empty prompt is None again, as for the methods
    that take none."""
    from tadpol.errors import TadpolError
    from tadpol.io import shown_path

    if not path.exists():
        raise TadpolError(f"no trials file {shown_path(str(path))}: `python -m study table` writes it from the run "
                          "folders, which must be made first (`python -m study run`)")
    trials = pd.read_csv(path, keep_default_na=False, na_values=[""])
    trials["prompt"] = trials["prompt"].astype(object).where(trials["prompt"].notna(), None)
    trials["finished"] = trials["finished"].astype(bool)
    return trials


def aggregate(trials: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """mean, std and n per group and metric; `missing` lists unfinished seeds."""
    out = []
    for keys, group in trials.groupby(by, dropna=False, sort=False):
        keys = keys if isinstance(keys, tuple) else (keys,)
        base = dict(zip(by, keys))
        missing = sorted(group.loc[~group["finished"], "seed"].tolist())
        done = group[group["finished"]]
        for metric in METRICS:
            if metric in POSTURE_METRICS and metric not in trials:
                continue  # not a dog sweep: its tables stay as they were
            values = done[metric].dropna().to_numpy(float) if metric in done else np.array([])
            out.append({**base, "metric": metric,
                        "mean": float(values.mean()) if len(values) and not missing else None,
                        "std": float(values.std(ddof=1)) if len(values) > 1 and not missing
                        else (0.0 if len(values) == 1 and not missing else None),
                        "n": int(len(values)), "missing_seeds": ",".join(map(str, missing))})
    return pd.DataFrame(out)


def _cell(stats: pd.DataFrame, metric: str, digits: int = 1, **keys) -> str:
    sel = stats[(stats["metric"] == metric)]
    for k, v in keys.items():
        sel = sel[sel[k].isna()] if v is None else sel[sel[k] == v]
    if sel.empty:
        return "-"
    row = sel.iloc[0]
    if row["missing_seeds"]:
        return f"missing seeds {row['missing_seeds']}"
    if row["mean"] is None or pd.isna(row["mean"]):
        return "n/a"
    return f"{row['mean']:.{digits}f} ± {row['std']:.{digits}f} (n={row['n']})"


def git_commit() -> str:
    """The checkout's commit, with "+uncommitted" when code or sweeps differ from it.

    Files under results/ are left out of the check: they are this command's own outputs (a
    table written a moment ago must not mark the next one as made from uncommitted code).
    """
    root = Path(__file__).resolve().parents[1]
    try:
        done = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, cwd=root, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--", ".", ":(exclude)results"],
                               capture_output=True, text=True, cwd=root, timeout=10).stdout.strip()
        return done.stdout.strip() + ("+uncommitted" if dirty else "") if done.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance(sweep: Sweep, profile: Profile, trials: pd.DataFrame, command: str | None = None) -> dict:
    steps = sorted(set(trials["env_steps"].dropna().astype(int))) if "env_steps" in trials else []
    return {
        "sweep": str(sweep.path.name), "profile": profile.name,
        "budget_env_steps": steps or [t.steps for t in sweep.trials(profile)][:1],
        "seeds": sorted(int(s) for s in set(trials["seed"])), "commit": git_commit(),
        "date": utc_now(), "command": command or this_command(),
    }


def this_command(argv: list[str] | None = None) -> str:
    """The command line `argv` (default: the running process's arguments, after the program), as
    a person would type it again: `python -m study ...` for the study's CLI."""
    from tadpol.io import shown_path

    args = [shown_path(str(a)) for a in (sys.argv[1:] if argv is None else argv)]
    if argv is not None or sys.argv[0].endswith(("__main__.py", "study")):
        return " ".join(["python -m study", *args])
    return " ".join([sys.argv[0], *args])


def utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")


def describe_machine() -> str:
    """This machine in words (cores, CPU model, memory, GPUs): what a measurement made here is
    a measurement of."""
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    memory_gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    gpus = len(list(Path("/proc/driver/nvidia/gpus").glob("*")))
    return (f"{os.cpu_count()} CPU cores ({model}), {memory_gib:.0f} GiB, "
            + (f"{gpus} NVIDIA GPU(s)" if gpus else "no GPU"))


@dataclass(frozen=True)
class RewardModels:
    """What a sweep's text-reward trials score with: per method, the models' descriptions (per
    env, and prompt where they differ); and whether any is a stand-in (stub, untrained, hand-written)
    or a pocket model, from the specs themselves (tadpol.rewards.profiles), not from the wording."""

    by_method: dict
    stand_in: bool
    pocket: bool

    def notes(self) -> list[str]:
        from tadpol.rewards.profiles import POCKET_NOTE, STAND_IN_NOTE

        return ([STAND_IN_NOTE] if self.stand_in else []) + ([POCKET_NOTE] if self.pocket else [])


def reward_models(sweep: Sweep, profile: Profile) -> RewardModels:
    from study.run import reward_spec_for
    from tadpol.rewards.profiles import describe_model, ensure_default_model, is_stand_in, model_kind

    per_cell: dict[str, dict[str, str]] = {}
    stand_in = pocket = False
    for trial in sweep.trials(profile):
        spec = reward_spec_for(trial, profile)
        if spec is not None:
            # The tiny model a local trial defaulted to is written where it is missing (seeded: the
            # one it ran with), so that a table describes it, and the constants read from its
            # folder, the same on a machine whose cache never held it.
            ensure_default_model(spec)
        several = trial.prompt and len(sweep.prompts.get(trial.env, [])) > 1
        where = trial.env + (f" / \"{trial.prompt}\"" if several else "")
        per_cell.setdefault(trial.method, {})[where] = (
            DESCRIPTIONS.get(trial.reward) or describe_model(spec))
        if spec is not None:
            is_pocket = model_kind(spec) == "pocket"
            pocket |= is_pocket
            stand_in |= is_stand_in(spec) and not is_pocket
    by_method = {}
    for method, by_cell in per_cell.items():
        if len(set(by_cell.values())) == 1:
            by_method[method] = [next(iter(by_cell.values()))]  # the same everywhere: say it once
        else:
            by_method[method] = [f"{where}: {what}" for where, what in by_cell.items()]
    return RewardModels(by_method, stand_in, pocket)


def _header(sweep: Sweep, profile: Profile, prov: dict, models: RewardModels) -> list[str]:
    from tadpol.rewards.profiles import POCKET_NOTE

    rehearsal = rehearsal_note(profile)
    lines = [f"> **{rehearsal}**", ""] if rehearsal else []
    lines += [f"# {sweep.title}", ""]
    if models.stand_in and not rehearsal:
        lines += [f"> **{profile.name} profile: text-reward columns marked stub / untrained below come "
                  "from reward models that know nothing about what a prompt means. They test the "
                  "pipeline, not the paper's claims.**", ""]
    if models.pocket:
        lines += [f"> **{POCKET_NOTE[0].upper() + POCKET_NOTE[1:]}.**", ""]
    lines += [f"- profile: `{prov['profile']}`; budget: {prov['budget_env_steps']} env steps per "
              f"trial; seeds: {prov['seeds']}",
              f"- made by `{prov['command']}` at commit `{prov['commit']}`, {prov['date']}"]
    # The agent settings a profile sets (where the sweep does not set its own) are part of what
    # its numbers mean too; a rehearsal's note above lists its own.
    from_profile = {k: v for k, v in profile.hyperparameters_for(sweep.agent).items()
                    if k not in sweep.hyperparameters}
    if from_profile and not rehearsal:
        lines.append(f"- {sweep.agent} hyperparameters set by the profile, over its preset: "
                     + ", ".join(f"`{k}: {v}`" for k, v in from_profile.items()))
    if sweep.hyperparameters:  # a sweep's own agent settings are part of what its numbers mean
        lines.append(f"- {sweep.agent} hyperparameters set by the sweep, over the profile's preset: "
                     + ", ".join(f"`{k}: {v}`" for k, v in sweep.hyperparameters.items()))
    lines += ["- reward models: " + "; ".join(f"**{m}**: {', '.join(v)}" for m, v in models.by_method.items()),
              ""]
    return lines


def _paper_value(value) -> str:
    """A published number as the paper prints it (paper.py keeps its digits)."""
    return "-" if value is None else repr(value)


def _stat_mean(stats: pd.DataFrame, metric: str, **keys) -> float | None:
    """A cell's mean, or None when the cell is missing, unfinished or n/a."""
    sel = stats[stats["metric"] == metric]
    for k, v in keys.items():
        sel = sel[sel[k].isna()] if v is None else sel[sel[k] == v]
    if sel.empty or sel.iloc[0]["missing_seeds"] or pd.isna(sel.iloc[0]["mean"]):
        return None
    return float(sel.iloc[0]["mean"])


def env_id(sweep: Sweep, env: str) -> str:
    """The task our trials ran, as its suite names it (e.g. Hopper-v4)."""
    from tadpol.envs.gym_mujoco import GYM_TASKS

    if env in GYM_TASKS:
        return f"{GYM_TASKS[env].gym_name}-{sweep.env_options.get('version', 'v5')}"
    return env


def env_version_note(sweep: Sweep, envs) -> str | None:
    """Which task versions ran beside the paper's, and why they differ where they do."""
    pairs = [(env_id(sweep, e), paper.TABLE1[e]["env_version"]) for e in envs if e in paper.TABLE1]
    if not pairs:
        return None
    text = "Tasks: ours " + ", ".join(ours + ("" if ours == theirs else f" (paper: {theirs})")
                                     for ours, theirs in pairs) + "."
    if any(theirs.endswith("-v3") and ours != theirs for ours, theirs in pairs):
        text += (" Gymnasium's v3 tasks need mujoco-py, which no longer installs beside current "
                 "Gymnasium; v4 keeps v3's model, reward and termination on the new mujoco bindings.")
    return text


def method_notes(sweep: Sweep, profile: Profile) -> list[str]:
    """What each text-reward method scores with beyond its model: its noise, form and kappa, from
    the specs (tadpol.rewards.profiles.describe_reward_form); per env where they differ."""
    from study.run import reward_spec_for
    from tadpol.rewards.profiles import describe_reward_form

    forms: dict[str, dict[str, str]] = {}
    for trial in sweep.trials(profile):
        form = describe_reward_form(reward_spec_for(trial, profile))
        if form:
            forms.setdefault(trial.method, {})[trial.env] = form
    lines = []
    for method, by_env in forms.items():
        if len(set(by_env.values())) == 1:
            lines.append(f"**{method}**: {next(iter(by_env.values()))}")
        else:
            lines.append(f"**{method}**: " + "; ".join(f"{env_id(sweep, e)}: {f}" for e, f in by_env.items()))
    return lines


def survival_notes(sweep: Sweep, profile: Profile, stats: pd.DataFrame) -> list[str]:
    """How much of each text reward's ground-truth return staying alive explains: the constant
    reward's `best` beside every text method's, per env (computed from the cells)."""
    survival = [m for m in sweep.methods if m.reward == CONSTANT]
    if not survival:
        return []
    base = survival[0]
    lines = [f"**{base.label}** (1 per step, no frames): on these tasks an episode ends when the "
             "agent falls, so any positive reward per step teaches it to stay alive, and staying "
             "alive earns ground-truth return. A text reward's return beyond this row's is what "
             "its text adds."]
    for env in sweep.envs:
        alive = _stat_mean(stats, "best", env=env, method=base.label)
        if alive is None:
            continue
        parts = []
        for m in sweep.methods:
            value = _stat_mean(stats, "best", env=env, method=m.label)
            if m.takes_prompt and m.runs_on(env, profile) and value:
                parts.append(f"{m.label} {value:.1f} (survival alone reaches {alive / value:.0%} of it)")
        if parts:
            lines.append(f"{env_id(sweep, env)}: best return of survival alone {alive:.1f}; " + "; ".join(parts))
    return lines


def stood_still_notes(sweep: Sweep, profile: Profile, stats: pd.DataFrame) -> list[str]:
    """Text methods whose agents ended where they started, named with the variants that moved."""
    lines = []
    for env in sweep.envs:
        if env not in ("hopper", "walker2d"):
            continue
        still, moved = [], []
        for m in sweep.methods:
            shift = _stat_mean(stats, "displacement", env=env, method=m.label)
            if not m.takes_prompt or shift is None:
                continue
            (still if abs(shift) < STILL_M else moved).append(f"{m.label} ({shift:+.2f} m)")
        if still:
            lines.append(f"{env_id(sweep, env)}: the final evaluation of " + ", ".join(still)
                         + f" ended within {STILL_M} m of its start (standing still, or falling in place)"
                         + ("; moved: " + ", ".join(moved) if moved else "; no text method moved"))
    return lines


def _notes(title: str, items: list[str]) -> list[str]:
    return [f"**{title}**", "", *[f"- {item}" for item in items], ""] if items else []


def table1(sweep: Sweep, profile: Profile, trials: pd.DataFrame) -> tuple[str, pd.DataFrame]:
    stats = aggregate(trials, ["env", "method"])
    metrics = ["best", "final", "eval", "displacement", "length"]
    header = ["Environment", "Method", *[METRICS[m] for m in metrics], "paper's Table 1"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for env in sweep.envs:
        published = paper.TABLE1.get(env, {})
        for m in sweep.methods:
            if not m.runs_on(env, profile):
                continue
            column = m.paper_column or m.label
            paper_cell = (f"{_paper_value(published[column])} ({column})"
                          if column in published and sweep.paper_method(column) is m else "-")
            cells = [env_id(sweep, env), m.label] + [_cell(stats, metric, env=env, method=m.label)
                                                     for metric in metrics] + [paper_cell]
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", *_notes("Notes", [
        "The paper's numbers are compared with our `best` (the best ground-truth episode return "
        "during training): the paper does not say which statistic its Table 1 reports, and its "
        "section 4.4 reports this one (study/paper.py). `final` is the mean over the last "
        f"{int(FINAL_FRACTION * 100)}% of training, `eval` the final deterministic evaluation, "
        "displacement its signed x_T - x_0.",
        *filter(None, [env_version_note(sweep, sweep.envs)]),
        *stood_still_notes(sweep, profile, stats),
        *survival_notes(sweep, profile, stats)]),
        *_notes("Reward forms", method_notes(sweep, profile))]
    return "\n".join(lines).rstrip(), stats


def _cell_rows(sweep: Sweep, env: str, profile: Profile, prefix: str = "") -> list[tuple[str, dict]]:
    """A table's rows for the sweep's (method, prompt) cells on `env` under `profile`: each row's
    label (`prefix`, the method, the prompt in quotes) and the keys _grid selects its stats by."""
    return [(prefix + m.label + (f" / \"{p}\"" if p else ""), {"env": env, "method": m.label, "prompt": p})
            for m, p in sweep.cells(env, profile)]


def _grid(rows: list[tuple[str, dict]], metrics: list[str], stats: pd.DataFrame,
          paper_columns: tuple[tuple[str, dict], ...] = (), digits: int = 1) -> list[str]:
    """A markdown table: one row per (label, selection), one column per metric, then the
    paper's columns (header, {row label: value})."""
    header = ["", *[METRICS[m] for m in metrics]] + [h for h, _ in paper_columns]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for label, keys in rows:
        cells = [label] + [_cell(stats, m, digits=digits, **keys) for m in metrics]
        for _, values in paper_columns:
            cells.append(_paper_value(values.get(label)))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _by_method(sweep: Sweep, published: dict) -> dict:
    """{our method's label: the paper's value} for the methods compared with a paper column."""
    out = {}
    for column, value in published.items():
        method = sweep.paper_method(column)
        if method is not None:
            out[method.label] = value
    return out


def velocity_definition(dt: float) -> str:
    """Why Table 2's "total velocity" is compared with sum_t |v_x|, from the paper's own numbers."""
    ratios = {k: v["total_velocity"] / v["final_distance"] for k, v in paper.TABLE2.items()}
    listed = ", ".join(f"{k} {r:.1f}" for k, r in ratios.items())
    return (f"Total velocity: the paper does not define it. Its velocity / distance ratios are {listed} "
            f"(computed from its Table 2). They are not one constant, so its velocity is no rescaled "
            f"distance: the signed sum sum_t v_x is exactly the displacement / dt, a ratio of 1/dt = "
            f"{1 / dt:.0f} for Walker2d (dt = {dt:g} s) in every row, and negative for a walker going "
            f"backward. Every ratio is above {1 / dt:.0f}, which a sum of speeds always is (sum_t |v_x| "
            ">= |sum_t v_x|) and a signed sum never is. We therefore compare it with sum_t |v_x| over "
            "every step of the evaluation episodes, the simplest sum of speeds along the x axis of the "
            "paper's distance column; the signed displacement and sum_t v_x stand beside it. A speed "
            "that also counts the vertical bob would fit as well: three numbers cannot tell the two apart.")


def table2(sweep: Sweep, profile: Profile, trials: pd.DataFrame) -> tuple[str, pd.DataFrame]:
    from tadpol.envs import make

    stats = aggregate(trials, ["env", "method"])
    env = sweep.envs[0]
    methods = [m for m in sweep.methods if m.runs_on(env, profile)]
    rows = [(m.label, {"env": env, "method": m.label}) for m in methods]
    metrics = ["distance", "displacement", "speed_sum", "velocity", "eval", "best"]
    distance = _by_method(sweep, {k: v["final_distance"] for k, v in paper.TABLE2.items()})
    velocity = _by_method(sweep, {k: v["total_velocity"] for k, v in paper.TABLE2.items()})
    lines = _grid(rows, metrics, stats, paper_columns=(
        ("final x distance (paper, Walker2d-v4)", distance), ("total velocity (paper)", velocity)))
    # The ratio of the two, ours beside the paper's: the measure the definition is chosen by.
    lines[0] = lines[0][:-2] + " | sum abs(v_x) / distance: ours | paper |"
    lines[1] += "---|---|"
    for i, (label, keys) in enumerate(rows):
        speed, dist = _stat_mean(stats, "speed_sum", **keys), _stat_mean(stats, "distance", **keys)
        ours = f"{speed / dist:.1f}" if speed is not None and dist else "-"
        theirs = f"{velocity[label] / distance[label]:.1f}" if label in velocity else "-"
        lines[2 + i] += f" {ours} | {theirs} |"
    e = make(env, **sweep.env_options)
    dt = e.physics.dt
    e.close()
    lines += ["", *_notes("Notes", [
        "Distance, displacement and velocities are the final deterministic evaluation's means; the "
        "paper does not say over which episodes its numbers are taken.",
        velocity_definition(dt),
        *filter(None, [env_version_note(sweep, [env])]),
        *stood_still_notes(sweep, profile, stats),
        *survival_notes(sweep, profile, stats)]),
        *_notes("Reward forms", method_notes(sweep, profile))]
    return "\n".join(lines).rstrip(), stats


def table3(sweep: Sweep, profile: Profile, trials: pd.DataFrame) -> tuple[str, pd.DataFrame]:
    stats = aggregate(trials, ["env", "method"])
    env = sweep.envs[0]
    rows = [(m.label, {"env": env, "method": m.label}) for m in sweep.methods if m.runs_on(env, profile)]
    lines = _grid(rows, ["dog_run", "dog_walk", "dog_stand", "best"], stats, paper_columns=(
        ("gt dog-run return (paper)", _by_method(sweep, paper.TABLE3)),))
    lines += ["", *_notes("Notes", [
        "The paper's Table 3 metric is the ground-truth dog-run reward of the policy trained on "
        "\"a dog walking\"; ours is the final deterministic evaluation's mean return under "
        "dog-run's reward (dog-walk and dog-stand beside it)."]),
        *_notes("Reward forms", method_notes(sweep, profile))]
    return "\n".join(lines).rstrip(), stats


def prompts_table(sweep: Sweep, profile: Profile, trials: pd.DataFrame) -> tuple[str, pd.DataFrame]:
    stats = aggregate(trials, ["env", "method", "prompt"])
    env, method = sweep.envs[0], sweep.methods[0].label
    rows = [(p, {"env": env, "method": method, "prompt": p}) for p in sweep.prompts[env]]
    lines = _grid(rows, ["best", "final", "eval", "distance"], stats,
                  paper_columns=(("best during training (paper, Hopper-v3)", paper.PROMPTS),))
    lines += ["", *_notes("Notes", [n for n in (env_version_note(sweep, [env]),) if n]
                           + ["The paper's column is its section 4.4's best return during training, compared "
                              "with our `best`."]),
              *_notes("Reward forms", method_notes(sweep, profile))]
    return "\n".join(lines).rstrip(), stats


def ablation(sweep: Sweep, profile: Profile, trials: pd.DataFrame) -> tuple[str, pd.DataFrame]:
    stats = aggregate(trials, ["env", "method", "prompt"])
    rows = []
    for env in sweep.envs:
        rows += _cell_rows(sweep, env, profile, prefix=f"{env} / ")
    return "\n".join(_grid(rows, ["best", "final", "train_length", "eval", "length", "distance"], stats)), stats


def random_policy(env: str, env_options: dict, episodes: int = 20, seed: int = 0) -> dict:
    """Ground-truth return and signed displacement of uniform random actions (the floor a learnt
    policy must clear), over `episodes` episodes of the task as trained (termination on)."""
    from tadpol.envs import make

    e = make(env, **env_options)
    returns, displacement = [], []
    try:
        e.action_space.seed(seed)
        for i in range(episodes):
            e.reset(seed=seed + i)
            while True:
                _, _, term, trunc, info = e.step(e.action_space.sample())
                if term or trunc:
                    returns.append(info["episode_return_gt"])
                    displacement.append(info["episode_displacement"])
                    break
    finally:
        e.close()
    return {"best": float(np.max(returns)), "eval": float(np.mean(returns)),
            "displacement": float(np.mean(displacement)), "n": episodes}


# An agent whose episodes (evaluation or training) end within this of its start stood still,
# whatever the sign: a quarter metre over up to 1000 steps is less than the Hopper's foot (0.39 m).
STILL_M = 0.25


def direction_verdict(forward_seeds, backward_seeds) -> str:
    """Whether the agents went the way their prompts say: per-seed signed displacements of the
    "forward" and the "backward" prompt. Means of opposite sign can come from agents that all
    stand still (+-0.01 m), so the claim needs every seed's direction to agree with its prompt,
    and agents that stay within STILL_M of their start are called what they are: all of them,
    or all of one prompt's (then the other prompt's are counted seed by seed)."""
    f, b = np.asarray(forward_seeds, float), np.asarray(backward_seeds, float)
    still = {"forward": (np.abs(f) < STILL_M).all(), "backward": (np.abs(b) < STILL_M).all()}
    if all(still.values()):
        return f"no agent moved (every seed within {STILL_M} m of its start): standing still, whatever the signs"
    if any(still.values()):
        # The prompt whose agents moved, their seeds and the sign of its way; the one that stood.
        moved_side, moved, sign, stood = (("backward", b, -1, "forward") if still["forward"]
                                          else ("forward", f, 1, "backward"))
        ways = int((sign * moved >= STILL_M).sum())
        other = int((sign * moved <= -STILL_M).sum())
        went = "every seed" if ways == len(moved) else f"{ways} of {len(moved)} seeds"
        return (f"the {moved_side} prompt's agents went its way on {went}"
                + (f" and the other way on {other}" if other else "")
                + f"; the {stood} prompt's stood still (every seed within {STILL_M} m of its start)")
    if (f > 0).all() and (b < 0).all():
        # A sign is no direction for an agent that stayed within STILL_M of its start: say so.
        stood = [f"{n} of {len(x)} {side} seeds" for side, x in (("forward", f), ("backward", b))
                 if (n := int((np.abs(x) < STILL_M).sum()))]
        return "opposite signs on every seed" + (
            f", but on {' and '.join(stood)} the agent stood still (within {STILL_M} m of its start)" if stood else "")
    if f.mean() > 0 > b.mean():
        return "opposite signs on average only (seeds disagree)"
    return "NOT opposite signs"


def pocket_table(sweep: Sweep, profile: Profile, trials: pd.DataFrame, random: dict) -> tuple[str, pd.DataFrame]:
    """The miniature of Table 1 and of the prompt study: one row per method and prompt, a random
    policy beside them (`random`: random_policy_rows), and the two checks the pocket models exist
    for, computed from the cells."""
    stats = aggregate(trials, ["env", "method", "prompt"])
    metrics = ["eval", "best", "displacement", "train_displacement", "velocity", "length"]
    lines = []
    for env in sweep.envs:
        rows = _cell_rows(sweep, env, profile)
        grid = _grid(rows, metrics, stats)
        rnd = random[env]
        grid.append(f"| random policy (uniform actions, {rnd['n']} episodes) | {rnd['eval']:.1f} | "
                    f"{rnd['best']:.1f} | {rnd['displacement']:.2f} | {rnd['displacement']:.2f} | - | - |")
        lines += [f"## {env}", "", *grid, ""]

        def mean(metric, method, prompt):
            sel = stats[(stats.metric == metric) & (stats.env == env) & (stats.method == method)  # noqa: B023 - called in this iteration
                        & (stats.prompt == prompt)]
            return None if sel.empty or sel.iloc[0]["missing_seeds"] or pd.isna(sel.iloc[0]["mean"]) \
                else float(sel.iloc[0]["mean"])

        prompts = sweep.prompts.get(env, [])
        forward = next((p for p in prompts if "forward" in p), None)
        backward = next((p for p in prompts if "backward" in p), None)
        for m in sweep.methods:
            if not m.takes_prompt or forward is None:
                continue
            f_eval = mean("eval", m.label, forward)
            checks = []
            # The direction is judged once every seed of both prompts has finished.
            if all(mean("displacement", m.label, p) is not None for p in (forward, backward)):
                def seeds(prompt, column):
                    sel = trials[(trials.env == env) & (trials.method == m.label) & (trials.prompt == prompt)]  # noqa: B023 - called in this iteration
                    return sel.sort_values("seed")[column].to_numpy(float)

                def listed(values) -> str:
                    return ", ".join(f"{x:+.2f}" for x in values)

                for column, where in (("displacement", "final evaluation"),
                                      ("train_displacement", "training episodes, last 10%")):
                    f_seeds, b_seeds = seeds(forward, column), seeds(backward, column)
                    if np.isnan(np.concatenate([f_seeds, b_seeds])).any():
                        continue
                    checks.append(f"{where}: displacement \"{forward}\" {f_seeds.mean():+.2f} (seeds: "
                                  f"{listed(f_seeds)}) vs \"{backward}\" {b_seeds.mean():+.2f} (seeds: "
                                  f"{listed(b_seeds)}): {direction_verdict(f_seeds, b_seeds)}")
            if f_eval is not None:
                checks.append(f"\"{forward}\" eval return {f_eval:.1f} vs random policy {rnd['eval']:.1f} "
                              f"({f_eval / rnd['eval']:.1f}x)")
            if checks:
                lines.append(f"- **{m.label}**: " + "; ".join(checks))
        lines.append("")
    lines += ["`eval` is the final deterministic evaluation (mean over its episodes, then over seeds); "
              "displacement is x_T - x_0, signed (forward positive). The text-reward agents never see the "
              "ground-truth reward; it is only measured."]
    return "\n".join(lines), stats


class UniformActions:
    """A random policy with a TD-MPC module's `act` (actions in [-1, 1], what the planner emits)."""

    def __init__(self, action_dim: int, seed: int):
        self.action_dim, self.rng = action_dim, np.random.default_rng(seed)

    def act(self, obs, state, explore):
        return self.rng.uniform(-1, 1, (1, self.action_dim)).astype(np.float32), state


def random_dog_policy(env: str, env_options: dict, episodes: int = 5, seed: int = 0) -> dict:
    """The final evaluation's numbers (dog task returns, posture) of uniform random actions, on the
    env as the sweep's trials evaluate it (~9 s of CPU)."""
    from tadpol.agents.tdmpc.evaluate import rollout, summarize, tap_dog_rewards
    from tadpol.envs import make

    e = make(env, **{**env_options, "render": False})
    try:
        rows = rollout(UniformActions(e.action_space.shape[0], seed), e, episodes, seed, tap=tap_dog_rewards(e))
    finally:
        e.close()
    out = summarize(rows)
    return {"n": episodes, "dog_run": out["eval/dog-run_return_mean"], "dog_walk": out["eval/dog-walk_return_mean"],
            "dog_stand": out["eval/dog-stand_return_mean"],
            **{m: out[f"eval/posture/{m}_mean"] for m in POSTURE_METRICS}}


# The layouts that show a random policy beside the trials, and how it is rolled out for one env.
RANDOM_POLICIES = {"pocket": random_policy, "pocket-dog": random_dog_policy}


def random_policy_file(results: Path, profile: Profile, name: str) -> Path:
    """Where a table's random-policy rows are recorded, beside its trials file."""
    return Path(results) / profile.name / f"{name}_random_policy.json"


def random_policy_rows(sweep: Sweep, profile: Profile, results: Path, from_trials: bool) -> dict[str, dict]:
    """The random-policy row of each of the sweep's envs, for a layout that shows one
    (RANDOM_POLICIES).

    Rolled out when the table is made from the run folders, and recorded beside the trials file
    (with the commit, date and machine): a table remade from its trials reads the record, so it
    comes out the same on any machine. A rollout alone would not: uniform actions on the dog's
    contact-rich physics give other digits on another machine (5 seeded episodes: dog-stand return
    21.20 on one, 20.70 on another, the same code). A trials file with no record beside it gets
    one, rolled out here."""
    from tadpol.io import write_json

    roll_out = RANDOM_POLICIES[sweep.table]
    path = random_policy_file(results, profile, sweep.name)
    if from_trials and path.exists():
        return _read_random_policy(path, sweep.envs)
    rows = {env: roll_out(env, sweep.env_options) for env in sweep.envs}
    write_json(path, {"rows": rows, "rolled_out": {"commit": git_commit(), "date": utc_now(),
                                                   "machine": describe_machine()}})
    return rows


def _read_random_policy(path: Path, envs: list[str]) -> dict[str, dict]:
    from tadpol.errors import TadpolError
    from tadpol.io import shown_path

    again = "delete it, and the table rolls the random policy out again"
    try:
        rows = json.loads(path.read_text())["rows"]
        numbers = all(isinstance(v, (int, float)) for env in envs for v in rows[env].values())
    except (ValueError, KeyError, TypeError, AttributeError) as error:
        raise TadpolError(f"{shown_path(str(path))} is not a random-policy record of {', '.join(envs)} "
                          f"({type(error).__name__}: {error}); {again}") from None
    if not numbers:
        raise TadpolError(f"{shown_path(str(path))} holds a random-policy row that is not all numbers; {again}")
    return rows


def prompt_posture_checks(sweep: Sweep, trials: pd.DataFrame, env: str) -> list[str]:
    """Whether each prompt's agents end in the posture it names more than the other prompts' agents
    do, seed by seed: the share of final-evaluation steps its caption names, and the state quantity
    that caption's measure reads (torso height for standing, pitch for the hind legs, abs(roll) for
    rolling, speed for walking)."""
    from tadpol.rewards.pocket.captions import resolve_prompt

    prompts = sweep.prompts.get(env, [])
    aliases = dict(DOG_RULES.aliases)
    quantity_of = {m.caption: m.quantity for m in DOG_RULES.selection_measures}
    posture_of_quantity = {quantity: key for key, (quantity, _) in POSTURE.items()}
    lines = []
    for m in sweep.methods:
        if not m.takes_prompt:
            continue
        done = trials[(trials.env == env) & (trials.method == m.label) & trials.finished]
        for prompt in prompts:
            caption = resolve_prompt(prompt, DOG_RULES.captions, aliases)
            columns = [(f"share:{caption}", f"share of steps \"{caption}\""),
                       (posture_of_quantity[quantity_of[caption]],
                        POSTURE[posture_of_quantity[quantity_of[caption]]][1])]
            parts = []
            for column, name in columns:
                if column not in done:
                    continue
                wins, seeds = [], []
                # A share of steps near 0 is counted in thousandths: at two decimals a win by a
                # step or two would read "0.00 vs 0.00".
                digits = 3 if column.startswith("share:") else 2
                for seed, group in done.groupby("seed"):
                    own = group.loc[group.prompt == prompt, column]
                    others = group.loc[group.prompt != prompt, column].dropna()
                    if own.empty or others.empty or own.isna().all():
                        continue
                    seeds.append(f"seed {seed}: {own.iloc[0]:.{digits}f} vs "
                                 f"{', '.join(f'{v:.{digits}f}' for v in others)}")
                    wins.append(bool(own.iloc[0] > others.max()))
                if wins:
                    parts.append(f"{name}: higher than every other prompt's agent on {sum(wins)} of {len(wins)} "
                                 f"seeds ({'; '.join(seeds)})")
            if parts:
                lines.append(f"**{m.label} / \"{prompt}\"**: " + "; ".join(parts))
    return lines


def pocket_dog_table(sweep: Sweep, profile: Profile, trials: pd.DataFrame, random: dict) -> tuple[str, pd.DataFrame]:
    """TD-MPC on the dog from its pocket model's reward, one row per method and prompt, a random
    policy beside them (`random`: random_policy_rows): the dog task returns, the posture its final
    evaluation held, and whether each prompt's agents hold the posture it names more than the other
    prompts' agents do."""
    stats = aggregate(trials, ["env", "method", "prompt"])
    env = sweep.envs[0]
    rows = _cell_rows(sweep, env, profile)
    returns = ["dog_stand", "dog_walk", "dog_run"]
    shares = [f"share:{c}" for c in DOG_RULES.captions]
    rnd = random[env]
    random_label = f"random policy (uniform actions, {rnd['n']} episodes)"
    lines = ["## Returns and posture", "", *_grid(rows, [*returns, *POSTURE], stats, digits=2),
             f"| {random_label} | " + " | ".join(f"{rnd[m]:.2f}" for m in [*returns, *POSTURE]) + " |",
             "", "## Share of the final evaluation's steps each caption names", "",
             *_grid(rows, shares, stats, digits=2),
             f"| {random_label} | " + " | ".join(f"{rnd[m]:.2f}" for m in shares) + " |", ""]
    lines += _notes("Does each prompt's agent hold the posture it names?", prompt_posture_checks(sweep, trials, env))
    lines += ["The posture columns read the dog's torso by the caption rules of its pocket model "
              "(models/pocket/dog-stand-pair/README.md): torso height, pitch (nose up positive) and "
              "abs(roll) (0 upright, about 1.57 on its side, 3.14 on its back) and forward velocity, "
              "each the mean over every step of the final evaluation's episodes; the shares do not sum to "
              "1 where a step fits no caption. The text-reward agents never see a ground-truth reward: "
              "the dog task returns are only measured."]
    return "\n".join(lines), stats


def reference_table(sweep: Sweep, profile: Profile, trials: pd.DataFrame) -> tuple[str, pd.DataFrame]:
    """The agent checked on its own: Hopper on the env's reward, one row per seed and
    their mean, beside CleanRL's published PPO and CleanRL's RPO run on this kind of machine.
    CleanRL's `final` is the same measure as ours at 1M steps (the last 100k steps' episodes)."""
    stats = aggregate(trials, ["env", "method"])
    env, method = sweep.envs[0], sweep.methods[0].label
    metrics = ("best", "final", "eval")
    header = ["run", *[METRICS[m] for m in metrics], "env steps"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]

    def fmt(value) -> str:
        return "-" if value is None or pd.isna(value) else f"{value:.1f}"

    ours = trials[(trials.env == env) & (trials.method == method)].sort_values("seed")
    for row in ours.itertuples():
        cells = [fmt(getattr(row, m)) if row.finished else "not finished" for m in metrics]
        lines.append(f"| ours, RPO, seed {row.seed} | " + " | ".join(cells)
                     + f" | {int(row.env_steps) if row.finished else '-'} |")
    lines.append("| **ours, mean +- std** | " + " | ".join(_cell(stats, m, env=env, method=method)
                                                         for m in metrics) + " | |")
    for seed, ref in paper.CLEANRL_RPO_HOPPER_1M.items():
        lines.append(f"| CleanRL RPO (alpha 0.5), Hopper-v4, seed {seed}, run on a 2-core machine | "
                     f"{ref['best']:.1f} | {ref['final']:.1f} | - | 1000000 |")
    ppo = paper.CLEANRL_PPO_HOPPER_1M
    lines.append(f"| CleanRL PPO, Hopper-v4, published | - | {ppo['final']:.0f} +- {ppo['final_std']:.0f} | - "
                 "| 1000000 |")
    if env in paper.TABLE1:
        lines.append(f"| the paper's Table 1, Environment Reward ({paper.TABLE1[env]['env_version']}) | "
                     f"{paper.TABLE1[env]['Environment Reward']:.2f} | - | - | 1000000 |")
    lines += ["", f"`final` is the mean ground-truth return of the training episodes in the last "
              f"{int(FINAL_FRACTION * 100)}% of the budget (the last 100k of 1M steps, CleanRL's measure "
              "too), `best` the best training episode, `eval` the final deterministic evaluation. "
              "Ours run the env as tadpol registers it (Gymnasium v5 unless told); CleanRL's "
              "rows ran Hopper-v4."]
    return "\n".join(lines), stats


LAYOUTS = {"table1": table1, "table2": table2, "table3": table3, "prompts": prompts_table, "ablation": ablation,
           "pocket": pocket_table, "pocket-dog": pocket_dog_table, "reference": reference_table}


def write_table(name: str, profile_name: str = "local", results: Path = DEFAULT_RESULTS,
                seeds=None, from_trials: bool = False, command: str | None = None) -> Path:
    """Aggregate a sweep's trials into results/<profile>/<sweep name>.md and .csv, beside the
    trials themselves (<name>_trials.csv), their learning curves and, for a sweep that films its
    policies, their contact sheet.

    `name` is a sweep name (sweeps/<name>.yaml) or the path of a sweep file. `from_trials`: the
    trials are read from the trials file a run's `study table` wrote, not from the run folders
    (a table can be remade where its runs are not: they stay on the machine that ran them); the
    curves png is drawn again from the curves csv beside it (left as it is), the contact sheet
    left as it is (it is cut from the runs' films), a random policy's row read from its record
    (random_policy_rows). `command`: the
    command line the table records as the one that remakes it (default: the running process's)."""
    from study.sweep import SWEEPS_DIR
    from tadpol.io import atomic_path, write_text

    path = Path(name) if name.endswith((".yaml", ".yml")) else SWEEPS_DIR / f"{name}.yaml"
    sweep = load_sweep(path)
    name = sweep.name
    profile = profile_named(profile_name)
    trials = read_trials(trials_file(results, profile, name)) if from_trials else collect(sweep, profile, results)
    if seeds:
        trials = trials[trials["seed"].isin(seeds)].reset_index(drop=True)  # a reduced grid
    layout = LAYOUTS.get(sweep.table)
    if layout is None:
        from tadpol.errors import TadpolError

        raise TadpolError(f"no table layout for {sweep.table!r} yet; known: {', '.join(LAYOUTS)}")
    models = reward_models(sweep, profile)  # first: it writes the missing tiny models the layout describes
    # The layouts with a random policy's row get it (recorded beside the trials: random_policy_rows).
    beside = ({"random": random_policy_rows(sweep, profile, results, from_trials)}
              if sweep.table in RANDOM_POLICIES else {})
    body, stats = layout(sweep, profile, trials, **beside)
    prov = provenance(sweep, profile, trials, command)
    missing = trials[~trials["finished"]]
    lines = _header(sweep, profile, prov, models) + [body]
    if len(missing):
        lines += ["", f"**{len(missing)} of {len(trials)} trials are missing** (not finished): "
                  + ", ".join(f"{r.env}/{r.method}" + (f"/\"{r.prompt}\"" if isinstance(r.prompt, str) else "")
                              + f"/seed {r.seed}" for r in missing.itertuples())]
    out_dir = Path(results) / profile.name
    if sweep.video_frames:
        from study.plots import policy_sheet

        sheet = out_dir / f"{name}_sheet.png"
        if not from_trials:
            sheet = policy_sheet(sweep, profile, Path(results), sheet)
        if sheet is not None and sheet.exists():
            lines += ["", f"Final policies: [{sheet.name}]({sheet.name}), frames of each finished trial's film "
                      "(its run folder's video.mp4, the planner's mean action on one episode) at a tenth, three "
                      "tenths, ... of its length; a label is the trial, its seed and the frame's index."]
    md = out_dir / f"{name}.md"
    write_text(md, "\n".join(lines) + "\n")
    stats = stats.assign(**{k: str(v) for k, v in prov.items()})
    if profile.rehearses:
        stats.insert(0, "rehearsal", rehearsal_note(profile))  # the first column says so
    with atomic_path(out_dir / f"{name}.csv") as tmp:
        stats.to_csv(tmp, index=False)
    from study.plots import learning_curves, redraw_curves

    curves = ("gt return", "displacement x_T - x_0") if sweep.table in ("pocket", "table2") else ("gt return",)
    if from_trials:
        redraw_curves(sweep, profile, out_dir / f"{name}_curves.png", curves)  # from <name>_curves.csv
        return md
    with atomic_path(trials_file(results, profile, name)) as tmp:
        trials.to_csv(tmp, index=False)
    note = rehearsal_note(profile) or "; ".join(models.notes()) or None
    learning_curves(sweep, profile, Path(results), out_dir / f"{name}_curves.png",
                    note=note, curves=curves)
    return md
