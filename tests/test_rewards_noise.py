"""Source-noise schedules: pure functions of (seed, episode id, step), identical across processes."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from tadpol.errors import TadpolError
from tadpol.rewards import RewardSpec, build
from tadpol.rewards.noise import generator_seed, noise_key, source_noise
from tadpol.rewards.tiny import write_tiny_model

SHAPE = (4, 8, 8)


def test_per_episode_constant_within_episode_different_across():
    ep, st = np.array([0, 0, 0, 1, 1]), np.array([0, 1, 2, 0, 1])
    n = source_noise(0, "per-episode", ep, st, SHAPE)
    assert n.shape == (5, *SHAPE) and n.dtype == torch.float32
    assert torch.equal(n[0], n[1]) and torch.equal(n[0], n[2]) and torch.equal(n[3], n[4])
    assert not torch.allclose(n[0], n[3])


def test_global_constant_everywhere():
    n = source_noise(3, "global", np.array([0, 5, 2**62]), np.array([0, 9, 100]), SHAPE)
    assert torch.equal(n[0], n[1]) and torch.equal(n[0], n[2])
    assert not torch.allclose(n[0], source_noise(4, "global", np.array([0]), np.array([0]), SHAPE)[0])


def test_per_frame_fresh_each_step():
    n = source_noise(0, "per-frame", np.array([0, 0, 0]), np.array([0, 1, 2]), SHAPE)
    assert not torch.allclose(n[0], n[1]) and not torch.allclose(n[1], n[2])
    again = source_noise(0, "per-frame", np.array([0]), np.array([1]), SHAPE)
    assert torch.equal(n[1], again[0])  # a key, not a stream: order and batch do not matter


def test_noise_is_standard_normal_and_keyed_by_seed():
    n = source_noise(0, "per-frame", np.zeros(64, int), np.arange(64), SHAPE)
    assert abs(float(n.mean())) < 0.05 and abs(float(n.std()) - 1) < 0.05
    a = source_noise(0, "per-episode", np.array([7]), np.array([0]), SHAPE)
    b = source_noise(1, "per-episode", np.array([7]), np.array([0]), SHAPE)
    assert not torch.allclose(a, b)
    assert noise_key(0, "per-episode", 7, 123) == noise_key(0, "per-episode", 7, 0)
    assert generator_seed(noise_key(0, "global", 0, 0), SHAPE) < 2**63


def test_bad_keys():
    with pytest.raises(TadpolError, match="integers"):
        source_noise(0, "per-episode", np.array([0.5]), np.array([0]), SHAPE)
    with pytest.raises(TadpolError, match="episode_ids has 2 entries but steps has 1"):
        source_noise(0, "per-episode", np.array([0, 1]), np.array([0]), SHAPE)
    with pytest.raises(TadpolError, match="unknown noise schedule"):
        source_noise(0, "sometimes", np.array([0]), np.array([0]), SHAPE)


SCRIPT = """
import json, sys, numpy as np
from tadpol.rewards import RewardSpec, build
from tadpol.rewards.noise import source_noise
out = {}
for sched in ("per-episode", "global", "per-frame"):
    n = source_noise(11, sched, np.array([0, 0, 2**40]), np.array([0, 5, 1]), (4, 8, 8))
    out[sched] = n.double().sum(dim=(1, 2, 3)).tolist()
m = build(RewardSpec("tadpol", "a dog walking", model=sys.argv[1], seed=11))
f = np.random.default_rng(0).integers(0, 256, (3, 20, 30, 3), dtype=np.uint8)
out["reward"] = m.score(f, np.array([0, 0, 2**40]), np.array([0, 5, 1])).tolist()
print(json.dumps(out))
"""


def test_same_keys_same_noise_and_rewards_in_another_process(tmp_path_factory):
    tiny = write_tiny_model("tiny-sd", tmp_path_factory.getbasetemp() / "tiny-models")
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tiny)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    theirs = json.loads(proc.stdout.strip().splitlines()[-1])
    for sched in ("per-episode", "global", "per-frame"):
        n = source_noise(11, sched, np.array([0, 0, 2**40]), np.array([0, 5, 1]), (4, 8, 8))
        assert n.double().sum(dim=(1, 2, 3)).tolist() == theirs[sched]
    m = build(RewardSpec("tadpol", "a dog walking", model=str(tiny), seed=11))
    f = np.random.default_rng(0).integers(0, 256, (3, 20, 30, 3), dtype=np.uint8)
    np.testing.assert_allclose(m.score(f, np.array([0, 0, 2**40]), np.array([0, 5, 1])), theirs["reward"], rtol=1e-6)
