"""The paper profile's rehearsal: the profile itself, and a reduced rehearsal run end to end on
the same cluster shape (a head and two worker nodes, one advertising GPUs) with `ray job submit`.

The reduced rehearsal is also the test of the README's cluster recipe: `ray start` nodes on the
loopback, `ray job submit --working-dir` of `python -m study run`, the job's trials and reward
services placed by Ray, and every address dialled a loopback one."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pandas as pd
import pytest

from study.rehearse import PAPER_SWEEPS
from study.sweep import SWEEPS_DIR, load_sweep, profile_named, rehearsal_note


def test_the_rehearsal_changes_only_its_budget_frames_presets_and_weights():
    paper, rehearsal = profile_named("paper"), profile_named("rehearsal")
    changed = {line.split(":")[0] for line in rehearsal.rehearsal_changes(paper)}
    assert changed == {"steps", "tdmpc_steps", "frame_size", "eval_episodes", "tdmpc_preset",
                       "stand_in", "rpo rollout_steps"}
    assert rehearsal.reward_profile == "paper" and rehearsal.service_gpus == paper.service_gpus
    note = rehearsal_note(rehearsal)
    assert note.startswith("REHEARSAL") and "stand-in weights" in note and "512 -> 32" in note
    assert rehearsal_note(paper) is None


@pytest.mark.parametrize("name", PAPER_SWEEPS)
def test_the_rehearsal_keeps_every_trial_and_seed_of_the_paper_grid(name):
    sweep = load_sweep(SWEEPS_DIR / f"{name}.yaml")
    paper = sweep.trials(profile_named("paper"))
    rehearsal = sweep.trials(profile_named("rehearsal"))
    key = lambda t: (t.env, t.method, t.reward, t.prompt, t.seed)  # noqa: E731
    assert sorted(map(key, rehearsal)) == sorted(map(key, paper))
    budget = profile_named("rehearsal")
    assert {t.steps for t in rehearsal} == {budget.tdmpc_steps if sweep.agent == "tdmpc" else budget.steps}


def test_bad_rehearsal_input_is_one_line(tmp_path, study_here):
    # In-process: refused before any cluster starts.
    for args, message in ((["--sweeps", "table9"], "unknown sweep"),
                          (["--sweeps", "table1", "--seeds", "7"], "not in the sweep's grid"),
                          (["--gpu-nodes", "0"], "at least one GPU node"),
                          (["--sweeps", "table2", "--gpus-per-node", "2"],
                           "3 reward services reserve 3 GPUs; the cluster shape advertises 2")):
        code, _, err = study_here("rehearse", *args, "--results", str(tmp_path))
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "rehearsal" / "README.md").exists()


@pytest.mark.slow
def test_a_reduced_rehearsal_runs_on_a_three_node_cluster(tmp_path, stand_in_hub):
    # The stand-ins are this test process's (the same as the rehearsal writes: seeded), found
    # where the rehearsal keeps them, so that it does not write them again.
    shutil.copytree(stand_in_hub, tmp_path / "rehearsal" / "_scratch" / "hub", symlinks=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    done = subprocess.run([sys.executable, "-m", "study", "rehearse", "--sweeps", "table2",
                           "--seeds", "1", "--no-figure3", "--results", str(tmp_path)],
                          capture_output=True, text=True, timeout=1500, env=env)
    out = tmp_path / "rehearsal"
    readme = (out / "README.md").read_text() if (out / "README.md").exists() else ""
    assert done.returncode == 0, (done.stdout[-3000:], done.stderr[-3000:], readme)
    assert readme.startswith("> **REHEARSAL")
    # Table 2: three reward services (SD, CLIP, video) and a trial without one. Every check
    # ticked: services on the GPU node, trials on both workers, all 4 trials
    # finished in the one results folder, loopback only.
    assert "- [ ]" not in readme and readme.count("- [x]") == 6, readme
    assert "| table2 | 4 | 4 | 0 | succeeded |" in readme
    assert "tadpol on gpu-1 (GPU-advertising)" in readme
    assert "CUDA is not available here; scoring on the CPU" in readme
    table = (out / "table2.md").read_text()
    assert table.splitlines()[0].startswith("> **REHEARSAL of the paper profile with stand-in weights")
    assert "stand-in at stabilityai/stable-diffusion-2-1-base" in table
    # Tabled in the rehearsal's own process; the table records the command that remakes it.
    assert "made by `python -m study table table2 --profile rehearsal --results " in table
    csv = pd.read_csv(out / "table2.csv")
    assert list(csv.columns)[0] == "rehearsal" and csv["rehearsal"].str.startswith("REHEARSAL").all()
    assert len(list((out / "runs" / "table2").glob("*/summary.json"))) == 4


def test_nodes_of_an_earlier_rehearsal_keep_their_names_and_gpus(tmp_path):
    """A sweep whose trials all finished in an earlier rehearsal reports that cluster's nodes:
    the ledger names them, and a service counts as GPU-placed by the GPUs reserved for it."""
    from types import SimpleNamespace

    from study.rehearse import SweepOutcome, _checks, remember_nodes

    ledger = tmp_path / "nodes.json"
    first = SimpleNamespace(node_ids={"h1": "head", "g1": "gpu-1", "c1": "cpu-1"}, gpu_node_ids={"g1"})
    second = SimpleNamespace(node_ids={"h2": "head", "g2": "gpu-1", "c2": "cpu-1"}, gpu_node_ids={"g2"})
    remember_nodes(ledger, first)
    names, gpus = remember_nodes(ledger, second)
    assert names["g2"] == "gpu-1" and names["g1"] == "gpu-1, an earlier cluster"
    assert gpus == {"g1", "g2"}

    listening, dialed = [("raylet", "127.0.0.1", 1)], {"127.0.0.1"}
    on = lambda node, gpu_ids: SweepOutcome("s", 1, services={node: {"node_id": node, "gpu_ids": gpu_ids}},  # noqa: E731
                                            trial_nodes={"a": "c1", "b": "c2"})

    def placed(*outcomes):
        return dict(_checks(list(outcomes), listening, dialed, gpus, set(names)))[
            "every reward service ran on a GPU-advertising node (a GPU reserved for each)"]

    assert placed(on("g1", ["0"]), on("g2", ["1"]))
    assert placed(on("before-any-ledger", ["0"]))   # unknown node, but a GPU was reserved for it
    assert not placed(on("c1", ["0"]))              # a known CPU node cannot have given one
    assert not placed(on("g2", []))                 # no GPU reserved
