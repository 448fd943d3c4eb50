"""Reproducibility and resume, as the README and tadpol/agents/train.py claim them:

- two text-reward runs of one seed are the same run (README, "two text-reward runs of one seed
  are the same run"): the same metrics rows, bit-identical checkpoints and the same summary,
  one run through a Tune sweep and one through `train`;
- a resumed run restores the newest checkpoint (weights, Adam state, normalisers, step counters)
  and redoes the rows logged after it (train.py's docstring), for the PPO/RPO runs and TD-MPC;
- a sweep resumes an interrupted trial from its own checkpoint (study/run.py).

Runs compare their rows without the wall-clock fields (WALL_CLOCK_FIELDS) and their checkpoints
without RLlib's metrics loggers (they hold timers). One Ray session for the file.
"""

from __future__ import annotations

import dataclasses
import json
import pickle
import shutil
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import torch

import tadpol.envs  # noqa: F401  (GL backend first)
from tadpol.agents.metrics import read_rows
from tadpol.agents.registry import agent_named
from tadpol.agents.train import RunSettings, latest_checkpoint, train
from tadpol.rewards import RewardSpec

IDP = "inverted-double-pendulum"
PROMPT = "a stick balancing vertically"

# Row fields measured with a clock: they differ between any two runs, whatever was computed.
RPO_WALL_CLOCK = {
    "time_s",                      # seconds the iteration took
    "charts/env_steps_per_s",      # env steps per second of that time
    "charts/reward_frames_per_s",  # frames scored per second spent scoring
}
TDMPC_WALL_CLOCK = RPO_WALL_CLOCK | {
    "charts/agent_steps_per_s",    # agent steps per second of the iteration
    "charts/sample_s",             # seconds spent sampling (planning)
    "charts/update_s",             # seconds spent in gradient steps
}
WALL_CLOCK_FIELDS = TDMPC_WALL_CLOCK


pytestmark = [pytest.mark.usefixtures("local_ray"), pytest.mark.slow]  # the local Ray (conftest)


# --- comparing runs ------------------------------------------------------------------------------

def comparable(rows: list[dict]) -> list[dict]:
    """The rows without their wall-clock fields."""
    return [{k: v for k, v in row.items() if k not in WALL_CLOCK_FIELDS} for row in rows]


def assert_same(a, b, where: str = "state") -> None:
    """Exact equality of nested dicts / lists of arrays, tensors and scalars, naming the first
    place they differ."""
    if isinstance(a, dict):
        assert isinstance(b, dict), f"{where}: a dict against {type(b).__name__}"
        assert sorted(map(str, a)) == sorted(map(str, b)), \
            f"{where}: keys {sorted(map(str, a))} != {sorted(map(str, b))}"
        for key in a:
            assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), f"{where}: lengths differ"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, (np.ndarray, torch.Tensor)) or isinstance(b, (np.ndarray, torch.Tensor)):
        x, y = (v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else np.asarray(v) for v in (a, b))
        assert x.dtype == y.dtype and x.shape == y.shape, f"{where}: {x.dtype}{x.shape} != {y.dtype}{y.shape}"
        np.testing.assert_array_equal(x, y, err_msg=where)
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def without_timers(state):
    """An RLlib state dict without its metrics loggers (their timers are wall-clock)."""
    if isinstance(state, dict):
        return {k: without_timers(v) for k, v in state.items() if k != "metrics_logger"}
    return state


def checkpoint_state(checkpoint: Path) -> dict:
    """Everything a checkpoint folder holds for training to go on, read from its files: every
    component's state pickle (module weights, the learner's optimizers, the env runner's step
    counter, normalisers, action RNG and episode count, the algorithm's iteration and own
    counters) and tadpol.json; not the classes and constructor arguments, not the timers."""
    state = {"tadpol.json": json.loads((checkpoint / "tadpol.json").read_text())}
    for path in sorted(checkpoint.rglob("*.pkl")):
        if path.name == "class_and_ctor_args.pkl":
            continue
        with open(path, "rb") as f:
            state[str(path.relative_to(checkpoint))] = without_timers(pickle.load(f))
    assert any(name.endswith("module_state.pkl") and state[name] for name in state), "no weights"
    return state


def checkpoints(run_dir: Path) -> dict:
    """{folder name: checkpoint_state} for every checkpoint a run kept."""
    root = Path(run_dir) / "checkpoints"
    return {p.name: checkpoint_state(p) for p in sorted(root.glob("step_*"))}


def training_state(algo) -> dict:
    """What a checkpoint of `algo` would hold (its get_state() without timers), plus the weights
    the env runner acts with (a checkpoint stores the learner's; a restore syncs them over)."""
    return {"algorithm": without_timers(algo.get_state()),
            "acting_module": algo.env_runner.module.get_state()}


class Interrupted(Exception):
    """Stands for a killed process: raised from on_iteration, after the iteration's row and (when
    one is due) its checkpoint were written."""


def interrupt_after(env_steps: int):
    def on_iteration(algo, row):
        if row["env_steps"] >= env_steps:
            raise Interrupted
    return on_iteration


@dataclasses.dataclass
class BuildWatch:
    """What happened to the Algorithms a trainer built: the torch RNG state right after each was
    built, and each one's training_state right before its first train() (after any restore)."""

    torch_rng_after_build: list = dataclasses.field(default_factory=list)
    before_first_iteration: list = dataclasses.field(default_factory=list)


@contextmanager
def watching_builds(owner, builder: str):
    """Replace `owner.<builder>` (what the training loop builds its Algorithm with: an agent's
    `build`) by one that reports to a BuildWatch."""
    watch = BuildWatch()
    build = getattr(owner, builder)

    def build_and_watch(*args, **kwargs):
        algo = build(*args, **kwargs)
        watch.torch_rng_after_build.append(torch.get_rng_state())
        train_once = algo.train
        seen = []

        def train_and_watch():
            if not seen:
                seen.append(True)
                watch.before_first_iteration.append(training_state(algo))
            return train_once()

        algo.train = train_and_watch
        return algo

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(owner, builder, build_and_watch)
        yield watch


# --- 1. two runs of one seed are one run ----------------------------------------------------------

def tadpol_spec(seed: int = 1) -> RewardSpec:
    # The tiny TADPol model (written under $TADPOL_CACHE on first use): its reward depends on the
    # per-episode source noise, which is what makes two runs' rewards diverge if anything random
    # slips into scoring. At 16 pixels, half the scoring cost of its native 32: what is compared
    # is two runs, not the reward.
    return RewardSpec(family="tadpol", prompt=PROMPT, seed=seed, profile="local", resolution=16)


def rpo_settings(steps: int, checkpoint_every: int = 1) -> RunSettings:
    return RunSettings.create(
        env=IDP, reward="tadpol", prompt=PROMPT, steps=steps, seed=6, reward_spec=tadpol_spec(),
        render={"size": 16}, overrides={"rollout_steps": 256, "update_epochs": 2},
        eval_every=0, eval_episodes=1, checkpoint_every=checkpoint_every)


REPRO_SWEEP = """\
name: reprosweep
title: "one TADPol trial, run by a sweep and by train"
table: table1
envs: [inverted-double-pendulum]
methods:
  - {label: TADPol, reward: tadpol, resolution: 16}
prompts:
  inverted-double-pendulum: "a stick balancing vertically"
profiles:
  local: {steps: 512, seeds: [0], eval_episodes: 1}
hyperparameters: {rollout_steps: 512}  # one RPO iteration, a quarter of the preset's
"""


def test_a_text_reward_trial_is_the_same_run_through_a_sweep_and_through_train(tmp_path):
    # One seed's TADPol trial twice: by a Tune sweep in a trial process, its reward from the
    # local profile's two service replicas, then by `train` in this process with one replica.
    # Neither the sweep nor the replicas (`--service-replicas`) change a number: the same rows,
    # bit-identical checkpoints, the same summary. Services are detached and found by name: the
    # first replica may be one an earlier test left (its counters go on from `earlier`), and the
    # second is stopped before `train` (else its client would find it and use it).
    from study.run import reward_spec_for, run_sweep, settings_for
    from study.sweep import load_sweep, profile_named
    from tadpol.service import RewardClient, service_name, shutdown_services

    sweep_file = tmp_path / "repro.yaml"
    sweep_file.write_text(REPRO_SWEEP)
    sweep = load_sweep(sweep_file)
    profile = sweep.profile_for(profile_named("local"))
    (trial,) = sweep.trials(profile)
    spec = reward_spec_for(trial, profile)
    (earlier,) = [s["frames"] for s in RewardClient(spec).service_stats()]
    ((trial_id, swept),) = run_sweep(sweep_file, "local", results=tmp_path / "sweep", verbose=0).items()
    assert shutdown_services([service_name(spec, 1)]) == 1
    trained = tmp_path / "train"
    # One torch thread, as in the trial's process (Ray gives a 1-CPU task one OpenMP thread).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        train(settings_for(trial, profile), trained, progress=False)
    finally:
        torch.set_num_threads(threads)

    rows = read_rows(swept)
    assert RPO_WALL_CLOCK <= set(rows[0])  # the fields left out are there to be left out
    assert rows[0]["charts/text_return_mean"] is not None and "eval/gt_return_mean" in rows[-1]
    assert comparable(rows) == comparable(read_rows(trained))
    kept = checkpoints(swept)
    assert kept and sorted(kept) == sorted(checkpoints(trained))
    assert_same(kept, checkpoints(trained), f"trial {trial_id}'s checkpoints")
    summaries = [json.loads((run / "summary.json").read_text()) for run in (swept, trained)]
    for summary in summaries:
        summary.pop("checkpoint")  # the run folder's own path
    assert summaries[0] == summaries[1]
    # The two replicas shared the sweep's scoring (by whole episodes, so the numbers are one
    # actor's: tests/test_service.py); `train` sent the same frames again, all to the first.
    (service,) = json.loads((swept.parent / "services.json").read_text()).values()
    assert len(service["replicas"]) == 2 and service["frames"] == sum(r["frames"] for r in service["replicas"])
    shares = [service["replicas"][0]["frames"] - earlier, service["replicas"][1]["frames"]]
    assert all(share > 0 for share in shares), shares
    (alone,) = [s["frames"] for s in RewardClient(spec).service_stats()]
    assert alone == service["replicas"][0]["frames"] + sum(shares)


# --- 2. a resumed run goes on from its checkpoint --------------------------------------------------
#
# A resumed run cannot equal the uninterrupted one, by design: a checkpoint holds the weights,
# the Adam state, the normalisers, the action RNG and the counters, but not the envs' state
# (train.py: "Env episodes restart at the resume"; they restart with the run's first reset
# seeds) nor torch's global RNG, which the learner draws its minibatch order and RPO's mean
# perturbation from, and which building the Algorithm seeds afresh. So the test checks that
# (a) the resumed run starts from exactly the state the uninterrupted one had at the checkpoint,
# (b) the rows up to the checkpoint are kept and those after it dropped and redone, and
# (c) the rest of the resumed run equals the uninterrupted run restarted the same way at the
#     checkpoint: episodes restarted, torch's RNG rewound to where the build left it.

RESUME_STEPS = 1024      # four iterations of 256 env steps
CHECKPOINT_STEPS = 512   # checkpoints every second iteration: at 512 and 1024
INTERRUPT_STEPS = 768    # killed after iteration 3: its row is written, its checkpoint is not


def restarted_at(env_steps: int, watch: BuildWatch):
    """on_iteration that does to a run, at `env_steps`, what a resume does: the envs start new
    episodes (from the run's first reset seeds) and torch's RNG is where building left it."""
    def on_iteration(algo, row):
        if row["env_steps"] == env_steps:
            algo.env_runner._needs_initial_reset = True
            torch.set_rng_state(watch.torch_rng_after_build[-1])
    return on_iteration


@pytest.fixture(scope="module")
def rpo_resume(tmp_path_factory):
    """Two runs of one settings: 'restarted', uninterrupted but restarted at CHECKPOINT_STEPS the
    way a resume restarts (its training_state recorded after every iteration), and 'resumed',
    interrupted after INTERRUPT_STEPS, then resumed (its training_state recorded right before
    the first iteration after the resume)."""
    root = tmp_path_factory.mktemp("rpo-resume")
    settings = rpo_settings(RESUME_STEPS, checkpoint_every=2)
    states = {}
    with watching_builds(agent_named("rpo"), "build") as watch:
        restart = restarted_at(CHECKPOINT_STEPS, watch)

        def record_then_restart(algo, row):
            states[row["env_steps"]] = training_state(algo)
            restart(algo, row)

        train(settings, root / "restarted", progress=False, on_iteration=record_then_restart)
    with pytest.raises(Interrupted):
        train(settings, root / "resumed", progress=False, on_iteration=interrupt_after(INTERRUPT_STEPS))
    interrupted_rows = read_rows(root / "resumed")
    with watching_builds(agent_named("rpo"), "build") as resumed_watch:
        summary = train(settings, root / "resumed", resume=True, progress=False)
    return {"root": root, "states": states, "interrupted_rows": interrupted_rows,
            "resumed_start": resumed_watch.before_first_iteration[0], "summary": summary}


def test_a_resumed_run_starts_from_the_state_at_its_checkpoint(rpo_resume):
    # Weights (learner's and acting), Adam's moments and step, the learning rate, the observation
    # and reward normalisers, the action RNG, the episode-id count, env steps and iteration.
    at_checkpoint = rpo_resume["states"][CHECKPOINT_STEPS]
    assert_same(rpo_resume["resumed_start"], at_checkpoint, "resumed state")
    runner = at_checkpoint["algorithm"]["env_runner"]
    assert runner["num_env_steps_sampled_lifetime"] == CHECKPOINT_STEPS
    assert runner["tadpol_normalizers"]["episodes_started"] > 0
    assert at_checkpoint["algorithm"]["training_iteration"] == 2


def test_a_resumed_run_keeps_the_rows_before_its_checkpoint_and_redoes_the_rest(rpo_resume):
    root = rpo_resume["root"]
    interrupted = rpo_resume["interrupted_rows"]
    resumed = read_rows(root / "resumed")
    restarted = read_rows(root / "restarted")
    assert [r["env_steps"] for r in interrupted] == [256, 512, 768]
    # Up to the checkpoint (where the other run was restarted) the two are one run.
    assert comparable(interrupted[:2]) == comparable(restarted[:2])
    # The rows up to the checkpoint are the interrupted run's own (their times too); the row at
    # 768 was logged after it and is redone once, not kept beside its redo.
    assert resumed[:2] == interrupted[:2]
    assert [r["env_steps"] for r in resumed] == [256, 512, 768, 1024, 1024]
    assert [r["iteration"] for r in resumed] == [1, 2, 3, 4, 4]
    config = json.loads((root / "resumed" / "config.json").read_text())
    assert [(r["from"], r["steps"]) for r in config["resumes"]] == [("step_0000000512", RESUME_STEPS)]
    assert rpo_resume["summary"]["env_steps"] == RESUME_STEPS


def test_a_resumed_run_equals_the_uninterrupted_run_restarted_at_its_checkpoint(rpo_resume):
    root = rpo_resume["root"]
    resumed, restarted = read_rows(root / "resumed"), read_rows(root / "restarted")
    assert comparable(resumed) == comparable(restarted)
    resumed_checkpoints = checkpoints(root / "resumed")
    assert sorted(resumed_checkpoints) == ["step_0000000512", "step_0000001024"]
    assert_same(resumed_checkpoints, checkpoints(root / "restarted"), "checkpoints")


# --- 2b. the same for TD-MPC ----------------------------------------------------------------------
#
# A TD-MPC checkpoint holds less (tadpol/agents/tdmpc/tdmpc.py): the learner (weights, both Adam
# states), the counters and the episode-id count, not the replay (store_buffer_in_checkpoints is
# off), not the planner's generator, not the envs. A resumed run starts with an empty replay and
# the generator a fresh build seeds, so it is compared with the state at its checkpoint and with
# a second resume from the same checkpoint, not with the uninterrupted run.

TDMPC_ITERATION = 40  # agent steps per iteration (IDP has no action repeat: env steps too)
TDMPC_STEPS = 4 * TDMPC_ITERATION
TDMPC_CHECKPOINT = 2 * TDMPC_ITERATION  # interrupted there, right after its checkpoint


def tdmpc_settings_for(steps: int):
    from tadpol.agents.tdmpc.train import tdmpc_settings

    return tdmpc_settings(
        env=IDP, reward="tadpol", prompt=PROMPT, steps=steps, seed=3, preset="small",
        overrides={"seed_steps": TDMPC_ITERATION, "pretrain_updates": 4, "rollout_steps": TDMPC_ITERATION,
                   "batch_size": 16, "num_samples": 16, "num_elites": 4, "iterations": 2},
        reward_spec=tadpol_spec(), render={"size": 16}, eval_every=0, eval_episodes=1,
        checkpoint_every=1)


@pytest.fixture(scope="module")
def tdmpc_runs(tmp_path_factory):
    """'first' and 'second', two runs of one settings (training_state of 'first' recorded after
    every iteration); 'resumed' and 'resumed-again', one run interrupted at TDMPC_CHECKPOINT,
    copied, and both copies resumed (training_state recorded right before each one's first
    iteration after the resume)."""
    from tadpol.agents.tdmpc.train import train_tdmpc

    root = tmp_path_factory.mktemp("tdmpc")
    settings = tdmpc_settings_for(TDMPC_STEPS)
    states = {}

    def record(algo, row):
        states[row["env_steps"]] = training_state(algo)

    train_tdmpc(settings, root / "first", progress=False, on_iteration=record)
    train_tdmpc(settings, root / "second", progress=False)
    with pytest.raises(Interrupted):
        train_tdmpc(settings, root / "resumed", progress=False,
                    on_iteration=interrupt_after(TDMPC_CHECKPOINT))
    interrupted_rows = read_rows(root / "resumed")
    shutil.copytree(root / "resumed", root / "resumed-again")
    resumed_starts, summaries = [], []
    for name in ("resumed", "resumed-again"):
        with watching_builds(agent_named("tdmpc"), "build") as watch:
            summaries.append(train_tdmpc(settings, root / name, resume=True, progress=False))
        resumed_starts.append(watch.before_first_iteration[0])
    return {"root": root, "states": states, "interrupted_rows": interrupted_rows,
            "resumed_starts": resumed_starts, "summaries": summaries}


def test_tdmpc_runs_of_one_seed_are_the_same_run(tdmpc_runs):
    root = tdmpc_runs["root"]
    first = read_rows(root / "first")
    assert TDMPC_WALL_CLOCK <= set(first[0])
    assert any(r.get("charts/text_return_mean") is not None for r in first)
    assert first[-2]["charts/gradient_steps"] > 0  # it learned: the weights are not the initial ones
    assert comparable(first) == comparable(read_rows(root / "second"))
    assert_same(checkpoints(root / "first"), checkpoints(root / "second"), "checkpoints")


def test_a_resumed_tdmpc_run_starts_from_its_checkpoint_and_is_deterministic(tdmpc_runs):
    root = tdmpc_runs["root"]
    first, interrupted = read_rows(root / "first"), tdmpc_runs["interrupted_rows"]
    assert comparable(interrupted) == comparable(first[:2])  # until then, the uninterrupted run
    # The state at the checkpoint: weights, both Adam states, agent and gradient steps, the
    # update credit, the episode-id count.
    start = tdmpc_runs["resumed_starts"][0]
    assert_same(start, tdmpc_runs["states"][TDMPC_CHECKPOINT], "resumed state")
    assert start["algorithm"]["tdmpc"]["gradient_steps"] > 0
    # The rows before the checkpoint kept, the rest redone once; the replay starts empty.
    resumed = read_rows(root / "resumed")
    assert resumed[:2] == interrupted
    assert [r["env_steps"] for r in resumed] == [r["env_steps"] for r in first]
    assert resumed[2]["charts/replay_size"] < first[2]["charts/replay_size"]
    assert all(s["env_steps"] == TDMPC_STEPS for s in tdmpc_runs["summaries"])
    # A second resume from the same checkpoint is the same run.
    assert_same(tdmpc_runs["resumed_starts"][1], start, "second resumed state")
    assert comparable(resumed) == comparable(read_rows(root / "resumed-again"))
    assert_same(checkpoints(root / "resumed"), checkpoints(root / "resumed-again"), "checkpoints")


# --- 3. a sweep resumes its interrupted trial ------------------------------------------------------

RESUME_SWEEP = """\
name: resumesweep
title: "one trial, interrupted at half its budget"
table: table1
envs: [inverted-double-pendulum]
methods:
  - {label: Environment Reward, reward: gt}
profiles:
  local: {steps: 1024, seeds: [0], eval_episodes: 1}
hyperparameters: {rollout_steps: 512}  # two RPO iterations of a quarter of the preset's
"""


def test_a_sweep_resumes_an_interrupted_trial_from_its_checkpoint(tmp_path):
    from study.run import run_sweep, settings_for, trial_run_dir
    from study.sweep import load_sweep, profile_named

    sweep_file = tmp_path / "resume.yaml"
    sweep_file.write_text(RESUME_SWEEP)
    results = tmp_path.resolve() / "results"
    sweep = load_sweep(sweep_file)
    profile = sweep.profile_for(profile_named("local"))
    (trial,) = sweep.trials(profile)
    run_dir = trial_run_dir(results, profile, trial)
    # The trial as run_trial trains it, killed after its first 512-step iteration. A trial
    # checkpoints every 10 iterations (RunSettings' default); here every iteration, so that the
    # two-iteration trial has one at its half (the cadence is no part of what a resume checks).
    settings = dataclasses.replace(settings_for(trial, profile), checkpoint_every=1)
    with pytest.raises(Interrupted):
        train(settings, run_dir, progress=False, on_iteration=interrupt_after(512))
    before = read_rows(run_dir)
    assert [r["env_steps"] for r in before] == [512] and not (run_dir / "summary.json").exists()
    assert latest_checkpoint(run_dir).name == "step_0000000512"

    assert run_sweep(sweep_file, "local", results=results, verbose=0) == {trial.trial_id: run_dir}
    rows = read_rows(run_dir)
    assert rows[:1] == before  # kept as written before the interruption, its times too
    # The first row after resuming is one iteration past the checkpoint, not a new iteration 1.
    assert (rows[1]["iteration"], rows[1]["env_steps"]) == (2, 1024)
    assert all(r["env_steps"] == 1024 for r in rows[1:])
    summary = json.loads((run_dir / "summary.json").read_text())
    assert (summary["env_steps"], summary["iterations"]) == (1024, 2)
    config = json.loads((run_dir / "config.json").read_text())
    assert [(r["from"], r["steps"]) for r in config["resumes"]] == [("step_0000000512", 1024)]
    assert config["settings"]["checkpoint_every"] == settings_for(trial, profile).checkpoint_every
