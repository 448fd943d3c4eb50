"""Run a sweep as one named Tune experiment, resumably.

    python -m study run sweeps/table1.yaml [--profile paper] [--results DIR]

Each trial is one `tadpol.agents.train.train` run whose run folder lives at a stable place,
`<results>/<profile>/runs/<sweep>/<trial id>/`, outside Tune's own trial folders, so that

- a finished trial (its summary.json exists) is never run again, whatever Tune remembers;
- an interrupted trial (driver killed, Ctrl-C, a crashed worker) resumes from its own last
  checkpoint (`train(..., resume=True)`), and an errored one is retried;
- the tables read the trials' own files, so their numbers are the trials' numbers.

The reward services for the sweep's reward models are created once by the driver, before any
trial starts; every trial finds them by name (tadpol.service), so a sweep over prompts and noise
levels loads each model once.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from contextlib import contextmanager
from pathlib import Path

from study.sweep import EVAL_OVERRIDES, Profile, Sweep, Trial, load_sweep, profile_named

# What Tune's progress display shows per trial (short names: they are table headers).
PROGRESS_KEYS = {"env_steps": "env_steps", "charts/gt_return_mean": "gt_return",
                 "charts/text_return_mean": "text_return", "eval/gt_return_mean": "eval_return",
                 "charts/env_steps_per_s": "steps_per_s"}
DEFAULT_RESULTS = Path(__file__).resolve().parent.parent / "results"


def runs_dir(results: Path, profile: Profile, sweep_name: str) -> Path:
    return Path(results) / profile.name / "runs" / sweep_name


def trial_run_dir(results: Path, profile: Profile, trial: Trial) -> Path:
    return runs_dir(results, profile, trial.sweep) / trial.trial_id


def is_finished(run_dir: Path) -> bool:
    return (run_dir / "summary.json").exists()


def reward_spec_for(trial: Trial, profile: Profile):
    """The RewardSpec a text-reward trial trains on (None for gt, none and constant)."""
    from tadpol.rewards.kinds import NON_TEXT_REWARDS

    if trial.reward in NON_TEXT_REWARDS:
        return None
    from tadpol.rewards.spec import RewardSpec

    return RewardSpec(family=trial.reward, prompt=trial.prompt, profile=profile.reward_profile,
                      seed=trial.seed, **trial.spec_options())


def settings_for(trial: Trial, profile: Profile):
    """The trial's RunSettings, from its agent (tadpol.agents.registry): the profile's preset for
    that agent where it names one (Profile.preset_for), else the agent's default, with the
    sweep's hyperparameters over it."""
    from tadpol.agents.registry import agent_named
    from tadpol.rewards.shaping import ShapingSpec

    agent = agent_named(trial.agent)
    settings = agent.settings(
        env=trial.env, reward=trial.reward, prompt=trial.prompt, steps=trial.steps,
        seed=trial.seed, preset=profile.preset_for(agent.name), overrides=trial.hyperparameters,
        reward_spec=reward_spec_for(trial, profile), shaping=ShapingSpec(**trial.shaping),
        render={"size": profile.frame_size}, env_options=trial.env_options,
        eval_every=profile.eval_every, eval_episodes=profile.eval_episodes)
    # A budget that trains nothing (TD-MPC's random seed steps) would make every method's
    # training columns one random policy's.
    problem = agent.budget_problem(settings)
    if problem:
        from study.sweep import SweepError

        raise SweepError(f"sweep {trial.sweep}, profile {profile.name}: {problem} per trial; "
                         "give the profile more steps in the sweep file")
    return settings


def run_trial(config: dict) -> None:
    """The Tune function trainable: train one trial into its stable run folder."""
    from ray import tune

    trial = Trial(**config["trial"])
    # The sweep's own evaluation cadence (Sweep.profile_for), resolved by the driver.
    profile = dataclasses.replace(profile_named(config["profile"]), **config.get("evaluation", {}))
    run_dir = Path(config["run_dir"])
    if is_finished(run_dir):
        summary = json.loads((run_dir / "summary.json").read_text())
        tune.report({"env_steps": summary["env_steps"], "done_before": True})
        return
    resume = (run_dir / "config.json").exists()
    if resume:
        from tadpol.agents.train import latest_checkpoint

        if latest_checkpoint(run_dir) is None:
            # Killed before its first checkpoint: nothing to resume, start the trial afresh.
            import shutil

            shutil.rmtree(run_dir)
            resume = False

    def report(algo, row):
        # A few numbers for Tune's progress table; the full rows are in the run folder.
        tune.report({PROGRESS_KEYS[k]: v for k, v in row.items()
                     if k in PROGRESS_KEYS and isinstance(v, (int, float))})

    from tadpol.agents.train import train

    train(settings_for(trial, profile), run_dir, resume=resume, progress=False, on_iteration=report,
          video_frames=config.get("video_frames", 0))
    import ray

    from tadpol.io import write_json

    # Which node trained it (a cluster's trials spread over nodes; the rehearsal checks this).
    write_json(run_dir / "node.json", {"node_id": ray.get_runtime_context().get_node_id(),
                                       "node_ip": ray.util.get_node_ip_address()})


def select_seeds(trials: list[Trial], seeds) -> list[Trial]:
    """The trials of the given seeds (all of them for None); a seed the grid lacks is refused."""
    if not seeds:
        return trials
    missing = sorted(set(seeds) - {t.seed for t in trials})
    if missing:
        from study.sweep import SweepError

        raise SweepError(f"seed(s) {', '.join(map(str, missing))} are not in the sweep's grid "
                         f"(its seeds: {', '.join(map(str, sorted({t.seed for t in trials})))})")
    return [t for t in trials if t.seed in seeds]


def uses_service(spec) -> bool:
    """Frame rewards are scored by a shared service; a state reward (Text2Reward's function) runs
    in the env runner itself (tadpol.agents.relabel), so it needs no actor, nor its GPU."""
    return spec is not None and spec.input_kind == "frames"


def service_specs(trials: list[Trial], profile: Profile) -> dict:
    """{service name: reward spec}: the reward services a sweep's trials need, one per model."""
    from tadpol.service import service_name

    specs = {}
    for trial in trials:
        spec = reward_spec_for(trial, profile)
        if uses_service(spec):
            specs.setdefault(service_name(spec), spec)
    return specs


def check_gpus(n_services: int, profile: Profile, wait_for_gpus: bool = False) -> None:
    """Refuse, in one line, a sweep whose reward services reserve GPUs the cluster does not have:
    Ray would keep those actors pending, and every text-reward trial would wait on them forever
    (an autoscaling cluster that adds GPU nodes on demand passes wait_for_gpus)."""
    import ray

    needed = profile.gpus_reserved(n_services)
    have = ray.cluster_resources().get("GPU", 0.0)
    if needed and have < needed and not wait_for_gpus:
        from study.sweep import SweepError

        raise SweepError(f"profile {profile.name}: the sweep's {n_services} reward service(s) reserve "
                         f"{needed:g} GPU ({profile.service_reservation()} each), the Ray cluster has {have:g}; "
                         "run it on a cluster with GPUs (`python -m study plan` lists what it needs), "
                         "or pass --wait-for-gpus on one that adds GPU nodes on demand")


def create_services(specs: dict, profile: Profile) -> dict:
    """The sweep's reward services (service_specs), created before any trial runs, each with the
    profile's replicas; {service name: [actor handle of each replica]}."""
    from tadpol.service import ServiceOptions, get_or_create

    options = ServiceOptions(replicas=profile.service_replicas, num_gpus=profile.service_gpus or None)
    return {name: get_or_create(spec, options) for name, spec in specs.items()}


# Counters of tadpol.service's stats that add up over a service's replicas.
REPLICA_SUMS = ("frames", "requests", "forward_calls", "busy_s")


def service_report(handles: dict, specs: dict) -> dict:
    """{service name: its model, node, GPUs, device note and counters}, from the actors
    themselves (tadpol.service's stats). With several replicas: the first one's placement and
    batch sizes, the counters (and frames per busy second) over all of them, and each replica's
    own stats under `replicas`."""
    import ray

    from tadpol.rewards.profiles import describe_model

    report = {}
    for name, replicas in handles.items():
        try:
            stats = ray.get([h.stats.remote() for h in replicas], timeout=120)
        except Exception as error:  # noqa: BLE001 - a report, not a reason to fail the sweep
            stats = [{"error": f"{type(error).__name__}: {str(error).splitlines()[0][:200]}"}]
        entry = {"family": specs[name].family, "model": specs[name].resolved_model,
                 "describes_as": describe_model(specs[name]), **stats[0]}
        if len(stats) > 1:
            entry.update({k: sum(s[k] for s in stats) for k in REPLICA_SUMS})
            entry["frames_per_s_busy"] = entry["frames"] / entry["busy_s"] if entry["busy_s"] else 0.0
            entry["replicas"] = stats
        report[name] = entry
    return report


def run_sweep(sweep_path: str | Path, profile_name: str = "local", results: Path = DEFAULT_RESULTS,
              verbose: int = 1, wait_for_gpus: bool = False, seeds=None,
              service_replicas: int | None = None, max_concurrent_trials: int | None = None) -> dict:
    """Run every trial of the sweep not finished yet (of `seeds` only, when given: the same trials
    as the full grid's, so a later full run reuses them), its reward services with
    `service_replicas` actors each and at most `max_concurrent_trials` trials at once (None: the
    profile's); returns {trial_id: run_dir}."""
    import ray

    sweep: Sweep = load_sweep(sweep_path)
    profile = sweep.profile_for(profile_named(profile_name)).with_run_options(
        service_replicas=service_replicas, max_concurrent_trials=max_concurrent_trials)
    trials = select_seeds(sweep.trials(profile), seeds)
    # Validate every trial's settings before anything starts (bad options fail here, at once).
    for trial in trials:
        settings_for(trial, profile)
    results = Path(results).resolve()
    todo = {t.trial_id: t for t in trials
            if not is_finished(trial_run_dir(results, profile, t))}
    run_dirs = {t.trial_id: trial_run_dir(results, profile, t) for t in trials}
    done = len(trials) - len(todo)
    print(f"sweep {sweep.name} ({profile.name}): {len(trials)} trials, {done} finished before, "
          f"{len(todo)} to run", flush=True)
    if not todo:
        return run_dirs

    if not ray.is_initialized():
        from tadpol.cluster import init_ray

        if os.environ.get("RAY_ADDRESS"):
            # A cluster (e.g. under `ray job submit`): the job's own runtime env (its working
            # dir) must reach the workers, so none is set here.
            init_ray(log_to_driver=False, configure_logging=False)
        else:
            init_ray(include_dashboard=False, log_to_driver=False, configure_logging=False,
                     runtime_env={"env_vars": _worker_env()})
    specs, handles = _start_services(list(todo.values()), profile, wait_for_gpus)
    evaluation = {k: getattr(profile, k) for k in EVAL_OVERRIDES}
    configs = {tid: {"trial": t.to_dict(), "profile": profile.name, "evaluation": evaluation,
                     "video_frames": sweep.video_frames, "run_dir": str(run_dirs[tid])} for tid, t in
               ((t.trial_id, t) for t in trials)}

    grid = _fit(sweep.name, profile, configs, results / profile.name / "tune", verbose)
    if specs:
        # Where each service ran and what it scored, beside the sweep's run folders.
        from tadpol.io import write_json

        write_json(runs_dir(results, profile, sweep.name) / "services.json",
                   service_report(handles, specs))
    errors = [r.error for r in grid if r.error is not None]
    finished = sum(is_finished(run_dirs[tid]) for tid in todo)
    print(f"sweep {sweep.name}: {finished}/{len(todo)} trials finished this run"
          + (f", {len(errors)} errored (run the same command again to retry them)" if errors else ""),
          flush=True)
    return run_dirs


def _start_services(trials: list[Trial], profile: Profile, wait_for_gpus: bool) -> tuple[dict, dict]:
    """The reward services the trials score with (one per reward model), started or found on the
    cluster after its GPUs are checked: (specs, handles) by service name."""
    specs = service_specs(trials, profile)
    check_gpus(len(specs), profile, wait_for_gpus)
    handles = create_services(specs, profile)
    if specs:
        print(f"reward services: {len(specs)} (one per reward model, shared by all trials)",
              flush=True)
        for entry in service_report(handles, specs).values():
            if entry.get("device_note"):
                print(entry["device_note"], flush=True)
    return specs, handles


@contextmanager
def _environ(name: str, value: str):
    """`os.environ[name] = value` inside the block, the earlier value (or none) after it."""
    before = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(name)
        else:
            os.environ[name] = before


def _fit(sweep_name: str, profile: Profile, configs: dict, storage: Path, verbose: int):
    """Fit the Tune experiment of these trial configs (by trial id), restored where the same
    experiment was interrupted, else a new grid over the trial ids; returns its ResultGrid.

    Tune's loggers are its CSV and JSON ones, not its TensorBoard one: each run folder holds its
    trial's own TensorBoard events (tadpol.agents.metrics), and Tune's copy would import torch
    (through tensorboardX) into a driver that needs none, ~2 s of every sweep's start. Tune has no
    switch for that logger alone, so its automatic loggers are off for the fit and the other two
    are given back (a restored experiment keeps them: they are in its pickled run config)."""
    from ray import tune
    from ray.tune.logger import CSVLoggerCallback, JsonLoggerCallback

    def trainable_for_id(config):
        return run_trial(configs[config["trial_id"]])

    trainable = tune.with_resources(trainable_for_id, {"cpu": profile.trial_cpus})
    # Named by the sweep and its exact trial set: the same command finds the same experiment;
    # an edited sweep (other budgets, seeds, prompts) starts a new one.
    grid_id = hashlib.sha1(" ".join(sorted(configs)).encode()).hexdigest()[:8]
    experiment = f"{sweep_name}-{grid_id}"
    experiment_path = storage / experiment
    if tune.Tuner.can_restore(str(experiment_path)):
        # The same experiment, interrupted: Tune picks up its unfinished and errored trials;
        # trials whose run folder says finished return at once (run_trial).
        tuner = tune.Tuner.restore(str(experiment_path), trainable, resume_unfinished=True,
                                   resume_errored=False, restart_errored=True)
    else:
        tuner = tune.Tuner(
            trainable, param_space={"trial_id": tune.grid_search(sorted(configs))},
            # A trial's process is kept for the next trial (its imports alone take ~5 s of a
            # 2-core machine; a finished trial's is all it does): 30% off a six-trial local sweep.
            # Each trial builds and seeds its own Algorithm (weights, RNGs, envs): a kept process
            # carries over its imports, not a trial's state.
            tune_config=tune.TuneConfig(
                max_concurrent_trials=profile.max_concurrent_trials or None, reuse_actors=True),
            run_config=tune.RunConfig(name=experiment, storage_path=str(storage), verbose=verbose,
                                      failure_config=tune.FailureConfig(max_failures=2),
                                      callbacks=[CSVLoggerCallback(), JsonLoggerCallback()]),
        )
    with _environ("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1"):
        return tuner.fit()


def services_command(stop: bool = False) -> None:
    """`python -m study services [--stop]`: list (and stop) the reward services of the Ray
    cluster this process runs in, or of the one RAY_ADDRESS names."""
    import ray

    from tadpol.cluster import init_ray
    from tadpol.service import services_running, shutdown_services

    if not ray.is_initialized():
        if not os.environ.get("RAY_ADDRESS"):
            from study.sweep import SweepError

            raise SweepError("no Ray cluster to look at: set RAY_ADDRESS to the cluster's address "
                             "(a local `study run` starts its own Ray, which ends with it)")
        # The project's one way to join a cluster (a loopback one's address kept as given).
        init_ray(log_to_driver=False, configure_logging=False)
    lines = services_running()
    print("\n".join(lines) if lines else "no reward service is running")
    if stop and lines:
        print(f"stopped {shutdown_services()} reward service replica(s)")


def _worker_env() -> dict:
    keep = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "TADPOL_CACHE", "LP_NUM_THREADS", "HF_HUB_CACHE",
            "HF_HOME")
    env = {k: os.environ[k] for k in keep if k in os.environ}
    # One torch thread per trial: trials run side by side on a small machine.
    env.setdefault("OMP_NUM_THREADS", "1")
    return env
