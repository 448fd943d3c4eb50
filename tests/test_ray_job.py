"""`ray job submit` of a tiny sweep to a local Ray head that the test starts and stops."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tadpol.cluster import LOOPBACK_ENV, is_loopback_ip, listening_addresses, ray_process_ids

pytestmark = pytest.mark.slow  # starts Ray, trains or runs the CLI end to end: `make test`, not `make check`

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
SWEEP = """\
name: jobsweep
title: "a sweep submitted as a Ray job"
table: table1
envs: [inverted-double-pendulum]
methods:
  - {label: Environment Reward, reward: gt}
  - {label: TADPol, reward: stub}
prompts:
  inverted-double-pendulum: "a stick balancing vertically"
profiles:
  local: {steps: 1024, seeds: [0]}
"""
# Ports of its own, so the head never meets another Ray instance on this machine (a second
# head's dashboard agent cannot bind Ray's default agent port while another Ray holds it).
GCS_PORT, DASHBOARD_PORT = "6391", "8276"
AGENT_PORTS = ["--dashboard-agent-listen-port", "52391", "--dashboard-agent-grpc-port", "52392",
               "--runtime-env-agent-port", "52393", "--metrics-export-port", "52394",
               "--node-manager-port", "52395", "--object-manager-port", "52396"]


@pytest.fixture
def ray_head(tmp_path):
    # Loopback only (tadpol.cluster): the head binds 127.0.0.1 and the job's driver dials it.
    env = dict(os.environ, RAY_AUTH_MODE="disabled", **LOOPBACK_ENV)
    env.pop("RAY_ADDRESS", None)
    temp_dir = Path("/tmp") / f"tadpol-ray-job-{os.getpid()}"  # short: unix socket paths
    start = subprocess.run(
        [str(BIN / "ray"), "start", "--head", "--node-ip-address", "127.0.0.1", "--port", GCS_PORT,
         "--dashboard-port", DASHBOARD_PORT, "--dashboard-host", "127.0.0.1", "--num-cpus", "2",
         "--temp-dir", str(temp_dir), "--disable-usage-stats", *AGENT_PORTS],
        capture_output=True, text=True, env=env, timeout=180)
    assert start.returncode == 0, start.stderr[-2000:]
    try:
        exposed = [entry for entry in listening_addresses(ray_process_ids(str(temp_dir)))
                   if not is_loopback_ip(entry[1])]
        assert not exposed, f"the head listens beyond the loopback: {exposed}"
        yield env
    finally:
        _stop_head(temp_dir)
        shutil.rmtree(temp_dir, ignore_errors=True)


def _stop_head(temp_dir: Path) -> None:
    """Stop this head's processes only (`ray stop` would stop every Ray on the machine): they
    are the ones whose command line names its temp dir, plus the job drivers they started."""
    import psutil

    mine = []
    for pid in ray_process_ids(str(temp_dir)):
        try:
            proc = psutil.Process(pid)
            proc.kill()
            mine.append(proc)
        except psutil.NoSuchProcess:
            pass
    psutil.wait_procs(mine, timeout=30)


def test_sweep_runs_as_a_ray_job(tmp_path, ray_head):
    work = tmp_path / "work"
    # The working dir as `ray job submit --working-dir .` would ship it: the code and a sweep.
    shutil.copytree(ROOT, work, ignore=shutil.ignore_patterns(".venv", ".git", "results",
                                                              "__pycache__", "*.egg-info"))
    (work / "sweeps" / "jobsweep.yaml").write_text(SWEEP)
    results = tmp_path / "results"
    for _attempt in range(12):
        submit = _submit(work, tmp_path, results, ray_head)
        # A fresh head's dashboard agent takes a few seconds to accept jobs.
        if "No available agent" not in submit.stdout + submit.stderr:
            break
        time.sleep(5)
    assert submit.returncode == 0, (submit.stdout[-3000:], submit.stderr[-3000:])
    assert "succeeded" in submit.stdout.lower(), submit.stdout[-3000:]
    summaries = list((results / "local" / "runs" / "jobsweep").glob("*/summary.json"))
    assert len(summaries) == 2


def _submit(work, tmp_path, results, env):
    return subprocess.run(
        [str(BIN / "ray"), "job", "submit", "--address", f"http://127.0.0.1:{DASHBOARD_PORT}",
         "--working-dir", ".", "--runtime-env-json",
         json.dumps({"env_vars": {"TADPOL_CACHE": str(tmp_path / "cache"), "OMP_NUM_THREADS": "1",
                                  **LOOPBACK_ENV}}),
         "--", sys.executable, "-m", "study", "run", "sweeps/jobsweep.yaml", "--results",
         str(results)],
        capture_output=True, text=True, cwd=work, env=env, timeout=900)
