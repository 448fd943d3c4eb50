"""The dog's pocket-model data: caption rules on hand-made states and posed bodies, the sources, the view."""

from __future__ import annotations

import os

import numpy as np
import pytest

from tadpol.rewards.pocket.captions import (
    DOG_HIND_LEGS,
    DOG_LYING,
    DOG_ROLLING,
    DOG_STANDING,
    DOG_WALKING,
    RootState,
    rules_for,
)

os.environ.setdefault("MUJOCO_GL", "egl")
RULES = rules_for("dog-stand")


@pytest.mark.parametrize("state, caption", [
    (RootState(height=0.42, angle=0.02, vx=0.05, roll=-0.03), DOG_STANDING),
    (RootState(height=0.40, angle=-0.1, vx=1.2, roll=0.1), DOG_WALKING),
    (RootState(height=0.20, angle=0.1, vx=0.0, roll=0.2), DOG_LYING),
    (RootState(height=0.75, angle=1.1, vx=0.0, roll=0.0), DOG_HIND_LEGS),
    (RootState(height=0.15, angle=0.0, vx=0.3, roll=1.6), DOG_ROLLING),     # on its side
    (RootState(height=0.30, angle=-0.2, vx=0.0, roll=-3.0), DOG_ROLLING),   # on its back
    (RootState(height=0.40, angle=0.0, vx=0.35, roll=0.0), None),           # between standing and walking
    (RootState(height=0.31, angle=0.0, vx=0.0, roll=0.0), None),            # crouching: neither lying nor standing
    (RootState(height=0.30, angle=0.9, vx=0.0, roll=0.0), None),            # nose up but not risen: sitting
])
def test_dog_caption_rules_on_hand_made_states(state, caption):
    assert RULES.caption(state) == caption


def test_dog_rules_name_five_captions_and_a_measure_for_each_posture_prompt():
    assert len(RULES.captions) == 5 and len(set(RULES.captions)) == 5
    named = {m.caption: m.quantity for m in RULES.selection_measures}
    assert named == {DOG_STANDING: "height", DOG_HIND_LEGS: "angle", DOG_ROLLING: "abs_roll", DOG_WALKING: "vx"}
    assert len(RULES.describe()) == 6


@pytest.fixture(scope="module")
def dog():
    from tadpol.envs import make
    from tadpol.rewards.pocket.dog import DogPoser

    env = make("dog-stand", size=32, render=True, camera="profile", action_repeat=2)
    env.reset(seed=3)
    yield env, DogPoser(env)
    env.close()


def _body_z(env, name: str) -> float:
    import mujoco

    core = env.unwrapped
    return float(core.mj_data.xpos[mujoco.mj_name2id(core.mj_model, mujoco.mjtObj.mjOBJ_BODY, name)][2])


def test_posed_dogs_get_their_captions_from_the_simulator_state(dog):
    from tadpol.rewards.pocket.captions import dog_state

    env, poser = dog
    physics = env.unwrapped.physics
    rest = env.unwrapped.mj_model.qpos0[poser.hinge_qpos].copy()
    xy = np.zeros(2)

    # Standing still: the default pose, level, any heading.
    poser.set(rest, yaw=2.0, pitch=0.0, roll=0.0, xy=xy)
    assert RULES.caption(dog_state(physics, vx=0.0)) == DOG_STANDING
    assert RULES.caption(dog_state(physics, vx=1.0)) == DOG_WALKING

    # On its hind legs: the head is well above the hips (nose up is positive pitch), hips lowest.
    joints = rest.copy()
    for side in "LR":
        joints[poser.hinge_index(f"hip_{side}_extend")] = 0.9
    poser.set(joints, yaw=-1.0, pitch=1.2, roll=0.0, xy=xy)
    assert _body_z(env, "skull") > _body_z(env, "pelvis") + 0.4
    state = dog_state(physics, vx=0.0)
    assert state.angle == pytest.approx(1.2, abs=1e-6)
    assert RULES.caption(state) == DOG_HIND_LEGS

    # On its back: the paws are above the torso, and the rules call it rolling on the ground.
    poser.set(rest, yaw=0.5, pitch=0.0, roll=np.pi - 0.1, xy=xy)
    assert min(_body_z(env, b) for b in ("toe_L", "toe_R")) > _body_z(env, "torso")
    state = dog_state(physics, vx=0.0)
    assert abs(state.roll) == pytest.approx(np.pi - 0.1, abs=1e-6)
    assert RULES.caption(state) == DOG_ROLLING


def test_the_profile_view_turns_with_the_dog(dog):
    """The same pose at two headings: from `profile` the dog's silhouette stays (the camera turned
    with it; only the floor under it differs), from the world-fixed `side` view it does not."""
    from tadpol.envs.render import FrameRenderer

    env, poser = dog
    core = env.unwrapped
    side = FrameRenderer(core.mj_model, (32, 32), "side", core.cameras(), "fast")
    rest = core.mj_model.qpos0[poser.hinge_qpos].copy()
    frames = {}
    try:
        for yaw in (0.0, 1.3):
            poser.set(rest, yaw=yaw, pitch=0.0, roll=0.0, xy=np.zeros(2))
            frames[yaw] = env.render_frame().astype(float), side.render(core.mj_data).astype(float)
    finally:
        side.close()
    # The dog's pixels: its skin is red over the green floor and the blue sky.
    def dog_mask(frame):
        return frame[..., 0] > frame[..., 1] + 30

    def overlap(a, b):
        return (dog_mask(a) & dog_mask(b)).sum() / (dog_mask(a) | dog_mask(b)).sum()
    assert dog_mask(frames[0.0][0]).sum() > 20  # the dog is in view
    assert overlap(frames[0.0][0], frames[1.3][0]) > 0.8
    assert overlap(frames[0.0][1], frames[1.3][1]) < 0.6


@pytest.mark.slow  # spawns two collector processes
def test_collected_dog_frames_are_captioned_by_the_rules_from_their_stored_state():
    from tadpol.rewards.pocket.data import collect_parallel
    from tadpol.rewards.pocket.dog import DOG_SOURCES

    # Its own process (spawned): one GL context per process.
    frames = collect_parallel("dog-stand", 240, seed=11, size=32, workers=2, camera="profile")
    assert len(frames) >= 240 and frames.frames.shape[1:] == (32, 32, 3)
    label_of = {c: i for i, c in enumerate(RULES.captions)}
    for i in range(len(frames)):
        state = RootState(float(frames.height[i]), float(frames.angle[i]), float(frames.vx[i]), float(frames.roll[i]))
        assert frames.label[i] == label_of.get(RULES.caption(state), -1)
    assert set(np.unique(frames.source)) <= set(range(len(DOG_SOURCES)))
    assert len(np.unique(frames.label[frames.label >= 0])) >= 2


def test_a_dog_task_that_shares_the_model_of_dog_stand_is_refused_a_model_of_its_own():
    from tadpol.errors import TadpolError
    from tadpol.rewards.pocket.train import PocketRecipe

    with pytest.raises(TadpolError, match=r"dog-walk shares the pocket model of dog-stand.*--env dog-stand"):
        PocketRecipe(env="dog-walk")


def _hand_made(captions, height, angle, roll, frames=None):
    """A FrameSet of hand-made root states, one frame per caption given (None: no caption; blank 2x2
    images unless `frames`), episode 0, steps 0, 1, ..."""
    from tadpol.rewards.pocket.data import FrameSet

    n = len(captions)
    label = np.array([-1 if c is None else RULES.captions.index(c) for c in captions])
    return FrameSet(frames=np.zeros((n, 2, 2, 3), np.uint8) if frames is None else frames,
                    episode=np.zeros(n, int), step=np.arange(n), height=np.asarray(height, float),
                    angle=np.asarray(angle, float), vx=np.zeros(n), label=label, source=np.zeros(n, int),
                    captions=tuple(RULES.captions), roll=np.asarray(roll, float))


def test_the_caption_reference_is_the_rank_correlation_of_the_caption_indicator():
    """Four hand-made frames: two standing (torso 0.40, 0.44 m), one on its hind legs (0.70 m),
    one rolling (0.15 m). The standing indicator (1, 1, 0, 0) against the heights: ranks
    (3.5, 3.5, 1.5, 1.5) and (2, 3, 4, 1), whose Pearson correlation is 0 (the hind legs top the
    height the standing caption names). Pitch: the hind-legs indicator ranks first on the
    hind legs' largest pitch, a correlation of sqrt(3)/3 * 3 / 3 computed below."""
    from tadpol.rewards.pocket.evaluate import caption_reference

    frames = _hand_made((DOG_STANDING, DOG_STANDING, DOG_HIND_LEGS, DOG_ROLLING), height=[0.40, 0.44, 0.70, 0.15],
                        angle=[0.0, 0.1, 1.1, 0.05], roll=[0.0, 0.1, 0.0, 1.6])
    out = caption_reference(frames, np.arange(len(frames)), list(RULES.captions), RULES)
    assert out["standing~height contrastive"] == pytest.approx(0.0, abs=1e-12)
    # hind legs: indicator ranks (2, 2, 4, 2) vs pitch ranks (1, 3, 4, 2): centred (-.5,-.5,1.5,-.5)
    # and (-1.5, .5, 1.5, -.5): covariance 3, norms sqrt(3) and sqrt(5) -> 3 / sqrt(15).
    assert out["hind legs~pitch contrastive"] == pytest.approx(3 / np.sqrt(15))
    # rolling: indicator ranks (2, 2, 2, 4) vs |roll| (0, 0.1, 0, 1.6) ranks (1.5, 3, 1.5, 4):
    # centred (-.5, -.5, -.5, 1.5) and (-1, .5, -1, 1.5): covariance 3, norms sqrt(3), sqrt(4.5).
    assert out["rolling~abs(roll) raw"] == pytest.approx(3 / np.sqrt(13.5))
    assert out["accuracy"] == 1.0
    # The indicator separates every caption it has frames of; of the others there is nothing to separate.
    for caption in RULES.captions:
        held = caption in (DOG_STANDING, DOG_HIND_LEGS, DOG_ROLLING)
        assert out[f"separation: {caption}"] == 1.0 if held else np.isnan(out[f"separation: {caption}"])
    assert out["hind legs~pitch separated"] == out["hind legs~pitch contrastive"]


def test_the_level_height_measure_leaves_the_pitched_and_rolled_frames_out():
    """Five hand-made frames: standing at 0.40 and 0.44 m, lying at 0.20 m (all level), on its
    hind legs at 0.70 m (pitch 1.1) and rolling at 0.15 m (roll 1.6). On all five, the standing
    indicator ranks (4.5, 4.5, 2, 2, 2) against the heights' (3, 4, 2, 5, 1): centred
    (1.5, 1.5, -1, -1, -1) and (0, 1, -1, 2, -2), covariance 2.5, norms sqrt(7.5) and sqrt(10).
    Among the three level frames: (2.5, 2.5, 1) against (2, 3, 1), covariance 1.5, norms
    sqrt(1.5) and sqrt(2)."""
    from tadpol.rewards.pocket.evaluate import caption_reference, root_states

    frames = _hand_made((DOG_STANDING, DOG_STANDING, DOG_LYING, DOG_HIND_LEGS, DOG_ROLLING),
                        height=[0.40, 0.44, 0.20, 0.70, 0.15], angle=[0.0, 0.1, 0.0, 1.1, 0.05],
                        roll=[0.0, 0.1, 0.0, 0.0, 1.6])
    rows = np.arange(len(frames))
    level_height = next(m for m in RULES.measures if m.name == "standing~level height")
    assert np.isnan(level_height.values(root_states(frames, rows))).tolist() == [False, False, False, True, True]
    out = caption_reference(frames, rows, list(RULES.captions), RULES)
    assert out["standing~height contrastive"] == pytest.approx(2.5 / np.sqrt(75))
    assert out["standing~level height contrastive"] == pytest.approx(1.5 / np.sqrt(3))


def test_the_rise_measure_reads_every_frame_of_its_probe_and_profiles_the_reward_along_the_pitch():
    """Five hand-made frames: held-out standing (pitch 0) and on its hind legs (1.1), then three of
    the rising probe: standing (0), halfway up with no caption (0.6), on its hind legs (1.1). A
    hind-legs reward equal to the pitch: on the probe's frames, the uncaptioned one included, it
    ranks like the pitch (1), at rank percentiles 1/6, 1/2, 5/6 in the bins '< 0.25', '0.5-0.65',
    '> 1'. The balanced rows (held-out, captioned) never see the probe. The caption indicator's
    (0, 0, 1) against (0, 0.6, 1.1): ranks (1.5, 1.5, 3) and (1, 2, 3), covariance 1.5, norms
    sqrt(1.5) and sqrt(2); its tie at the bottom puts the halfway frame at percentile 1/3."""
    from tadpol.rewards.pocket.dog import DOG_SOURCES, RISE_PROBE
    from tadpol.rewards.pocket.evaluate import caption_reference, metrics

    frames = _hand_made((DOG_STANDING, DOG_HIND_LEGS, DOG_STANDING, None, DOG_HIND_LEGS),
                        height=[0.40, 0.70, 0.40, 0.55, 0.70], angle=[0.0, 1.1, 0.0, 0.6, 1.1], roll=[0.0] * 5)
    frames.source[2:] = DOG_SOURCES.index(RISE_PROBE)
    captions = list(RULES.captions)
    rows = np.array([0, 1])
    hind = captions.index(DOG_HIND_LEGS)
    mse_c = np.ones((5, len(captions)))
    mse_c[:, hind] = 1.0 - frames.angle + [0.5, 0.5, 0, 0, 0]  # contrastive hind-legs reward: the pitch
    out = metrics(frames, {"mse_c": mse_c, "mse_u": np.ones(5), "kappa": 1.0}, rows, captions, RULES)
    rise = "hind legs~pitch, rising"
    assert out[f"{rise} contrastive"] == pytest.approx(1.0)
    assert out[f"{rise} at < 0.25"] == pytest.approx(1 / 6)
    assert out[f"{rise} at 0.5-0.65"] == pytest.approx(1 / 2)
    assert out[f"{rise} at > 1"] == pytest.approx(5 / 6)
    assert np.isnan(out[f"{rise} at 0.25-0.5"]) and np.isnan(out[f"{rise} at 0.8-1"])
    assert out["frames"] == 2
    reference = caption_reference(frames, rows, captions, RULES)
    assert reference[f"{rise} contrastive"] == pytest.approx(1.5 / np.sqrt(3))
    assert reference[f"{rise} at 0.5-0.65"] == pytest.approx(1 / 3)


def test_a_correlations_interval_resamples_whole_episodes():
    """Two episodes of three frames: in one the reward follows the values (Spearman 1), in the other
    it runs against them (-1). Drawing two episodes with replacement gives both of the first (1),
    both of the second (-1) or one of each (0), a quarter, a quarter and a half of the time: the
    central 90% runs from -1 to 1. Resampling frames one by one would mix the two within a draw."""
    from tadpol.rewards.pocket.evaluate import episode_interval

    values = np.array([0.0, 1.0, 2.0, 0.0, 1.0, 2.0])
    reward = np.array([0.0, 1.0, 2.0, 2.0, 1.0, 0.0])
    episodes = np.array([7, 7, 7, 9, 9, 9])
    assert episode_interval(reward, values, episodes) == (pytest.approx(-1.0), pytest.approx(1.0))
    assert episode_interval(values, values, episodes) == (pytest.approx(1.0), pytest.approx(1.0))
    # A NaN value leaves its frame out; one episode left cannot be resampled.
    assert np.isnan(episode_interval(reward, np.where(episodes == 9, np.nan, values), episodes)).all()


def test_the_rising_probe_goes_from_standing_through_the_uncaptioned_middle_to_the_hind_legs():
    """The probe's frames: both ends' captions and the poses between them, which have none; the
    training mix never draws it (its weight is 0)."""
    from tadpol.rewards.pocket.data import collect_dog, training_sources
    from tadpol.rewards.pocket.dog import DOG_SOURCE_WEIGHTS, DOG_SOURCES, RISE_PROBE

    assert DOG_SOURCE_WEIGHTS[DOG_SOURCES.index(RISE_PROBE)] == 0.0
    assert training_sources("dog-stand") == ("posed", "walked", "released", "random")  # what a card lists
    probe = collect_dog("dog-stand", 240, seed=3, camera="profile", only=RISE_PROBE)
    assert (probe.source == DOG_SOURCES.index(RISE_PROBE)).all()
    labels = {RULES.captions[k] if k >= 0 else None for k in probe.label}
    assert {DOG_STANDING, DOG_HIND_LEGS, None} <= labels
    middle = (probe.angle > RULES.upright) & (probe.angle < RULES.hind_pitch)
    assert middle.any() and (probe.label[middle] == -1).all()
    assert np.abs(probe.roll).max() < RULES.upright


def test_errors_averaged_over_noise_draws_are_the_mean_of_each_draws_errors():
    from tadpol.rewards.pocket import model_for
    from tadpol.rewards.pocket.evaluate import mean_of_draws, score_captions

    folder = model_for("dog-stand", "pair")
    frames = _hand_made([DOG_STANDING] * 4, height=[0.4] * 4, angle=[0.0] * 4, roll=[0.0] * 4,
                        frames=np.random.default_rng(0).integers(0, 255, (4, 32, 32, 3), dtype=np.uint8))
    one, two = mean_of_draws(folder, frames, 450, seed=3, draws=2)
    first, second = score_captions(folder, frames, 450, 3), score_captions(folder, frames, 450, 4)
    assert np.array_equal(one["mse_c"], first["mse_c"]) and np.array_equal(one["mse_u"], first["mse_u"])
    assert not np.allclose(first["mse_c"], second["mse_c"])  # another seed, another noise draw
    assert np.allclose(two["mse_c"], (first["mse_c"] + second["mse_c"]) / 2, rtol=1e-12)
    assert np.allclose(two["mse_u"], (first["mse_u"] + second["mse_u"]) / 2, rtol=1e-12)


def test_the_tie_broken_indicator_separates_every_caption_and_orders_frames_within_one_at_random():
    from tadpol.rewards.pocket.evaluate import caption_indicator

    label = np.repeat(np.arange(5), 40)
    tied, broken = caption_indicator(label, 5), caption_indicator(label, 5, tie_noise=0.5, seed=1)
    assert set(np.unique(tied)) == {0.0, 1.0}
    for k in range(5):
        own, others = broken[label == k, k], broken[label != k, k]
        assert own.min() > others.max()          # every frame of the caption above every other frame
        assert len(np.unique(own)) == len(own)   # and no ties left among them
    assert np.array_equal(broken, caption_indicator(label, 5, tie_noise=0.5, seed=1))
    assert not np.array_equal(broken, caption_indicator(label, 5, tie_noise=0.5, seed=2))


def test_separation_is_the_share_of_own_and_other_frame_pairs_ordered_right():
    """Caption 0's frames score 0.3 and 0.5, the others' 0.3 and 0.1: of the four (own, other)
    pairs, (0.3, 0.3) is a tie (half), the other three are ordered right: 3.5 / 4."""
    from tadpol.rewards.pocket.evaluate import separation

    label = np.array([0, 1, 0, 1])
    assert separation(np.array([0.9, 0.2, 0.5, 0.1]), label, 0) == 1.0
    assert separation(np.array([0.3, 0.3, 0.5, 0.1]), label, 0) == pytest.approx(3.5 / 4)
    assert separation(np.array([0.1, 0.9, 0.2, 0.8]), label, 0) == 0.0
    assert np.isnan(separation(np.array([0.1, 0.2]), np.array([1, 1]), 0))  # no frame of caption 0


def test_separated_correlations_lift_the_captions_frames_and_keep_the_order_within_each_group():
    """The hind-legs reward of four hand-made frames ranks a standing frame (pitch 0.1) above the
    hind-legs frame (pitch 1.1). Lifted, the hind-legs frame ranks first and the other three keep
    their order (0.3 > 0.2 > 0.1 for pitches 0.1, 0.0, 0.3): reward ranks (3, 2, 4, 1) against
    pitch ranks (2, 1, 4, 3), centred (.5, -.5, 1.5, -1.5) and (-.5, -1.5, 1.5, .5): covariance
    -.25 + .75 + 2.25 - .75 = 2 over norms sqrt(5) and sqrt(5). Unlifted it ranks the hind-legs
    frame third: (4, 2, 3, 1) against (2, 1, 4, 3), centred (1.5, -.5, .5, -1.5): covariance
    -.75 + .75 + .75 - .75 = 0."""
    from tadpol.rewards.pocket.evaluate import measure_correlations, root_states, separated_correlations

    frames = _hand_made((DOG_STANDING, DOG_STANDING, DOG_HIND_LEGS, DOG_LYING), height=[0.40, 0.44, 0.70, 0.20],
                        angle=[0.1, 0.0, 1.1, 0.3], roll=[0.0] * 4)
    captions = list(RULES.captions)
    hind = captions.index(DOG_HIND_LEGS)
    rewards = np.zeros((4, len(captions)))
    rewards[:, hind] = [0.3, 0.2, 0.25, 0.1]
    rows = np.arange(4)
    pitch = [m for m in RULES.measures if m.name == "hind legs~pitch"]
    out = separated_correlations(rewards, frames.label[rows], root_states(frames, rows), captions, pitch)
    assert out["hind legs~pitch"] == pytest.approx(2 / 5)
    unlifted = measure_correlations(rewards, root_states(frames, rows), captions, pitch)
    assert unlifted["hind legs~pitch"] == pytest.approx(0.0, abs=1e-12)
    assert np.array_equal(rewards[:, hind], [0.3, 0.2, 0.25, 0.1])  # the rewards given are left as they were
