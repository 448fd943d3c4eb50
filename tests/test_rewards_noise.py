"""Source-noise schedules: pure functions of (seed, episode id, step), identical across processes."""

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from tadpol.errors import TadpolError
from tadpol.rewards import RewardSpec, build
from tadpol.rewards.noise import generator_seed, noise_key, noise_levels, source_noise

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


# generator_seed(("per-episode", 0, 7), (4, 8, 8)) of tadpol-noise-v1, computed once.
PINNED_SEED = 5547017076550649078


def test_generator_seed_is_sha256_of_the_key_text():
    # The documented derivation, written out: the key's decimal text and the shape joined by
    # "|", SHA-256, the first 8 bytes read little-endian, the top bit cleared (a 63-bit seed).
    for key, shape in ((("global", 3), SHAPE), (("per-episode", 0, 7), (4, 64, 64)),
                       (("per-frame", 11, -5, 2**40), SHAPE), (("per-episode", 1, 2**63 - 1), SHAPE)):
        text = "|".join(["tadpol-noise-v1", *(str(part) for part in key), "x".join(map(str, shape))])
        digest = hashlib.sha256(text.encode("ascii")).digest()
        assert generator_seed(key, shape) == int.from_bytes(digest[7::-1], "big") % 2**63, key
    # Pinned, so that a changed derivation cannot keep its version name (old runs' noise would
    # silently change under them): this key's seed, and the noise torch draws from it.
    key = noise_key(0, "per-episode", 7, 0)
    assert generator_seed(key, SHAPE) == PINNED_SEED
    pinned = torch.randn(SHAPE, generator=torch.Generator().manual_seed(PINNED_SEED))
    assert torch.equal(source_noise(0, "per-episode", np.array([7]), np.array([0]), SHAPE)[0], pinned)


def test_distinct_keys_give_distinct_seeds_and_noise_across_the_integer_range():
    # Around every boundary an integer could be cut at (32 bits, float's 53, int64's sign, uint64):
    # a key that lost bits on the way would collide with its neighbour.
    int64_ids = np.array([-2**63, -2**63 + 1, -2**32, -1, 0, 1, 2**31 - 1, 2**31, 2**32 - 1, 2**32,
                          2**32 + 1, 2**53, 2**53 + 1, 2**62, 2**63 - 2, 2**63 - 1], dtype=np.int64)
    uint64_ids = np.array([2**63, 2**63 + 1, 2**64 - 2, 2**64 - 1], dtype=np.uint64)
    ids = [*int64_ids.tolist(), *uint64_ids.tolist()]
    seeds = [generator_seed(noise_key(0, "per-episode", i, 0), SHAPE) for i in ids]
    assert len(set(seeds)) == len(ids)
    noise = torch.cat([source_noise(0, "per-episode", int64_ids, np.zeros(len(int64_ids), np.int64), SHAPE),
                       source_noise(0, "per-episode", uint64_ids, np.zeros(len(uint64_ids), np.int64), SHAPE)])
    assert len({tuple(row.flatten()[:4].tolist()) for row in noise}) == len(ids)
    # Steps and seeds are key parts too; the shape is part of the seed.
    assert generator_seed(noise_key(0, "per-frame", 0, 2**53), SHAPE) != \
        generator_seed(noise_key(0, "per-frame", 0, 2**53 + 1), SHAPE)
    assert generator_seed(("global", 2**63), SHAPE) != generator_seed(("global", -2**63), SHAPE)
    assert generator_seed(("global", 0), (4, 8, 8)) != generator_seed(("global", 0), (4, 64, 2))


def test_no_two_keys_of_a_run_share_a_seed():
    # A run's per-frame keys: 8 episodes of 2048 steps, every one its own seed.
    seeds = {generator_seed(noise_key(0, "per-frame", ep, st), SHAPE) for ep in range(8) for st in range(2048)}
    assert len(seeds) == 8 * 2048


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


@pytest.mark.slow
def test_same_keys_same_noise_and_rewards_in_another_process(tiny_model):
    tiny = tiny_model("tiny-sd")
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tiny)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    theirs = json.loads(proc.stdout.strip().splitlines()[-1])
    for sched in ("per-episode", "global", "per-frame"):
        n = source_noise(11, sched, np.array([0, 0, 2**40]), np.array([0, 5, 1]), (4, 8, 8))
        assert n.double().sum(dim=(1, 2, 3)).tolist() == theirs[sched]
    m = build(RewardSpec("tadpol", "a dog walking", model=str(tiny), seed=11))
    f = np.random.default_rng(0).integers(0, 256, (3, 20, 30, 3), dtype=np.uint8)
    # Exactly: float32 rewards survive the JSON round trip unchanged (a float64 holds them exactly).
    assert m.score(f, np.array([0, 0, 2**40]), np.array([0, 5, 1])).tolist() == theirs["reward"]


def test_a_noise_level_range_draws_one_level_per_episode_from_the_seed():
    spec = RewardSpec("tadpol", "a dog walking", noise_level_range=(400, 500), schedule="per-frame")
    episodes = np.repeat(np.arange(200), 3)
    levels = noise_levels(spec, episodes)
    assert levels.dtype == np.int64 and levels.min() >= 400 and levels.max() <= 499
    per_episode = levels.reshape(200, 3)
    assert (per_episode == per_episode[:, :1]).all()          # every step of an episode alike
    assert len(set(per_episode[:, 0])) > 50                    # and episodes differ
    # Uniform over the 100 levels: 200 draws put about half of them in the lower half.
    assert 70 < (per_episode[:, 0] < 450).sum() < 130
    # A pure function of (seed, episode): another order, another batch, the same level ...
    np.testing.assert_array_equal(noise_levels(spec, episodes[::-1]), levels[::-1])
    np.testing.assert_array_equal(noise_levels(spec, [7]), levels[21:22])
    # ... and of nothing else: another seed draws other levels.
    other = noise_levels(spec.replace(seed=1), episodes)
    assert (other != levels).mean() > 0.9
    # Without a range, the spec's level for every row.
    np.testing.assert_array_equal(noise_levels(RewardSpec("tadpol", "x", noise_level=300), [1, 2]), [300, 300])
