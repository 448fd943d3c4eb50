"""The dog's posture as its evaluation reports it: the caption rules' quantities over a rollout, read
again here straight from the physics, and the table's seed-by-seed check of each prompt's posture."""

from __future__ import annotations

import os

import numpy as np
import pandas as pd
import pytest

from tadpol.rewards.pocket.captions import DOG_ROLLING, DOG_STANDING, RootState, posture_of, rules_for

os.environ.setdefault("MUJOCO_GL", "egl")
RULES = rules_for("dog-stand")


def test_posture_of_hand_made_states_is_their_means_and_caption_shares():
    states = [RootState(height=0.42, angle=0.02, vx=0.05, roll=-0.03),   # standing
              RootState(height=0.15, angle=0.0, vx=0.3, roll=1.6),       # rolling, on its side
              RootState(height=0.30, angle=-0.2, vx=0.0, roll=-3.0),     # rolling, on its back
              RootState(height=0.31, angle=0.0, vx=0.0, roll=0.0)]       # crouching: no caption
    posture = posture_of(states, RULES)
    assert posture["torso_height"] == pytest.approx((0.42 + 0.15 + 0.30 + 0.31) / 4)
    assert posture["torso_pitch"] == pytest.approx((0.02 + 0.0 - 0.2 + 0.0) / 4)
    assert posture["torso_abs_roll"] == pytest.approx((0.03 + 1.6 + 3.0 + 0.0) / 4)
    assert posture["forward_velocity"] == pytest.approx((0.05 + 0.3 + 0.0 + 0.0) / 4)
    assert posture[f"share:{DOG_ROLLING}"] == 0.5 and posture[f"share:{DOG_STANDING}"] == 0.25
    assert sum(posture[f"share:{c}"] for c in RULES.captions) == 0.75  # one step fits no caption
    assert posture_of([], RULES) == {}


def test_every_dog_task_reads_posture_by_the_one_rule_set():
    assert all(rules_for(env) is RULES for env in ("dog-walk", "dog-trot", "dog-run"))


@pytest.mark.slow
def test_evaluation_posture_is_the_torso_the_physics_shows():
    import tadpol.envs  # noqa: F401  (GL backend first)
    from study.tables import UniformActions
    from tadpol.agents.tdmpc.evaluate import rollout, summarize, tap_dog_rewards
    from tadpol.envs import make

    env = make("dog-stand", time_limit=30)
    rows = summarize(rollout(UniformActions(env.action_space.shape[0], seed=3), env, 2, 0, tap=tap_dog_rewards(env)))
    # The same actions again, the torso read here from dm_control's own accessors.
    policy = UniformActions(env.action_space.shape[0], seed=3)
    heights, rolls = [], []
    for episode in range(2):
        env.reset(seed=episode)
        done = False
        while not done:
            action, _ = policy.act(None, None, False)
            low, high = env.action_space.low, env.action_space.high
            _, _, terminated, truncated, _ = env.step(low + (action[0] + 1) * 0.5 * (high - low))
            physics = env.unwrapped.physics
            heights.append(physics.named.data.xpos["torso", "z"])
            zx, zy, zz = physics.named.data.xmat["torso", ["zx", "zy", "zz"]]
            rolls.append(abs(np.arctan2(zy, zz)))
            done = terminated or truncated
    env.close()
    # Per-episode means, then their mean (both episodes are 15 agent steps long).
    assert rows["eval/posture/torso_height_mean"] == pytest.approx(np.mean(heights), rel=1e-6)
    assert rows["eval/posture/torso_abs_roll_mean"] == pytest.approx(np.mean(rolls), rel=1e-6)


def test_posture_check_compares_each_prompt_with_the_others_seed_by_seed():
    from study.sweep import load_sweep
    from study.tables import prompt_posture_checks

    sweep = load_sweep("sweeps/pocket-dog.yaml")
    method = next(m.label for m in sweep.methods if m.takes_prompt)
    standing, hind, rolling = sweep.prompts["dog-stand"]
    share = {standing: "share:a dog standing", hind: "share:a dog standing on its hind legs",
             rolling: "share:a dog rolling on the ground"}
    rows = []
    # Seed 0: every agent holds its own posture most. Seed 1: the rolling agent rolls least.
    values = {0: {standing: (0.6, 0.1, 0.0), hind: (0.1, 0.3, 0.1), rolling: (0.0, 0.0, 0.9)},
              1: {standing: (0.5, 0.2, 0.4), hind: (0.2, 0.2, 0.5), rolling: (0.1, 0.1, 0.2)}}
    for seed, by_prompt in values.items():
        for prompt, (s, h, r) in by_prompt.items():
            rows.append({"env": "dog-stand", "method": method, "prompt": prompt, "seed": seed, "finished": True,
                         share[standing]: s, share[hind]: h, share[rolling]: r,
                         "torso_height": 0.4, "torso_pitch": 0.1 + h, "torso_abs_roll": 3 * r,
                         "forward_velocity": 0.0})
    lines = prompt_posture_checks(sweep, pd.DataFrame(rows), "dog-stand")
    by_prompt = {p: next(line for line in lines if f'"{p}"' in line.split("**")[1]) for p in (standing, hind, rolling)}
    assert 'share of steps "a dog rolling on the ground": higher than every other prompt\'s agent on 1 of 2' \
        in by_prompt[rolling]
    assert "seed 1: 0.200 vs 0.400, 0.500" in by_prompt[rolling]  # a share: in thousandths
    assert "seed 1: 0.60 vs 1.20, 1.50" in by_prompt[rolling]  # abs(roll) in rad: two decimals
    # Seed 1's hind-legs share ties the standing agent's (0.2 = 0.2): a tie is not higher.
    assert "a dog standing on its hind legs\": higher than every other prompt's agent on 1 of 2" in by_prompt[hind]
    assert "torso pitch (rad): higher than every other prompt's agent on 1 of 2" in by_prompt[hind]
    assert "on 2 of 2 seeds" in by_prompt[standing]


def test_the_contact_sheet_shows_each_finished_trials_film_at_its_fractions(tmp_path):
    import imageio.v2 as imageio
    from PIL import Image

    from study.plots import policy_sheet
    from study.run import trial_run_dir
    from study.sweep import load_sweep, profile_named

    sweep = load_sweep("sweeps/pocket-dog.yaml")
    profile = sweep.profile_for(profile_named("local"))
    trials = sweep.trials(profile)
    # Two finished trials with films whose frame i is grey level 2 i; one unfinished with a film.
    for k, trial in enumerate(trials[:3]):
        run_dir = trial_run_dir(tmp_path, profile, trial)
        run_dir.mkdir(parents=True)
        if k < 2:
            (run_dir / "summary.json").write_text("{}")
        frames = [np.full((64, 64, 3), 2 * i, np.uint8) for i in range(100)]
        imageio.mimwrite(run_dir / "video.mp4", frames, fps=30, macro_block_size=1)
    out = policy_sheet(sweep, profile, tmp_path, tmp_path / "sheet.png")
    sheet = np.asarray(Image.open(out))
    tile_h = 64 + 18  # a frame and its label strip (tadpol.envs.sheet.caption)
    assert sheet.shape[:2] == (2 * tile_h, 5 * 64)  # two rows (finished trials), five fractions
    for row in range(2):
        for col, index in enumerate((10, 30, 50, 70, 90)):
            tile = sheet[row * tile_h + 8: row * tile_h + 56, col * 64 + 8: col * 64 + 56]
            assert abs(float(tile.mean()) - 2 * index) < 4  # mp4 is lossy; neighbours differ by 2
    assert policy_sheet(sweep, profile, tmp_path / "none", tmp_path / "empty.png") is None
