"""Every committed table (local and rehearsal) is what today's code makes of its committed
trials, and the committed cost plan (results/paper/plan.md) what `make plan` makes.

`python -m study table NAME` writes, beside NAME.md and NAME.csv, the trials they were made from
(NAME_trials.csv, one row per trial: its keys and metrics, read from its run folder). The run
folders stay on the machine that ran them; `--from-trials` remakes the table from the trials file
alone. Remade here, each committed table must come out line for line as committed, apart from the
line that says when, where and by which command it was made. So a table cannot silently disagree
with its trials, nor with the code that lays it out: a change to a layout or a note shows up here
as the committed tables it changes, which are then remade (`--from-trials`) in the same commit.

A table with a random policy's row reads it from the record beside its trials
(NAME_random_policy.json, rolled out once where the table was made from its runs): rolled out
again, the dog's would come out with other digits on another machine.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from conftest import PAPER_MODEL_COSTS, ROOT

LOCAL = ROOT / "results" / "local"
REHEARSAL = ROOT / "results" / "rehearsal"
TABLES = sorted(p.name[: -len("_trials.csv")] for p in LOCAL.glob("*_trials.csv"))
# What a table is made from, beside its trials file: the random policy's row where it shows one.
INPUTS = ("_trials.csv", "_random_policy.json")
PROVENANCE_COLUMNS = ["sweep", "profile", "budget_env_steps", "seeds", "commit", "date", "command"]


def test_every_committed_local_table_has_its_trials():
    """A sweep's table (a markdown file named after a sweep file) never comes without the trials
    it was made from."""
    made = sorted(p.stem for p in LOCAL.glob("*.md") if (ROOT / "sweeps" / f"{p.stem}.yaml").exists())
    assert made and made == TABLES


def test_every_committed_table_with_a_random_policy_row_has_its_record():
    """Remade without its record, a table would roll its random policy out again (on the dog: other
    digits elsewhere) and the remade table would still pass below; so the record must be committed."""
    shown = sorted(name for name in TABLES if "\n| random policy" in (LOCAL / f"{name}.md").read_text())
    recorded = sorted(p.name[: -len("_random_policy.json")] for p in LOCAL.glob("*_random_policy.json"))
    assert shown and shown == recorded


@pytest.mark.parametrize("name", TABLES)
def test_a_committed_table_is_what_the_code_makes_of_its_trials(name, tmp_path, study_here, monkeypatch,
                                                                model_cache):
    # The tiny models the local trials ran with are written into the shared cache by the tables.
    monkeypatch.setenv("TADPOL_CACHE", model_cache)
    out = tmp_path / "local"
    out.mkdir()
    for suffix in INPUTS:
        if (LOCAL / f"{name}{suffix}").exists():
            shutil.copy(LOCAL / f"{name}{suffix}", out)
    for sheet in LOCAL.glob(f"{name}_sheet.png"):  # the sheet is drawn from the runs: kept as it is
        shutil.copy(sheet, out)
    code, _, err = study_here("table", name, "--profile", "local", "--from-trials", "--results", str(tmp_path))
    assert code == 0, err
    assert_remade(out, LOCAL, name, f"python -m study table {name} --profile local --from-trials --results {tmp_path}")


@pytest.mark.slow  # a process of its own: huggingface_hub reads HF_HUB_CACHE once, at import
def test_the_committed_rehearsal_tables_are_what_the_code_makes_of_their_trials(tmp_path, stand_in_hub):
    """The rehearsal's tables name their stand-in weights by the hub cache they resolve from:
    this test process's stand-ins (seeded: what `tadpol models stand-ins` writes, test_stand_ins),
    then every table remade from its trials."""
    names = sorted(p.name[: -len("_trials.csv")] for p in REHEARSAL.glob("*_trials.csv"))
    assert names
    out = tmp_path / "rehearsal"
    out.mkdir()
    for name in names:
        shutil.copy(REHEARSAL / f"{name}_trials.csv", out)
    hub = shutil.copytree(stand_in_hub, tmp_path / "hub", symlinks=True)
    script = ("import sys\n"
              "from study.__main__ import main as study\n"
              "for name in sys.argv[1:]:\n"
              f"    assert study(['table', name, '--profile', 'rehearsal', '--from-trials',\n"
              f"                  '--results', {str(tmp_path)!r}]) == 0\n")
    done = subprocess.run([sys.executable, "-c", script, *names], capture_output=True, text=True, timeout=600, cwd=ROOT,
                          env={**os.environ, "HF_HUB_CACHE": str(hub), "TADPOL_CACHE": str(tmp_path / "cache")})
    assert done.returncode == 0, done.stderr[-3000:]
    for name in names:
        assert_remade(out, REHEARSAL, name,
                      f"python -m study table {name} --profile rehearsal --from-trials --results {tmp_path}")


def assert_remade(out: Path, committed: Path, name: str, command: str) -> None:
    """The table remade in `out` is the committed one in `committed`, line for line and cell for
    cell, apart from its provenance (made by `command`, at this commit, today); the trials file
    (and random-policy record) it was made from is left untouched."""
    made, theirs_lines = ((d / f"{name}.md").read_text().splitlines() for d in (out, committed))
    assert len(made) == len(theirs_lines), name
    for ours, theirs in zip(made, theirs_lines):
        if theirs.startswith("- made by `"):
            assert ours.startswith(f"- made by `{command}` at commit ")
        else:
            assert ours == theirs, name

    ours, theirs = (pd.read_csv(d / f"{name}.csv") for d in (out, committed))
    assert list(ours.columns) == list(theirs.columns), name
    pd.testing.assert_frame_equal(ours.drop(columns=PROVENANCE_COLUMNS), theirs.drop(columns=PROVENANCE_COLUMNS))
    assert (ours["command"] == command).all()
    for suffix in INPUTS:  # what it was made from is left untouched
        if (committed / f"{name}{suffix}").exists():
            assert (out / f"{name}{suffix}").read_bytes() == (committed / f"{name}{suffix}").read_bytes()


@pytest.fixture
def pocket_inputs(tmp_path, monkeypatch, model_cache) -> Path:
    """results/local in tmp_path with the pocket table's trials and curves csv only (no record of
    its random policy, no table): what `--from-trials` is given below."""
    monkeypatch.setenv("TADPOL_CACHE", model_cache)  # the tiny models the tables describe
    out = tmp_path / "local"
    out.mkdir()
    for suffix in ("_trials.csv", "_curves.csv"):
        shutil.copy(LOCAL / f"pocket{suffix}", out)
    return out


def test_from_trials_redraws_the_curves_from_their_csv_and_leaves_the_csv(tmp_path, study_here, pocket_inputs):
    """The learning curves' png is drawn again from the curves csv (a person restyling a plot needs
    no run folder): the same figure size, both panels rows of the pocket table; the csv untouched."""
    from PIL import Image

    code, _, err = study_here("table", "pocket", "--profile", "local", "--from-trials", "--results", str(tmp_path))
    assert code == 0, err
    with Image.open(pocket_inputs / "pocket_curves.png") as made, Image.open(LOCAL / "pocket_curves.png") as committed:
        assert made.format == "PNG" and made.size == committed.size  # two curves (gt return, displacement)
    assert (pocket_inputs / "pocket_curves.csv").read_bytes() == (LOCAL / "pocket_curves.csv").read_bytes()


def test_a_random_policy_row_is_read_from_its_record_and_rolled_out_where_there_is_none(
        tmp_path, study_here, pocket_inputs):
    """The pocket table remade from its trials alone: with no record beside them, its random
    policy is rolled out here and recorded (with where and when); with a record, the row is the
    record's, whatever a rollout here would give."""
    from study.tables import random_policy

    def random_row():
        code, _, err = study_here("table", "pocket", "--profile", "local", "--from-trials", "--results", str(tmp_path))
        assert code == 0, err
        lines = (pocket_inputs / "pocket.md").read_text().splitlines()
        (row,) = [line for line in lines if line.startswith("| random policy")]
        return row

    row = random_row()
    record = json.loads((pocket_inputs / "pocket_random_policy.json").read_text())
    # What a rollout here gives (the committed record's digits are the machine's that made it).
    assert record["rows"] == {"hopper": random_policy("hopper", {})}
    assert set(record["rolled_out"]) == {"commit", "date", "machine"} and "CPU cores" in record["rolled_out"]["machine"]
    rnd = record["rows"]["hopper"]
    assert row.startswith(f"| random policy (uniform actions, {rnd['n']} episodes) | {rnd['eval']:.1f} | ")

    record["rows"]["hopper"]["eval"] = 999.0
    (pocket_inputs / "pocket_random_policy.json").write_text(json.dumps(record))
    assert random_row().startswith("| random policy (uniform actions, 20 episodes) | 999.0 | ")


@pytest.mark.parametrize("record", ['{"rows": ', '{"rows": {"walker2d": {}}}',
                                    '{"rows": {"hopper": {"eval": "high"}}}'])
def test_a_damaged_random_policy_record_is_one_line_and_leaves_the_table(record, tmp_path, study_here, pocket_inputs):
    (pocket_inputs / "pocket_random_policy.json").write_text(record)
    (pocket_inputs / "pocket.md").write_text("an earlier table\n")
    code, _, err = study_here("table", "pocket", "--profile", "local", "--from-trials", "--results", str(tmp_path))
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "pocket_random_policy.json" in err and "delete it, and the table rolls the random policy out again" in err
    assert (pocket_inputs / "pocket.md").read_text() == "an earlier table\n"
    assert (pocket_inputs / "pocket_random_policy.json").read_text() == record


def test_a_table_from_trials_without_a_trials_file_is_one_line(tmp_path, study_here):
    code, _, err = study_here("table", "table1", "--profile", "local", "--from-trials", "--results", str(tmp_path))
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "no trials file" in err and "python -m study run" in err
    assert not (tmp_path / "local" / "table1.md").exists()


@pytest.mark.slow  # it costs every paper model, built on the meta device
@PAPER_MODEL_COSTS
def test_the_committed_cost_plan_is_what_make_plan_makes(tmp_path, study_here):
    make = (ROOT / "Makefile").read_text()
    gpus, card = (re.search(rf"^{name} \?= (\S+)$", make, re.M).group(1) for name in ("GPUS", "CARD"))
    sweeps = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "sweeps").glob("*.yaml"))  # `sweeps/*.yaml`
    out = tmp_path / "plan.md"
    code, _, err = study_here("plan", *sweeps, "--profile", "paper", "--gpus", gpus, "--card", card, "--out", str(out))
    assert code == 0, err
    assert out.read_text() == (ROOT / "results" / "paper" / "plan.md").read_text()


def test_the_committed_pocket_evaluations_are_what_make_pocket_eval_runs():
    """`make pocket-eval` remakes every committed evaluation results/local/pocket_eval_*.md with the
    command the file records: the Makefile's settings and the files' commands are the same, and no
    file of that name holds anything the target would overwrite (comparisons against models that
    were not committed live in pocket_history_*.md, which nothing remakes)."""
    dry = subprocess.run(["make", "-n", "pocket-eval", "PY=python"], cwd=ROOT, capture_output=True, text=True)
    assert dry.returncode == 0, dry.stderr
    commands = [c.strip() for line in dry.stdout.splitlines() for c in line.split("&&")
                if "benchmarks/pocket_eval.py" in c]
    made = {re.search(r"--out (\S+)", c).group(1): c for c in commands}
    committed = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "results" / "local").glob("pocket_eval_*.md"))
    assert sorted(made) == committed
    assert {"hopper", "walker2d", "dog-stand"} <= {re.search(r"--env (\S+)", c).group(1) for c in commands}
    for out, command in made.items():
        text = (ROOT / out).read_text()
        recorded = re.findall(r"^command: `([^`]+)`", text, re.M)
        assert recorded == [command], out  # one command: the file is that command's output alone
        assert (ROOT / out).with_suffix(".csv").exists(), out
