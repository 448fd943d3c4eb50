"""What a sweep will run under a profile, before anything runs: `python -m study plan SWEEP`.

    python -m study plan sweeps/table3.yaml --profile paper

Lists the trials (env, method, reward model, prompt, seeds, budget, finished or not), the reward
services the driver would create (one per model, and the GPUs each reserves), the resources the
sweep asks of a cluster, and, per reward model, whether its weights are on this machine. Nothing
is trained, loaded or written: it is the check to make on a laptop before `ray job submit`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from study.run import (is_finished, reward_spec_for, service_specs, settings_for, trial_run_dir,
                       uses_service)
from study.sweep import Profile, Trial, load_sweep, profile_named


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


def plan(sweep_path: str | Path, profile_name: str, results: Path) -> str:
    """The plan as markdown text (the trial settings are validated on the way)."""
    from tadpol.rewards.profiles import describe_model, model_kind

    sweep = load_sweep(sweep_path)
    profile: Profile = sweep.profile_for(profile_named(profile_name))
    trials: list[Trial] = sweep.trials(profile)
    for trial in trials:
        settings_for(trial, profile)  # the same validation `study run` does first
    finished = {t.trial_id: is_finished(trial_run_dir(results, profile, t)) for t in trials}

    groups: dict[tuple, list[Trial]] = {}
    for trial in trials:
        groups.setdefault((trial.env, trial.method, trial.prompt), []).append(trial)
    lines = [f"# plan: sweep {sweep.name} ({sweep.title}), profile {profile.name}", "",
             f"{len(trials)} trials, {sum(finished.values())} finished before, "
             f"{sum(not f for f in finished.values())} to run; agent {sweep.agent}; "
             f"{sum(t.steps for t in trials):,} env steps in all", "",
             "| env | method | reward model | prompt | seeds | steps each | finished |",
             "|---|---|---|---|---|---|---|"]
    in_runner: list[str] = []  # state rewards: scored in the env runners, no service
    for (env, method, prompt), group in groups.items():
        spec = reward_spec_for(group[0], profile)
        lines.append(f"| {env} | {method} | {describe_model(spec)} | {prompt or '-'} | "
                     f"{', '.join(str(t.seed) for t in group)} | {group[0].steps:,} | "
                     f"{sum(finished[t.trial_id] for t in group)}/{len(group)} |")
        if spec is not None and not uses_service(spec) and method not in in_runner:
            in_runner.append(method)
    services = {name: ModelCheck(spec.family, spec.resolved_model or "-", model_kind(spec),
                                 weights_here(spec))
                for name, spec in service_specs(trials, profile).items()}

    gpus = profile.service_gpus * len(services)
    lines += ["", f"reward services: {len(services)} (one per reward model, shared by every trial), "
              f"{profile.service_gpus:g} GPU each", ""]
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
    return "\n".join(lines) + "\n"
