"""The study: sweep files validated, a tiny sweep through Tune into a table, resumable runs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from study.sweep import SweepError, load_profiles, load_sweep
from study.tables import collect, trial_metrics

ROOT = Path(__file__).resolve().parent.parent

TINY = """\
name: tinysweep
title: "tiny sweep"
table: table1
envs: [inverted-double-pendulum, hopper]
methods:
  - {label: Environment Reward, reward: gt}
  - {label: TADPol, reward: stub}
prompts:
  inverted-double-pendulum: "a stick balancing vertically"
  hopper: "a one-legged stick figure jumping forward"
profiles:
  local: {steps: 2048, seeds: [0]}
"""


def study(*args, env=None, **kw):
    return subprocess.run([sys.executable, "-m", "study", *args], capture_output=True, text=True,
                          timeout=900, cwd=ROOT, env=env, **kw)


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    return dict(os.environ, TADPOL_CACHE=str(tmp_path_factory.mktemp("cache")),
                RAY_AUTH_MODE="disabled")


def test_every_checked_in_sweep_and_profile_loads():
    profiles = load_profiles()
    assert {"local", "paper"} <= set(profiles)
    for path in sorted((ROOT / "sweeps").glob("*.yaml")):
        if path.name == "profiles.yaml":
            continue
        sweep = load_sweep(path)
        for profile in profiles.values():
            assert sweep.trials(profile), path
    # B.4's speed-only baseline: one trial per seed, no prompt, no reward spec.
    from study.run import reward_spec_for

    aux = [t for t in load_sweep(ROOT / "sweeps" / "aux-velocity.yaml").trials(profiles["local"])
           if t.method == "velocity only"]
    assert len(aux) == 1 and aux[0].prompt is None and aux[0].reward == "none"
    assert reward_spec_for(aux[0], profiles["local"]) is None and aux[0].shaping == {"velocity_weight": 1.0}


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
     ":5: methods[0].reward: a 'none' method trains on the velocity bonus alone"),
    ("name: x\ntable: table1\nenvs: [hopper]\nmethods:\n  - {label: a, reward: none, velocity_weight: 1, kappa: 2}\n",
     "methods[0].kappa: a 'none' (shaping-only) method has no reward model"),
])
def test_malformed_sweeps_are_refused_with_file_line_and_key(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(SweepError, match=None) as error:
        load_sweep(path)
    assert message in str(error.value) and str(path) in str(error.value)


def test_malformed_sweep_on_the_cli_leaves_no_results(tmp_path, env):
    path = tmp_path / "bad.yaml"
    path.write_text("name: x\ntable: table1\nenvs: [hopper]\nmethods: [{label: a, reward: gt, kappa: 2}]\n")
    results = tmp_path / "results"
    done = study("run", str(path), "--results", str(results), env=env)
    assert done.returncode == 2
    assert "a ground-truth method takes no reward options" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr
    assert not results.exists()


def test_a_sweep_whose_services_need_absent_gpus_is_refused_before_any_trial(tmp_path, env):
    # The paper profile reserves a GPU per reward service; here there is none. Without the check
    # the ground-truth trials would run and every text-reward trial wait forever on a pending actor.
    sweep_file = tmp_path / "gpu.yaml"
    sweep_file.write_text(TINY)
    results = tmp_path / "results"
    done = study("run", str(sweep_file), "--profile", "paper", "--results", str(results), env=env)
    assert done.returncode == 2, done.stderr[-2000:]
    assert "reserve 1 GPU, the Ray cluster has 0" in done.stderr and "--wait-for-gpus" in done.stderr
    assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (results / "paper").exists()


def test_wait_for_gpus_lets_a_sweep_start_on_a_cluster_with_fewer_gpus_than_it_reserves():
    # An autoscaling cluster adds GPU nodes when the services ask for them: the check stands aside.
    import ray

    from study.run import check_gpus
    from tadpol.cluster import init_ray

    paper = load_profiles()["paper"]
    assert paper.service_gpus == 1
    init_ray(num_cpus=1, num_gpus=1, include_dashboard=False)  # a logical GPU: no device needed
    try:
        assert ray.cluster_resources().get("GPU") == 1
        with pytest.raises(SweepError, match="2 reward service.* reserve 2 GPU, the Ray cluster has 1"):
            check_gpus(2, paper)
        assert check_gpus(2, paper, wait_for_gpus=True) is None
        assert check_gpus(1, paper) is None  # enough GPUs: no flag needed
    finally:
        ray.shutdown()


def test_tiny_sweep_end_to_end_and_table_equals_the_trials(tmp_path, env):
    sweep_file = tmp_path / "tiny.yaml"
    sweep_file.write_text(TINY)
    results = tmp_path / "results"
    done = study("run", str(sweep_file), "--results", str(results), env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "4 trials, 0 finished before, 4 to run" in done.stdout

    done = study("table", str(sweep_file), "--results", str(results), env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    md = (results / "local" / "tinysweep.md").read_text()
    assert "test the pipeline, not the paper" in md and "missing" not in md
    stats = pd.read_csv(results / "local" / "tinysweep.csv")
    sweep = load_sweep(sweep_file)
    profile = load_profiles()["local"]
    trials = collect(sweep, profile, results)
    assert trials["finished"].all() and len(trials) == 4
    for row in trials.itertuples():
        run_dir = results / "local" / "runs" / "tinysweep" / row.trial_id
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
    done = study("run", str(sweep_file), "--results", str(results), env=env)
    assert done.returncode == 0 and "4 finished before, 0 to run" in done.stdout


def test_killed_driver_resumes_without_redoing_finished_trials(tmp_path, env):
    sweep_file = tmp_path / "tiny.yaml"
    sweep_file.write_text(TINY.replace("name: tinysweep", "name: killsweep"))
    results = tmp_path / "results"
    runs = results / "local" / "runs" / "killsweep"
    proc = subprocess.Popen([sys.executable, "-m", "study", "run", str(sweep_file), "--results",
                             str(results)], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 600
    while time.time() < deadline:
        finished = list(runs.glob("*/summary.json")) if runs.exists() else []
        if finished:
            break
        time.sleep(1)
    assert finished, "no trial finished before the deadline"
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and everything it started
    proc.wait()
    before = {p.parent.name: p.stat().st_mtime_ns for p in runs.glob("*/summary.json")}
    assert 1 <= len(before) < 4
    done = study("run", str(sweep_file), "--results", str(results), env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    after = {p.parent.name: p.stat().st_mtime_ns for p in runs.glob("*/summary.json")}
    assert len(after) == 4
    for trial_id, mtime in before.items():
        assert after[trial_id] == mtime, f"finished trial {trial_id} was run again"


def test_direction_verdict_needs_every_seed_not_just_the_means():
    from study.tables import direction_verdict

    assert direction_verdict([0.28, 0.79, 1.33], [-0.11, -0.08, -0.10]) == "opposite signs on every seed"
    # Standing agents: means +0.01 / -0.01 from seeds of both signs are no direction at all.
    assert direction_verdict([-0.00, -0.02, 0.04], [0.001, -0.03, -0.01]).startswith("no agent moved")
    assert direction_verdict([0.11, 0.01, -0.01], [-0.00, -0.04, -0.06]).startswith("no agent moved")
    assert direction_verdict([1.25, 1.47, 1.68], [-2.38, -0.00, 0.05]).startswith("opposite signs on average only")
    assert direction_verdict([0.5, 0.4], [0.1, 0.2]) == "NOT opposite signs"


def test_plan_lists_the_paper_sweep_and_reserves_gpus_only_for_frame_rewards(tmp_path, env):
    """`study plan` on the paper's Table 3: what a cluster run would ask for, with nothing run."""
    done = study("plan", "sweeps/table3.yaml", "--profile", "paper", "--results", str(tmp_path), env=env)
    assert done.returncode == 0, done.stderr
    text = done.stdout
    # From sweeps/table3.yaml by hand: 4 methods x seeds [1, 2, 3] on dog-run, 1M steps each.
    assert "12 trials, 0 finished before, 12 to run; agent tdmpc; 12,000,000 env steps" in text
    rows = [line for line in text.splitlines() if line.startswith("| dog-run |")]
    assert len(rows) == 4 and all("| 1, 2, 3 | 1,000,000 | 0/3 |" in row for row in rows)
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
    assert by_method == {"CLIP-SimPol": True, "LIV": True, "Text2Reward": False, "TADPol": True}


def test_a_tdmpc_budget_inside_the_seed_steps_is_refused(tmp_path, env):
    # The local profile's TD-MPC preset ('small') acts at random for 1000 agent steps, i.e. 2000
    # env steps on the dog (action repeat 2): a 2000-step trial would learn nothing.
    path = tmp_path / "seedonly.yaml"
    path.write_text("name: seedonly\ntable: table3\nagent: tdmpc\nenvs: [dog-run]\n"
                    "methods: [{label: GT, reward: gt}]\nprofiles:\n  local: {steps: 2000}\n")
    results = tmp_path / "results"
    done = study("run", str(path), "--results", str(results), env=env)
    assert done.returncode == 2, done.stdout
    assert "2000 env steps are all TD-MPC seed steps" in done.stderr
    assert "1000 agent steps x action repeat 2 = 2000 env steps" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and not results.exists()
    path.write_text(path.read_text().replace("steps: 2000", "steps: 2002"))
    assert study("plan", str(path), "--results", str(results), env=env).returncode == 0


def test_figure3_scores_one_trajectory_with_table2s_rewards(tmp_path, env):
    """Figure 3: every curve covers the same frames; CLIP's scores do not depend on the noise
    seed, TADPol's do; the md's top frames are the csv's argmaxes; the stand-in notes are there."""
    done = study("figure3", "--results", str(tmp_path), "--steps", "12", "--noise-seeds", "0", "5",
                 env=env)
    assert done.returncode == 0, done.stderr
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
    bad = study("figure3", "--results", str(tmp_path), "--noise-seeds", "3", env=env)
    assert bad.returncode == 2 and "at least two distinct --noise-seeds" in bad.stderr
