"""What the command lines import before they need it: building either parser (`--help`, every
usage error), listing and rendering envs, the modules of the study's driver, tables and
rehearsal, and what a table reads of a trial (its metrics, its reward's form) load no torch.
Torch is imported where a model or an agent is built (it costs a command about 1.5 s of a 2-core
machine, and the study's drivers and tables run no model)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # a fresh interpreter: `make test`, not `make check`

SCRIPT = """
import json, sys
from tadpol.cli import build_parser as tadpol_parser
from study.__main__ import build_parser as study_parser
tadpol_parser(); study_parser()
import tadpol.envs
env = tadpol.envs.make("hopper", size=16, render=True)
env.reset(seed=0)
_, _, _, _, info = env.step(env.action_space.sample())
assert info["frame"].shape == (16, 16, 3)
import study.rehearse, study.run, study.tables  # noqa: E401
import pathlib, tempfile
from study.tables import trial_metrics
from tadpol.rewards.profiles import describe_reward_form
from tadpol.rewards.spec import RewardSpec
run = pathlib.Path(tempfile.mkdtemp())
(run / "summary.json").write_text(json.dumps({"env_steps": 10}))
(run / "metrics.jsonl").write_text(json.dumps({"env_steps": 10, "charts/gt_return_max": 3.0,
                                               "charts/gt_return_mean": 2.0}) + "\\n")
metrics = trial_metrics(run)
assert metrics["best"] == 3.0 and metrics["final"] == 2.0
for contrastive in (False, True):
    spec = RewardSpec(family="tadpol", prompt="a dog", profile="paper", contrastive=contrastive)
    assert "t = 450" in describe_reward_form(spec)
print(json.dumps(sorted(m for m in sys.modules if m == "torch" or m.startswith("torch."))))
"""


def test_parsers_envs_and_the_study_drivers_import_no_torch():
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert json.loads(done.stdout.strip().splitlines()[-1]) == []

