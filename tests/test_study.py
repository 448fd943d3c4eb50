"""The study: sweep files validated, a tiny sweep through Tune into a table, resumable runs."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
from conftest import PAPER_MODEL_COSTS, ROOT, _in_process

from study.sweep import SWEEPS_DIR, SweepError, load_profiles, load_sweep, profile_named
from study.tables import collect, trial_metrics

TINY = """\
name: tinysweep
title: "tiny sweep"
table: table1
envs: [hopper]
env_options: {version: v4}
methods:
  - {label: Environment Reward, reward: gt}
  - {label: TADPol, reward: stub}
  - {label: Survival alone, reward: constant}
prompts:
  hopper: "a one-legged stick figure jumping forward"
profiles:
  local: {steps: 512, seeds: [0]}
hyperparameters: {rollout_steps: 512}  # one RPO iteration, a quarter of the preset's
"""
TINY_TRIALS = 3  # its three methods on one env, one seed


def study(*args, env=None, **kw):
    return subprocess.run([sys.executable, "-m", "study", *args], capture_output=True, text=True,
                          timeout=900, cwd=ROOT, env=env, **kw)


@pytest.fixture
def study_here(study_here, monkeypatch, env):
    """The shared in-process `python -m study` (conftest), with the shared model cache; the
    sweeps that train run in real processes (`study`)."""
    for name in ("TADPOL_CACHE", "RAY_AUTH_MODE"):
        monkeypatch.setenv(name, env[name])
    return study_here


@pytest.fixture(scope="module")
def env(model_cache):
    return dict(os.environ, TADPOL_CACHE=model_cache, RAY_AUTH_MODE="disabled")


def test_every_checked_in_sweep_and_profile_loads():
    profiles = load_profiles()
    assert {"local", "paper"} <= set(profiles)
    for path in sorted((ROOT / "sweeps").glob("*.yaml")):
        if path.name == "profiles.yaml":
            continue
        sweep = load_sweep(path)
        assert sweep.trials(profiles["local"]), path
        for profile in profiles.values():
            # A profile may have no trials of a sweep only where every method says it runs elsewhere.
            placed_elsewhere = all(m.profiles and (profile.rehearses or profile.name) not in m.profiles
                                   for m in sweep.methods)
            assert bool(sweep.trials(profile)) != placed_elsewhere, (path, profile.name)
    # B.4's speed-only baseline: one trial per seed, no prompt, no reward spec.
    from study.run import reward_spec_for

    aux = [t for t in load_sweep(ROOT / "sweeps" / "aux-velocity.yaml").trials(profiles["local"])
           if t.method == "velocity only"]
    assert len(aux) == 1 and aux[0].prompt is None and aux[0].reward == "none"
    assert reward_spec_for(aux[0], profiles["local"]) is None and aux[0].shaping == {"velocity_weight": 1.0}


@pytest.mark.parametrize("name", ["pocket", "pocket-2x", "pocket-walker2d", "hopper-1m", "noise-level",
                                  "resampling", "aux-velocity"])
def test_committed_trials_keep_their_ids(name):
    """A trial's id is its run folder: the ids in a committed table's trials csv are the ones the
    sweep computes today (new sweep keys must not rename finished trials)."""
    committed = set(pd.read_csv(ROOT / "results" / "local" / f"{name}_trials.csv")["trial_id"])
    sweep = load_sweep(ROOT / "sweeps" / f"{name}.yaml")
    assert {t.trial_id for t in sweep.trials(load_profiles()["local"])} == committed


def test_methods_run_where_they_say_and_env_options_reach_every_trial():
    from study.run import settings_for

    profiles = load_profiles()
    sweep = load_sweep(ROOT / "sweeps" / "table1.yaml")
    local = sweep.trials(profiles["local"])
    paper = sweep.trials(profiles["paper"])
    variant = "TADPol variant: two frames, contrastive sigmoid"
    assert {t.env for t in local if t.method == variant} == {"hopper", "walker2d"}
    assert not [t for t in paper if t.method == variant]  # local (pocket) only
    # A rehearsal runs the grid of the profile it rehearses.
    assert {t.method for t in sweep.trials(profiles["rehearsal"])} == {t.method for t in paper}
    for trial in local + paper:
        assert trial.env_options == {"version": "v4"}
    settings = settings_for(next(t for t in local if t.reward == "gt"), profiles["local"])
    assert settings.env_options["version"] == "v4"
    # The paper's TADPol column is the method that says so.
    assert sweep.paper_method("TADPol").label == "TADPol (paper): one frame, raw"
    assert sweep.paper_method("Environment Reward").label == "Environment Reward"
    assert sweep.paper_method("CLIP-SimPol") is None


def test_a_sweeps_hyperparameters_reach_its_trials_and_are_part_of_their_identity(tmp_path):
    from study.run import settings_for

    plain = tmp_path / "plain.yaml"
    plain.write_text(TINY.replace("hyperparameters: {rollout_steps: 512}", ""))
    changed = tmp_path / "changed.yaml"
    changed.write_text(TINY.replace("{rollout_steps: 512}", "{rollout_steps: 256, hidden: [32, 32], learning_rate: 1}"))
    profile = load_profiles()["local"]
    before, after = (load_sweep(p).trials(profile) for p in (plain, changed))
    assert all(t.hyperparameters == {} for t in before)
    # Over the profile's preset: the named fields change, the others keep the preset's values.
    hp, preset_hp = (settings_for(t, profile).hyperparameters for t in (after[0], before[0]))
    assert (hp["rollout_steps"], hp["hidden"], hp["learning_rate"]) == (256, [32, 32], 1.0)
    assert {k: v for k, v in hp.items() if k not in ("rollout_steps", "hidden", "learning_rate")} == \
        {k: v for k, v in preset_hp.items() if k not in ("rollout_steps", "hidden", "learning_rate")}
    # A sweep without the key keeps the ids its trials had before the key existed; a value is a new trial.
    assert {t.trial_id for t in before}.isdisjoint({t.trial_id for t in after})
    legacy = {k: v for k, v in dataclasses.asdict(before[0]).items() if k != "hyperparameters"}
    blob = json.dumps(legacy, sort_keys=True)
    assert before[0].trial_id == hashlib.sha1(blob.encode()).hexdigest()[:10]


def test_a_profiles_hyperparameters_reach_its_agents_trials_under_the_sweeps(tmp_path):
    from study.sweep import rehearsal_note

    base = "  description: x\n  reward_profile: local\n  frame_size: 32\n  steps: 512\n  seeds: [0]\n"
    profiles = tmp_path / "profiles.yaml"
    profiles.write_text("small:\n" + base + "  hyperparameters: {rpo: {rollout_steps: 256, update_epochs: 2}}\n"
                        "quick:\n  description: y\n  rehearses: small\n"
                        "  hyperparameters: {rpo: {rollout_steps: 128}}\n")
    small, quick = (load_profiles(profiles)[name] for name in ("small", "quick"))
    sweep_file = tmp_path / "tiny.yaml"
    sweep_file.write_text(TINY)  # the sweep sets rollout_steps: 512
    sweep = load_sweep(sweep_file)
    # The sweep's over the profile's, field by field, as its budget is over the profile's ...
    assert {t.hyperparameters["rollout_steps"] for t in sweep.trials(small)} == {512}
    assert {t.hyperparameters["update_epochs"] for t in sweep.trials(small)} == {2}
    # ... except under a rehearsal, whose budget is the same for every sweep; a rehearsal keeps
    # the rehearsed profile's other fields, and its header says what it changed, from what.
    assert {(t.hyperparameters["rollout_steps"], t.hyperparameters["update_epochs"])
            for t in sweep.trials(quick)} == {(128, 2)}
    assert rehearsal_note(profile_named("rehearsal")).endswith("rpo rollout_steps: 2048 -> 512")
    assert quick.rehearsal_changes(small) == ["rpo rollout_steps: 256 -> 128"]
    # A table says which of the profile's fields its trials ran with (those the sweep did not set).
    from study.tables import RewardModels, _header

    prov = {"profile": "small", "budget_env_steps": 512, "seeds": [0], "command": "c", "commit": "x", "date": "d"}
    header = _header(sweep, small, prov, RewardModels({}, False, False))
    assert "- rpo hyperparameters set by the profile, over its preset: `update_epochs: 2`" in header
    # A rehearsal's own (its note's) are not listed twice.
    plain = tmp_path / "plain.yaml"
    plain.write_text(TINY.replace("hyperparameters: {rollout_steps: 512}", ""))
    rehearsed = _header(load_sweep(plain), profile_named("rehearsal"), prov, RewardModels({}, False, False))
    assert rehearsed[0].endswith("rpo rollout_steps: 2048 -> 512**")
    assert not any("set by the profile" in line for line in rehearsed)
    # Another agent's trials are untouched, and so are their ids.
    tdmpc = load_sweep(SWEEPS_DIR / "table3.yaml").trials(profile_named("rehearsal"))
    assert [t.trial_id for t in tdmpc] == [dataclasses.replace(t, hyperparameters={}).trial_id for t in tdmpc]
    assert all(t.hyperparameters == {} for t in tdmpc)
    # Bad input is one line naming the file, the line and the key.
    for bad, needle in (("{rpo: {rollout: 5}}", "'rollout' is not a field of the rpo preset"),
                        ("{sac: {lr: 1}}", "must map agents (rpo, ppo, tdmpc)"),
                        ("{rpo: {rollout_steps: 0}}", "rollout_steps must be at least 1"),
                        ("[rpo]", "must map agents")):
        profiles.write_text("small:\n" + base + f"  hyperparameters: {bad}\n")
        with pytest.raises(SweepError) as error:
            load_profiles(profiles)
        message = str(error.value)
        assert needle in message and "\n" not in message and "small.hyperparameters" in message, message


def test_survival_alone_and_the_authors_preset_as_sweep_methods(tmp_path):
    from study.run import reward_spec_for, settings_for

    path = tmp_path / "kinds.yaml"
    path.write_text("name: kinds\ntable: table1\nenvs: [hopper]\nmethods:\n"
                    "  - {label: Survival alone, reward: constant}\n"
                    "  - {label: Survival and speed, reward: constant, velocity_weight: 0.5}\n"
                    "  - {label: Authors, reward: tadpol, reward_preset: authors}\n"
                    "  - {label: Authors at 300, reward: tadpol, reward_preset: authors, noise_level: 300}\n"
                    "prompts: {hopper: a hopper}\n")
    sweep = load_sweep(path)
    profile = load_profiles()["local"]
    trials = {t.method: t for t in sweep.trials(profile)}
    alone, speed = trials["Survival alone"], trials["Survival and speed"]
    assert alone.prompt is None and reward_spec_for(alone, profile) is None
    assert settings_for(speed, profile).shaping["velocity_weight"] == 0.5
    assert settings_for(alone, profile).env_options["render"] is False
    authors = reward_spec_for(trials["Authors"], profile)
    assert (authors.noise_level_range, authors.schedule, authors.contrastive, dict(authors.options)) == \
        ((400, 500), "per-frame", True, {"contrastive_form": "authors"})
    at_300 = reward_spec_for(trials["Authors at 300"], profile)  # the method's own key wins
    assert (at_300.noise_level, at_300.noise_level_range, at_300.schedule) == (300, None, "per-frame")


def test_a_sweep_sets_its_own_evaluation_cadence_without_changing_trial_identity():
    from study.run import settings_for
    from study.tables import reference_table

    profile = load_profiles()["local"]
    sweep = load_sweep(ROOT / "sweeps" / "hopper-1m.yaml")
    own = sweep.profile_for(profile)
    assert (own.eval_every, own.eval_episodes) == (25, 5) and profile.eval_every == 1
    assert sweep.trials(own) == sweep.trials(profile)  # same trials, same ids: finished stays finished
    settings = settings_for(sweep.trials(own)[0], own)
    assert (settings.eval_every, settings.eval_episodes) == (25, 5)
    # Its table: one row per seed, their mean, and CleanRL's references as theirs.
    trials = pd.DataFrame([
        {"env": "hopper", "method": "Environment Reward", "prompt": None, "seed": 1, "finished": True,
         "best": 3000.0, "final": 2000.0, "eval": 2500.0, "env_steps": 1000000},
        {"env": "hopper", "method": "Environment Reward", "prompt": None, "seed": 2, "finished": True,
         "best": 3400.0, "final": 1000.0, "eval": 1500.0, "env_steps": 1000000}])
    for metric in ("distance", "velocity", "displacement", "length", "dog_run", "dog_walk", "dog_stand"):
        trials[metric] = np.nan
    text, _ = reference_table(sweep, own, trials)
    assert "| ours, RPO, seed 2 | 3400.0 | 1000.0 | 1500.0 | 1000000 |" in text
    assert "1500.0 ± 707.1 (n=2)" in text  # final: mean 1500, sample std 707.1
    assert "CleanRL PPO, Hopper-v4, published | - | 2382 +- 272" in text


@pytest.mark.parametrize("text, message", [
    ("name: x\ntable: table1\nenvz: [hopper]\nmethods: [{label: a, reward: gt}]\n",
     ":3: sweep.envz: unknown key"),
    ("name: x\ntable: table1\nenvs: [hoper]\nmethods: [{label: a, reward: gt}]\n",
     ":3: sweep.envs: unknown value 'hoper'"),
    ("name: x\ntable: table1\nenvs: []\nmethods: [{label: a, reward: gt}]\n", ":3: sweep.envs: is empty"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: dalle}\n",
     ":5: methods[0].reward: unknown value 'dalle'"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: gt}\n"
     "profiles:\n  local: {steps: -3}\n", ":7: profiles.local.steps: must be a positive integer"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: gt}\n"
     "profiles:\n  local: {steps: many}\n", "steps: must be an integer"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: stub}\n",
     "need prompts for hopper"),
    ("name: [x\n", "not valid YAML"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: gt}\n"
     "profiles:\n  local: {eval_every: 0}\n", ":7: profiles.local.eval_every: must be a positive integer"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: gt}\n"
     "profiles:\n  local: {eval_evry: 3}\n", "profiles.local.eval_evry: unknown key"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: none}\n",
     ":5: methods[0].reward: the 'none' reward trains on the velocity bonus alone"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: constant, c1: 0.5}\n",
     ":5: methods[0].reward: the 'constant' reward scores every step alike"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: constant, noise_level: 4}\n",
     "methods[0].noise_level: a 'constant' method has no reward model"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: tadpol, reward_preset: sd}\n"
     "prompts: {hopper: x}\n",
     ":5: methods[0].reward_preset: unknown reward preset 'sd'; choose one of: paper, authors"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: clip, reward_preset: authors}\n"
     "prompts: {hopper: x}\n", "methods[0].reward_preset: the reward preset 'authors' is a TADPol preset"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: none, velocity_weight: 1, kappa: 2}\n",
     "methods[0].kappa: a 'none' method has no reward model"),
    ("name: x\ntable: table1\nenvs: [hopper]\nenv_options: {versio: v4}\nmethods:\n  - {label: a, reward: gt}\n",
     ":4: sweep.env_options: hopper: unknown option 'versio'"),
    ("name: x\ntable: table1\nenvs: [hopper]\nenv_options: {version: v3}\nmethods:\n  - {label: a, reward: gt}\n",
     ":4: sweep.env_options: hopper: unknown gymnasium version 'v3'"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: gt, envs: [walker2d]}\n",
     ":5: methods[0].envs: unknown value 'walker2d'"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: gt, profiles: [laptop]}\n",
     ":5: methods[0].profiles: unknown value 'laptop'"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: gt, pocket_variant: frame}\n",
     ":5: methods[0].pocket_variant: only a TADPol method"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: tadpol, pocket_variant: triple}\n"
     "prompts: {hopper: hop}\n", ":5: methods[0].pocket_variant: unknown value 'triple'"),
    ("name: x\ntable: table1\nenvs: [hopper]\nhyperparameters: {rolout_steps: 512}\nmethods:\n"
     "  - {label: a, reward: gt}\n", ":4: sweep.hyperparameters: 'rolout_steps' is not a field of the rpo preset"),
    ("name: x\ntable: table1\nenvs: [hopper]\nhyperparameters: {rollout_steps: 5.5}\nmethods:\n"
     "  - {label: a, reward: gt}\n", "hyperparameters: rollout_steps is of type int (its default is 2048), got 5.5"),
    ("name: x\ntable: table1\nenvs: [hopper]\nhyperparameters: {anneal_lr: 1}\nmethods:\n"
     "  - {label: a, reward: gt}\n", "hyperparameters: anneal_lr is of type bool"),
    ("name: x\ntable: table1\nenvs: [hopper]\nhyperparameters: {hidden: 64}\nmethods:\n"
     "  - {label: a, reward: gt}\n", "hyperparameters: hidden is of type tuple"),
    ("name: x\ntable: table1\nenvs: [hopper]\nhyperparameters: {rollout_steps: 0}\nmethods:\n"
     "  - {label: a, reward: gt}\n", "hyperparameters: preset rollout_steps must be at least 1"),
    ("name: x\ntable: table1\nenvs: [hopper]\nhyperparameters: [512]\nmethods:\n"
     "  - {label: a, reward: gt}\n", "hyperparameters: must be a mapping of rpo preset fields"),
    ("name: x\ntable: table1\nagent: tdmpc\nenvs: [dog-run]\nhyperparameters: {rollout_steps: 512, lr: fast}\n"
     "methods:\n  - {label: a, reward: gt}\n", "hyperparameters: lr is of type float (its default is"),
])
def test_malformed_sweeps_are_refused_with_file_line_and_key(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(SweepError, match=None) as error:
        load_sweep(path)
    assert message in str(error.value) and str(path) in str(error.value)


@pytest.mark.slow
def test_malformed_sweep_on_the_cli_leaves_no_results(tmp_path, study_here):
    path = tmp_path / "bad.yaml"
    path.write_text("name: x\ntable: table1\nenvs: [hopper]\nmethods: [{label: a, reward: gt, kappa: 2}]\n")
    good = tmp_path / "good.yaml"
    good.write_text(TINY)
    results = tmp_path / "results"
    for args, message in (([path], "a ground-truth method takes no reward options"),
                          ([good, "--max-concurrent-trials", "0"], "--max-concurrent-trials must be a positive"),
                          ([good, "--service-replicas", "0"], "--service-replicas must be a positive")):
        code, _, err = study_here("run", *map(str, args), "--results", str(results))
        assert code == 2 and message in err, err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not results.exists()


# Two text rewards, two reward models: under the paper profile, two services of one GPU each.
TWO_SERVICES = TINY.replace("  - {label: TADPol, reward: stub}\n",
                            "  - {label: TADPol, reward: tadpol}\n  - {label: CLIP-SimPol, reward: clip}\n")


@pytest.fixture
def one_gpu_ray(no_local_ray):
    """A Ray instance in this process that advertises one logical GPU (no device behind it), for
    the GPU checks; the next module that asks for `local_ray` starts that one again."""
    import ray

    from tadpol.cluster import init_ray

    init_ray(num_cpus=1, num_gpus=1, include_dashboard=False, log_to_driver=False)
    try:
        assert ray.cluster_resources().get("GPU") == 1
        yield
    finally:
        ray.shutdown()


@pytest.mark.slow
def test_gpu_checks_refuse_a_sweep_whose_services_need_absent_gpus_unless_told_to_wait(tmp_path, capsys,
                                                                                     one_gpu_ray):
    # The paper profile reserves a GPU per reward service; the cluster has one for two services.
    # Without the check the ground-truth trials would run and every text-reward trial wait
    # forever on a pending actor. Refused by `python -m study run` (in-process, on this Ray) in one
    # line, before any trial or service starts.
    from study.__main__ import main
    from study.run import check_gpus
    from tadpol.service import services_running

    sweep_file = tmp_path / "gpu.yaml"
    sweep_file.write_text(TWO_SERVICES)
    results = tmp_path / "results"
    done = _in_process(main, ["run", sweep_file, "--profile", "paper", "--results", results], capsys)
    assert done.returncode == 2, done.stderr[-2000:]
    assert "2 reward service(s) reserve 2 GPU (1 GPU each), the Ray cluster has 1" in done.stderr
    assert "--wait-for-gpus" in done.stderr
    assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (results / "paper").exists() and not services_running()

    # An autoscaling cluster adds GPU nodes when the services ask for them: the check stands aside.
    paper = load_profiles()["paper"]
    assert paper.service_gpus == 1
    assert check_gpus(2, paper, wait_for_gpus=True) is None
    assert check_gpus(1, paper) is None  # enough GPUs: no flag needed
    # Each replica of a service reserves its own GPU.
    with pytest.raises(SweepError, match=r"1 reward service\(s\) reserve 2 GPU "
                                          r"\(2 replicas of 1 GPU each\), the Ray cluster has 1"):
        check_gpus(1, dataclasses.replace(paper, service_replicas=2))


@pytest.mark.slow
def test_a_killed_sweep_resumes_and_its_table_equals_the_trials(tmp_path, env, study_here):
    """One tiny sweep, end to end: its driver killed after the first trial finishes (the driver
    and everything it started), run again (the finished trials are kept untouched, the rest
    run), tabled (the table's numbers are the trials' own), and run a third time (nothing to run).
    Its stub reward runs as one service replica (the local profile's two: test_reproducible_runs),
    and its trials one at a time, in one kept trial process per run (a process's imports cost
    more than one of these trials)."""
    sweep_file = tmp_path / "tiny.yaml"
    sweep_file.write_text(TINY)
    results = tmp_path / "results"
    runs = results / "local" / "runs" / "tinysweep"
    run = ["run", str(sweep_file), "--results", str(results), "--service-replicas", "1",
           "--max-concurrent-trials", "1"]
    proc = subprocess.Popen([sys.executable, "-m", "study", *run], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 600
    while time.time() < deadline:
        finished = list(runs.glob("*/summary.json")) if runs.exists() else []
        if finished:
            break
        time.sleep(1)
    assert finished, "no trial finished before the deadline"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = {p.parent.name: p.stat().st_mtime_ns for p in runs.glob("*/summary.json")}
    assert 1 <= len(before) < TINY_TRIALS
    done = study(*run, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    assert (f"{TINY_TRIALS} trials, {len(before)} finished before, {TINY_TRIALS - len(before)} to run"
            in done.stdout), done.stdout
    after = {p.parent.name: p.stat().st_mtime_ns for p in runs.glob("*/summary.json")}
    assert len(after) == TINY_TRIALS
    # TensorBoard events are the run folders' own; Tune keeps its CSV and JSON records of the
    # trials, not a TensorBoard copy (whose logger would import torch into the driver).
    tune_dir = results / "local" / "tune"
    assert len(list(runs.glob("*/tb/events.out.tfevents.*"))) >= TINY_TRIALS
    assert list(tune_dir.rglob("result.json")) and list(tune_dir.rglob("progress.csv"))
    assert not list(tune_dir.rglob("events.out.tfevents.*"))
    for trial_id, mtime in before.items():
        assert after[trial_id] == mtime, f"finished trial {trial_id} was run again"

    # Tabling and the run with nothing left to do start no Ray: in-process (study_here checks).
    code, _, err = study_here("table", str(sweep_file), "--results", str(results))
    assert code == 0, err[-3000:]
    md = (results / "local" / "tinysweep.md").read_text()
    assert "test the pipeline, not the paper" in md and "missing" not in md
    # The paper's task versions ran, and the table says which beside the paper's.
    assert "| Hopper-v4 | Survival alone |" in md and "Hopper-v4 (paper: Hopper-v3)" in md
    assert "**Survival alone**: no text reward: 1 per step" in md
    assert "- rpo hyperparameters set by the sweep, over the profile's preset: `rollout_steps: 512`" in md
    stats = pd.read_csv(results / "local" / "tinysweep.csv")
    sweep = load_sweep(sweep_file)
    profile = load_profiles()["local"]
    trials = collect(sweep, profile, results)
    assert trials["finished"].all() and len(trials) == TINY_TRIALS
    for row in trials.itertuples():
        run_dir = results / "local" / "runs" / "tinysweep" / row.trial_id
        settings = json.loads((run_dir / "config.json").read_text())["settings"]
        assert settings["env_options"]["version"] == "v4"
        own = trial_metrics(run_dir)
        summary = json.loads((run_dir / "summary.json").read_text())
        # The table's numbers are the trial's own: its best training episode and final eval.
        assert own["best"] == pytest.approx(summary["best_training_gt_return"])
        assert own["eval"] == pytest.approx(summary["final_eval"]["eval/gt_return_mean"])
        # Training displacement: the episodes of the last 10% of the steps, weighted by their count,
        # read here straight from the run's metrics file.
        logged = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
        tail = [r for r in logged if "charts/displacement_mean" in r
                and r["env_steps"] >= 0.9 * summary["env_steps"]]
        assert tail
        by_hand = (sum(r["charts/displacement_mean"] * r["charts/episodes"] for r in tail)
                   / sum(r["charts/episodes"] for r in tail))
        assert own["train_displacement"] == pytest.approx(by_hand)
        length_by_hand = (sum(r["charts/episode_length_mean"] * r["charts/episodes"] for r in tail)
                          / sum(r["charts/episodes"] for r in tail))
        assert own["train_length"] == pytest.approx(length_by_hand)
        for metric in ("best", "eval"):
            cell = stats[(stats.env == row.env) & (stats.method == row.method)
                         & (stats.metric == metric)]
            assert cell["mean"].iloc[0] == pytest.approx(own[metric])
            assert cell["n"].iloc[0] == 1

    # Running again finds everything finished and runs nothing.
    code, out, _ = study_here(*run)
    assert code == 0 and f"{TINY_TRIALS} finished before, 0 to run" in out


def test_direction_verdict_needs_every_seed_not_just_the_means():
    from study.tables import direction_verdict

    assert direction_verdict([0.28, 0.79, 1.33], [-0.41, -0.38, -2.10]) == "opposite signs on every seed"
    # Signs opposite on every seed, but some agents ended a few centimetres from their start.
    assert direction_verdict([5.97, 2.15, 0.31], [-1.23, -2.60, -0.07]) == (
        "opposite signs on every seed, but on 1 of 3 backward seeds the agent stood still (within 0.25 m "
        "of its start)")
    assert direction_verdict([0.12, 2.15], [-0.2, -2.6]) == (
        "opposite signs on every seed, but on 1 of 2 forward seeds and 1 of 2 backward seeds the agent "
        "stood still (within 0.25 m of its start)")
    # One prompt's agents all stood still: opposite signs, but only one prompt's agents moved.
    assert direction_verdict([0.28, 0.79, 1.33], [-0.11, -0.08, -0.10]) == (
        "the forward prompt's agents went its way on every seed; the backward prompt's stood still "
        "(every seed within 0.25 m of its start)")
    assert direction_verdict([0.5, -0.4, 0.05], [0.1, 0.0, -0.1]) == (
        "the forward prompt's agents went its way on 1 of 3 seeds and the other way on 1; the "
        "backward prompt's stood still (every seed within 0.25 m of its start)")
    assert direction_verdict([0.1, 0.0, 0.2], [-1.0, -0.5, -0.3]).startswith(
        "the backward prompt's agents went its way on every seed; the forward prompt's stood still")
    # Standing agents: means +0.01 / -0.01 from seeds of both signs are no direction at all.
    assert direction_verdict([-0.00, -0.02, 0.04], [0.001, -0.03, -0.01]).startswith("no agent moved")
    assert direction_verdict([0.11, 0.01, -0.01], [-0.00, -0.04, -0.06]).startswith("no agent moved")
    assert direction_verdict([1.25, 1.47, 1.68], [-2.38, -0.00, 0.05]).startswith("opposite signs on average only")
    assert direction_verdict([0.5, 0.4], [0.3, 0.6]) == "NOT opposite signs"


@pytest.mark.slow
@PAPER_MODEL_COSTS
def test_a_sweep_of_local_only_methods_plans_no_trials_under_the_paper_profile(tmp_path, study_here):
    """sweeps/pocket-dog-2x.yaml's one method runs under the local profile only: the paper's plan
    says so in one line and adds nothing to the totals; the local plan has its 2 prompts x 2 seeds."""
    code, text, err = study_here("plan", "sweeps/pocket-dog-2x.yaml", "sweeps/pocket-dog.yaml", "--profile", "paper",
                                 "--results", str(tmp_path))
    assert code == 0, err
    assert "no trials under profile paper: every method of the sweep runs under local only" in text
    assert "| pocket-dog-2x | 0 | 0 |" in text
    # pocket-dog's alone: the environment reward and 2 reward forms x 3 prompts, x 3 seeds.
    assert "| **total** | 21 | 21,000,000 |" in text
    code, text, err = study_here("plan", "sweeps/pocket-dog-2x.yaml", "--profile", "local", "--results", str(tmp_path))
    assert code == 0, err
    assert "4 trials, 0 finished before, 4 to run; agent tdmpc; 64,000 env steps in all" in text


@PAPER_MODEL_COSTS
def test_plan_lists_the_paper_sweep_and_reserves_gpus_only_for_frame_rewards(tmp_path, study_here):
    """`study plan` on the paper's Table 3: what a cluster run would ask for, with nothing run."""
    code, text, err = study_here("plan", "sweeps/table3.yaml", "--profile", "paper", "--results", str(tmp_path))
    assert code == 0, err
    # From sweeps/table3.yaml by hand: the paper's 4 methods and the authors' code's TADPol (the
    # local-only rows do not run) x seeds [1, 2, 3] on dog-run, 1M steps each.
    assert "15 trials, 0 finished before, 15 to run; agent tdmpc; 15,000,000 env steps" in text
    rows = [line for line in text.splitlines() if line.startswith("| dog-run |")]
    assert len(rows) == 5 and all("| 1, 2, 3 | 1,000,000 | 0/3 |" in row for row in rows)
    assert "stabilityai/stable-diffusion-2-1-base" in text and "jasonyma/LIV" in text
    # Text2Reward's function runs in the env runner: three services (CLIP, LIV, SD), not four,
    # so three GPUs at the paper profile's one GPU per service.
    assert "reward services: 3 " in text and "the services reserve 3 GPU in all" in text
    assert "no service: Text2Reward" in text
    assert not any(tmp_path.iterdir()), "a plan must write nothing"


def test_the_driver_makes_no_service_for_a_state_reward():
    from study.run import reward_spec_for, uses_service

    profile = load_profiles()["paper"]
    trials = load_sweep(ROOT / "sweeps" / "table3.yaml").trials(profile)
    by_method = {t.method: uses_service(reward_spec_for(t, profile)) for t in trials}
    assert by_method == {"CLIP-SimPol": True, "LIV": True, "Text2Reward": False,
                         "TADPol (paper): one frame, raw": True, "TADPol (authors' code)": True}


@pytest.mark.slow
def test_a_tdmpc_budget_inside_the_seed_steps_is_refused(tmp_path, study_here):
    # The local profile's TD-MPC preset ('small') acts at random for 1000 agent steps, i.e. 2000
    # env steps on the dog (action repeat 2): a 2000-step trial would learn nothing.
    path = tmp_path / "seedonly.yaml"
    path.write_text("name: seedonly\ntable: table3\nagent: tdmpc\nenvs: [dog-run]\n"
                    "methods: [{label: GT, reward: gt}]\nprofiles:\n  local: {steps: 2000}\n")
    results = tmp_path / "results"
    code, out, err = study_here("run", str(path), "--results", str(results))
    assert code == 2, out
    assert "2000 env steps are all TD-MPC seed steps" in err
    assert "1000 agent steps x action repeat 2 = 2000 env steps" in err
    assert len(err.strip().splitlines()) == 1 and not results.exists()
    path.write_text(path.read_text().replace("steps: 2000", "steps: 2002"))
    assert study_here("plan", str(path), "--results", str(results))[0] == 0


@pytest.mark.slow
def test_figure3_scores_one_trajectory_with_table2s_rewards(tmp_path, study_here):
    """Figure 3: every curve covers the same frames; CLIP's scores do not depend on the noise
    seed, TADPol's do; the md's top frames are the csv's argmaxes; the stand-in notes are there.
    In-process: it scores with the models in its own process, no Ray."""
    code, _, err = study_here("figure3", "--results", str(tmp_path), "--steps", "12",
                              "--noise-seeds", "0", "5")
    assert code == 0, err
    out = tmp_path / "local"
    table = pd.read_csv(out / "figure3.csv")
    assert (out / "figure3.png").stat().st_size > 10_000
    assert sorted(table.groupby(["method", table["noise_seed"].fillna(-1)]).size().tolist()) == [12, 12, 12]
    tadpol = table[table["method"] == "TADPol"].pivot(index="frame", columns="noise_seed", values="reward")
    assert not np.allclose(tadpol[0.0], tadpol[5.0]), "two noise draws gave one reward curve"
    md = (out / "figure3.md").read_text()
    clip = table[table["method"] == "CLIP-SimPol"]["reward"].to_numpy()
    assert f"| CLIP-SimPol | {clip.mean():.4g} |" in md
    assert f"| {int(np.argmax(clip))} (" in md.split("| CLIP-SimPol |")[1].splitlines()[0]
    for seed in (0.0, 5.0):
        line = md.split(f"| TADPol, noise seed {int(seed)} |")[1].splitlines()[0]
        assert f"| {int(np.argmax(tadpol[seed].to_numpy()))} (" in line
    assert "tests the pipeline, not the paper" in md and "random actions" in md
    code, _, err = study_here("figure3", "--results", str(tmp_path), "--noise-seeds", "3")
    assert code == 2 and "at least two distinct --noise-seeds" in err and len(err.strip().splitlines()) == 1


def test_table2_velocity_definition_is_derived_from_the_papers_numbers():
    from study.tables import velocity_definition

    text = velocity_definition(0.008)  # Walker2d-v4: frame_skip 4 x timestep 0.002 s
    # By hand from the paper's Table 2: 854.324 / 6.259, 1083.69 / 8.167, 1060.71 / 8.096.
    assert "CLIP-SimPol 136.5, TADPol 132.7, Vid-TADPol 131.0" in text
    assert "1/dt = 125" in text and "sum_t |v_x|" in text


CURVES_SWEEP = """\
name: curvesweep
title: "curves sweep"
table: pocket
envs: [hopper, walker2d]
methods:
  - {label: Environment Reward, reward: gt}
  - {label: TADPol, reward: stub}
prompts:
  hopper: ["hopping forward", "hopping backward"]
  walker2d: "walking"
profiles:
  local: {steps: 2048, seeds: [0, 1]}
"""


def test_the_curves_csv_holds_what_the_curves_png_draws(tmp_path):
    from study.plots import CURVES, draw_curves, learning_curves
    from study.run import trial_run_dir

    sweep_file = tmp_path / "curvesweep.yaml"
    sweep_file.write_text(CURVES_SWEEP)
    sweep = load_sweep(sweep_file)
    profile = sweep.profile_for(load_profiles()["local"])
    rng = np.random.default_rng(0)
    written = []  # what each trial logged, as the csv should hold it
    for trial in sweep.trials(profile):
        rows = [{"env_steps": 1024 * (i + 1), "charts/gt_return_mean": float(rng.normal(10, 3)),
                 "charts/displacement_mean": float(rng.normal())} for i in range(3)]
        rows.insert(1, {"env_steps": 1500, "eval/gt_return_mean": 1.0})  # an evaluation row: not a curve point
        folder = trial_run_dir(tmp_path, profile, trial)
        folder.mkdir(parents=True)
        (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        line = f"{trial.method} / \"{trial.prompt}\"" if trial.env == "hopper" and trial.prompt else trial.method
        written += [(trial.env, trial.method, trial.prompt, line, trial.seed, r["env_steps"],
                     r[CURVES["gt return"]], r[CURVES["displacement x_T - x_0"]])
                    for r in rows if "charts/gt_return_mean" in r]

    curves = ("gt return", "displacement x_T - x_0")
    png = tmp_path / "local" / "curvesweep_curves.png"
    assert learning_curves(sweep, profile, tmp_path, png, note="stub models", curves=curves) == png
    assert png.stat().st_size > 0
    data = pd.read_csv(png.with_suffix(".csv"))
    assert list(data.columns) == ["note", "env", "method", "prompt", "line", "seed", "env_steps", *curves]
    assert set(data["note"]) == {"stub models"}
    read = [(env, method, None if pd.isna(prompt) else prompt, *rest)
            for env, method, prompt, *rest in data.drop(columns="note").itertuples(index=False, name=None)]
    assert sorted(read, key=str) == sorted(written, key=str)

    # Replotted from the csv, every panel's line is the mean over seeds of what the trials logged.
    fig = draw_curves(data, curves, "replot")
    for i, (curve, column) in enumerate(zip(curves, (6, 7))):
        for ax, env in zip(fig.axes[2 * i:2 * i + 2], ("hopper", "walker2d")):
            assert (ax.get_title(), ax.get_ylabel()) == (env, curve)
            labels = sorted({w[3] for w in written if w[0] == env})
            # Each drawn line is named by the legend entry of its colour.
            legend = ax.get_legend()
            label_of = {handle.get_color(): text.get_text()
                        for handle, text in zip(legend.legend_handles, legend.get_texts())}
            drawn = {label_of[line.get_color()]: line.get_xydata() for line in ax.get_lines()
                     if len(line.get_xydata())}
            assert sorted(drawn) == labels
            for label, xy in drawn.items():
                steps = sorted({w[5] for w in written if w[0] == env and w[3] == label})
                means = [np.mean([w[column] for w in written if w[0] == env and w[3] == label and w[5] == s])
                         for s in steps]
                np.testing.assert_allclose(xy, np.column_stack([steps, means]))


def test_the_variance_penalty_sweep_runs_the_constants_its_measurement_derived():
    """The sweep's c1, c2 and warm-up are the ones results/local/variance_spread.md derived (its
    bold numbers), not constants typed in beside it."""
    import re

    text = (ROOT / "results" / "local" / "variance_spread.md").read_text()
    derived = {name: float(re.search(rf"{name} = .*?\*\*([0-9.]+)\*\*", text).group(1))
               for name in ("c2", "c1", "variance_warmup")}
    sweep = load_sweep(ROOT / "sweeps" / "variance-penalty.yaml")
    penalised = [m for m in sweep.methods if "c1" in m.shaping]
    assert penalised and all(m.shaping == derived for m in penalised), (derived, penalised)


def test_study_services_without_a_cluster_is_one_line(study_here, monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    code, _, err = study_here("services", "--stop")
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "no Ray cluster to look at: set RAY_ADDRESS" in err
