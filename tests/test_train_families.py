"""Every reward family trains through `tadpol train` (a short run each, tiny/stand-in models)."""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.slow  # starts Ray, trains or runs the CLI end to end: `make test`, not `make check`

PROMPT = "a stick figure walking across a grid floor"


@pytest.mark.parametrize("family", ["tadpol", "clip", "vid-tadpol", "liv", "text2reward"])
def test_short_train_with_each_family(tmp_path, local_ray, family):
    # `tadpol train` in-process (tadpol.cli.main, what the shell command runs) on the local
    # Ray: five Python and Ray starts would be most of these runs' time.
    from tadpol.cli import main

    out = tmp_path / "run"
    assert main(["train", "--env", "walker2d", "--reward", family,
                 "--prompt", PROMPT, "--steps", "512", "--hp", "rollout_steps=256", "--hp",
                 "minibatch_size=64", "--size", "32", "--eval-episodes", "1", "--in-process",
                 "--no-progress", "--out", str(out)]) == 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    train_rows = [r for r in rows if "charts/text_reward_per_step" in r]
    assert train_rows, "no relabelled iteration was logged"
    assert all(r["charts/reward_calls"] == 1 for r in train_rows), "one scoring call per sample()"
    assert rows[-1]["env_steps"] == 512
    # Stand-in models say so in every row and in the summary.
    summary = json.loads((out / "summary.json").read_text())
    assert "tests the pipeline, not the paper" in summary["note"]


@pytest.mark.parametrize("agent", ["rpo", "tdmpc"])
def test_a_missing_reward_model_is_refused_before_anything_is_written(tmp_path, model_cache, refused, monkeypatch,
                                                                      agent):
    # In-process (tadpol.cli.main): the refusal comes before Ray or any model starts, so a Python
    # start would be all of this test's time.
    monkeypatch.setenv("TADPOL_CACHE", model_cache)
    out = tmp_path / "run"
    env = "hopper" if agent == "rpo" else "dog-run"
    refused(["train", "--env", env, "--agent", agent, "--reward", "tadpol", "--prompt", PROMPT,
             "--model", str(tmp_path / "no-such-sd"), "--steps", "64", "--out", str(out)],
            "does not exist", "tadpol models tiny")
    assert not out.exists()
