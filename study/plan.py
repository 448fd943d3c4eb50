"""What a sweep will run under a profile, before anything runs: `python -m study plan SWEEP`.

    python -m study plan sweeps/table3.yaml --profile paper

Lists the trials (env, method, reward model, prompt, seeds, budget, finished or not), the reward
services the driver would create (one per model, and the GPUs each reserves), the resources the
sweep asks of a cluster, per reward model whether its weights are on this machine, and what the
sweep will cost on a cluster of `--gpus` cards of a kind (`--card`; study/cost.py): frames scored
and FLOPs per model, GPU memory per service, GPU-hours and wall-clock. Nothing is trained or
loaded: it is the check to make on a laptop before `ray job submit`. Several sweeps make one
report with their totals on top; `--out FILE` writes it (atomically) as well as printing it:

    python -m study plan sweeps/*.yaml --profile paper --gpus 8 --card h100 --out results/paper/plan.md
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from study.cost import NOTES, Cluster, CostPlan, card_lines, cost_plan, total_lines
from study.run import is_finished, reward_spec_for, service_specs, settings_for, trial_run_dir, uses_service
from study.sweep import PROFILES_FILE, Profile, Trial, load_sweep, profile_named
from tadpol.io import shown_path


@dataclass(frozen=True)
class ModelCheck:
    family: str
    model: str        # what the spec resolves to: hub id, open_clip arch/tag, or a folder
    kind: str         # tadpol.rewards.profiles.model_kind
    here: str         # 'yes', 'no' or a short reason ('written on first use', ...)


def weights_here(spec) -> str:
    """Whether the model a spec scores with can be loaded on this machine without a download."""
    from tadpol.rewards.hub import looks_like_path
    from tadpol.rewards.profiles import model_kind

    kind = model_kind(spec)
    if kind == "stub":
        return "no weights needed"
    if spec.family == "text2reward":
        return "reward code in the repository" if kind == "stand-in" else "generated reward code"
    model = spec.resolved_model
    if model is None:
        return "no weights needed"
    if os.path.isdir(model):
        return "yes (folder)"
    if kind == "tiny":
        return "written on first use"
    if looks_like_path(model):
        return "no: folder does not exist"
    from tadpol.errors import TadpolError

    try:
        # The loaders' own offline lookups, so the plan says what a run would find.
        if spec.family == "clip":
            from tadpol.rewards.clip_reward import resolve_offline

            resolve_offline(model)
        elif spec.family == "liv":
            from tadpol.rewards.liv_reward import locate_offline

            locate_offline(model)
        else:
            # A diffusers checkpoint has no lookup short of loading it: probe the file every
            # snapshot of that layout holds.
            from huggingface_hub import try_to_load_from_cache

            if not isinstance(try_to_load_from_cache(model, "model_index.json"), str):
                return _not_cached("not in the local hub cache")
    except TadpolError as error:  # MissingModelError: the loader's one-line reason
        return _not_cached(str(error).split("; ")[0])
    except Exception as error:  # noqa: BLE001 - a plan reports, it never fails on a cache probe
        return f"unknown ({type(error).__name__})"
    return "yes (hub cache)"


def _not_cached(reason: str) -> str:
    # Runs load cached weights only (tadpol.rewards.hub): the nodes must have them beforehand.
    return f"no: {reason}; put it in the hub cache of the nodes that score"


def plan(sweep_path: str | Path, profile_name: str, results: Path, cluster: Cluster | None = None,
         service_replicas: int | None = None) -> str:
    """The plan of one sweep as markdown text (the trial settings are validated on the way)."""
    title, body, _ = sweep_plan(sweep_path, profile_name, results, cluster or Cluster.create(),
                                service_replicas)
    return "\n".join([f"# {title}", ""] + body + ["", "## how the cost is counted", ""]
                      + [f"- {note}" for note in NOTES] + [""] + card_lines()) + "\n"


def plans(sweep_paths: list, profile_name: str, results: Path, cluster: Cluster | None = None,
          service_replicas: int | None = None) -> str:
    """One report of several sweeps: their totals, then each sweep's plan. Every sweep is planned
    (and every refusal raised) before any text is returned."""
    cluster = cluster or Cluster.create()
    # `sweeps/*.yaml` names the profiles file too: it is no sweep.
    sweep_paths = [p for p in sweep_paths if Path(p).resolve() != PROFILES_FILE.resolve()]
    parts = [sweep_plan(path, profile_name, results, cluster, service_replicas) for path in sweep_paths]
    costs: list[CostPlan] = [cost for _, _, cost in parts]
    lines = [f"# plan: {len(parts)} sweep(s), profile {profile_name}, {cluster.gpus} x {cluster.card_name}", "",
             "Totals per sweep (sweeps run one after another, so the wall-clock adds up; GPU-hours are "
             "the scoring's, see each sweep's cost section):", ""] + total_lines(costs)
    for title, body, _ in parts:
        lines += ["", f"## {title}", ""] + body
    lines += ["", "## how the cost is counted", ""] + [f"- {note}" for note in NOTES] + [""] + card_lines()
    return "\n".join(lines) + "\n"


def sweep_plan(sweep_path: str | Path, profile_name: str, results: Path, cluster: Cluster,
               service_replicas: int | None = None) -> tuple[str, list[str], CostPlan]:
    """(title, markdown lines, cost) of one sweep's plan, its services with `service_replicas`
    actors each (None: the profile's)."""
    from tadpol.rewards.kinds import DESCRIPTIONS
    from tadpol.rewards.profiles import describe_model, model_kind

    sweep = load_sweep(sweep_path)
    profile: Profile = sweep.profile_for(profile_named(profile_name)).with_run_options(
        service_replicas=service_replicas)
    trials: list[Trial] = sweep.trials(profile)
    for trial in trials:
        settings_for(trial, profile)  # the same validation `study run` does first
    cost = cost_plan(sweep, profile, trials, results, cluster)  # refuses a cluster too small
    title = f"plan: sweep {sweep.name} ({sweep.title}), profile {profile.name}"
    if not trials:
        elsewhere = sorted({p for m in sweep.methods for p in (m.profiles or ())})
        return title, [f"no trials under profile {profile.name}: every method of the sweep runs under "
                       f"{', '.join(elsewhere) or 'other profiles'} only"], cost
    finished = {t.trial_id: is_finished(trial_run_dir(results, profile, t)) for t in trials}

    groups: dict[tuple, list[Trial]] = {}
    for trial in trials:
        groups.setdefault((trial.env, trial.method, trial.prompt), []).append(trial)
    lines = [f"{len(trials)} trials, {sum(finished.values())} finished before, "
             f"{sum(not f for f in finished.values())} to run; agent {sweep.agent}; "
             f"{sum(t.steps for t in trials):,} env steps in all", "",
             "| env | method | reward model | prompt | seeds | steps each | finished |",
             "|---|---|---|---|---|---|---|"]
    in_runner: list[str] = []  # state rewards: scored in the env runners, no service

    def describe(reward, spec) -> str:
        return DESCRIPTIONS.get(reward) or describe_model(spec)

    for (env, method, prompt), group in groups.items():
        spec = reward_spec_for(group[0], profile)
        lines.append(f"| {env} | {method} | {describe(group[0].reward, spec)} | {prompt or '-'} | "
                     f"{', '.join(str(t.seed) for t in group)} | {group[0].steps:,} | "
                     f"{sum(finished[t.trial_id] for t in group)}/{len(group)} |")
        if spec is not None and not uses_service(spec) and method not in in_runner:
            in_runner.append(method)
    services = {name: ModelCheck(spec.family, shown_path(spec.resolved_model or "-"), model_kind(spec),
                                 weights_here(spec))
                for name, spec in service_specs(trials, profile).items()}

    gpus = profile.gpus_reserved(len(services))
    lines += ["", f"reward services: {len(services)} (one per reward model, shared by every trial), "
              f"{profile.service_reservation()} each", ""]
    if services:
        lines += ["| service | family | model | kind | weights on this machine |", "|---|---|---|---|---|"]
        lines += [f"| {name} | {m.family} | {m.model} | {m.kind} | {m.here} |"
                  for name, m in services.items()]
        lines.append("")
    if in_runner:
        lines += [f"scored in the env runners, no service: {', '.join(in_runner)} (a state "
                  "reward's function)", ""]
    concurrent = profile.max_concurrent_trials or "as many as fit"
    lines.append(f"resources: each trial reserves {profile.trial_cpus:g} CPU; trials at once: "
                 f"{concurrent}; the services reserve {gpus:g} GPU in all"
                 + (f" (`study run` refuses a cluster with fewer GPUs than {gpus:g} unless given "
                    "--wait-for-gpus)" if gpus else ""))
    if profile.stand_in:
        lines.append("note: this profile's text rewards come from stub, tiny or pocket models: "
                     "they test the pipeline, not the paper's claims")
    lines += [""] + cost.lines()
    return title, lines, cost


def write_plan(out: str | Path, text: str) -> Path:
    """Write a plan's markdown at `out` in one rename (tadpol.io): never a half file."""
    from tadpol.io import write_text

    write_text(out, text)
    return Path(out)
