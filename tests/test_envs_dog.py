"""DeepMind Control's dog as a tadpol env: spaces, seeding, limits, frames, x metrics, bad input."""

from __future__ import annotations

# No top-level `import mujoco`: importing tadpol.envs first lets it choose a headless GL backend
# (MuJoCo fixes its backend when first imported).
import numpy as np
import pytest

from tadpol.envs.base import EnvOptions
from tadpol.envs.dog import DOG_CAMERAS, DOG_OPTION_KEYS, DOG_TASKS, make_dog
from tadpol.errors import TadpolError

OBS_SIZE, ACTION_SIZE, CONTROL_DT = 223, 38, 0.015


def _not_blank(frame: np.ndarray, min_std: float = 8.0) -> bool:
    return float(frame.astype(np.float64).std()) > min_std


def _lower_means(frame: np.ndarray) -> np.ndarray:
    """Mean R, G, B of the frame's lower third (the floor, under the default camera)."""
    return frame[2 * frame.shape[0] // 3 :].reshape(-1, 3).astype(np.float64).mean(0)


def _torso(env) -> int:
    return env.unwrapped.mj_model.body("torso").id


@pytest.mark.parametrize("task", DOG_TASKS)
def test_every_task_builds_seeds_steps_and_truncates(task):
    env = make_dog(task, EnvOptions(), time_limit=3)
    try:
        assert env.observation_space.shape == (OBS_SIZE,)
        assert env.observation_space.dtype == np.float32
        assert env.action_space.shape == (ACTION_SIZE,)
        assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)

        first, info = env.reset(seed=7)
        again, _ = env.reset(seed=7)
        other, _ = env.reset(seed=8)
        assert first.dtype == np.float32 and first.shape == (OBS_SIZE,)
        assert env.observation_space.contains(first)
        np.testing.assert_array_equal(first, again)
        assert not np.array_equal(first, other)
        assert info["x_position"] == 0.0 and info["x_velocity"] == 0.0

        env.action_space.seed(0)
        for t in range(3):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs)
            assert np.isfinite(reward) and 0.0 <= reward <= 1.0
            assert not terminated
            assert truncated == (t == 2)
        assert info["episode_length"] == 3
        assert {"episode_return_gt", "episode_distance", "episode_total_velocity"} <= set(info)
        with pytest.raises(TadpolError):
            env.step(env.action_space.sample())  # the episode ended: reset first
    finally:
        env.close()


def test_seed_matches_dm_control_and_construction_seed():
    from dm_control import suite

    env = make_dog("walk", EnvOptions(), seed=11)
    try:
        from_construction, _ = env.reset()
        from_reset, _ = env.reset(seed=11)
        np.testing.assert_array_equal(from_construction, from_reset)
        reference = suite.load("dog", "walk", task_kwargs={"random": 11}).reset().observation
        flat = np.concatenate([np.ravel(v) for v in reference.values()]).astype(np.float32)
        np.testing.assert_array_equal(from_reset, flat)
        # The documented per-key slices cover the vector in dm_control's order.
        slices = env.unwrapped.obs_slices
        assert list(slices) == list(reference)
        for key, part in slices.items():
            expected = np.ravel(reference[key]).astype(np.float32)
            np.testing.assert_array_equal(from_reset[part], expected)
    finally:
        env.close()


def test_action_repeat_doubles_dt_and_sums_rewards():
    once = make_dog("run", EnvOptions())
    twice = make_dog("run", EnvOptions(), action_repeat=2)
    try:
        assert once.unwrapped.dt == pytest.approx(CONTROL_DT)
        assert twice.unwrapped.dt == pytest.approx(2 * CONTROL_DT)
        assert once.unwrapped.time_limit == 1000 and twice.unwrapped.time_limit == 500
        obs1, _ = once.reset(seed=3)
        obs2, _ = twice.reset(seed=3)
        np.testing.assert_array_equal(obs1, obs2)
        rng = np.random.default_rng(0)
        for _ in range(4):
            action = rng.uniform(-1, 1, ACTION_SIZE).astype(np.float32)
            obs1, r_a, *_ = once.step(action)
            obs1, r_b, _, _, info1 = once.step(action)
            obs2, r2, _, _, info2 = twice.step(action)
            np.testing.assert_allclose(obs2, obs1, rtol=1e-6, atol=1e-6)
            assert r2 == pytest.approx(r_a + r_b)
            assert info2["x_position"] == pytest.approx(info1["x_position"])
    finally:
        once.close()
        twice.close()


def test_grass_frames_are_green_and_stock_frames_are_not():
    size = (48, 64)
    means = {}
    for floor in ("grass", "stock"):
        env = make_dog("run", EnvOptions(size=size, render=True, floor=floor))
        try:
            _, info = env.reset(seed=0)
            frames = [info["frame"]]
            _, _, _, _, info = env.step(np.zeros(ACTION_SIZE, np.float32))
            frames.append(info["frame"])
            for frame in frames:
                assert frame.dtype == np.uint8 and frame.shape == (*size, 3)
                assert _not_blank(frame)
            np.testing.assert_array_equal(env.render(), frames[-1])  # gymnasium's render()
            means[floor] = _lower_means(frames[0])
        finally:
            env.close()
    r, g, b = means["grass"]
    assert g > r + 20 and g > b + 20, means["grass"]
    r, g, b = means["stock"]
    assert not (g > r + 10 and g > b + 10), means["stock"]


def test_default_floor_is_grass_and_every_camera_renders():
    for camera in DOG_CAMERAS:
        env = make_dog("stand", EnvOptions(size=32, render=True, camera=camera))
        try:
            assert env.floor == "grass"
            assert env.camera == camera
            _, info = env.reset(seed=1)
            assert _not_blank(info["frame"]), camera
        finally:
            env.close()
    assert DOG_CAMERAS[0] == "y-axis"  # dm_control's camera 0, the side view that tracks the dog


def test_x_position_and_velocity_agree_with_mujoco_state():
    env = make_dog("run", EnvOptions())
    core = env.unwrapped
    data, torso = core.mj_data, _torso(env)
    try:
        _, info = env.reset(seed=2)
        x_prev = info["x_position"]
        rng = np.random.default_rng(1)
        velocities, sensor_means = [], []
        for _ in range(40):
            com0 = data.subtree_com[torso].copy()
            axis0 = data.xmat[torso].reshape(3, 3)[:, 0].copy()
            sensor0 = data.sensor("torso_linvel").data.copy() @ axis0
            _, _, _, _, info = env.step(rng.uniform(-1, 1, ACTION_SIZE))
            com1 = data.subtree_com[torso].copy()
            axis1 = data.xmat[torso].reshape(3, 3)[:, 0].copy()
            sensor1 = data.sensor("torso_linvel").data.copy() @ axis1
            # The odometer: COM displacement along the torso's forward axis, read from MuJoCo.
            step = (com1 - com0) @ (0.5 * (axis0 + axis1))
            assert info["x_position"] - x_prev == pytest.approx(step, abs=1e-9)
            assert info["x_position"] == core.x_position()
            assert info["x_velocity"] == pytest.approx((info["x_position"] - x_prev) / core.dt)
            np.testing.assert_allclose(info["com_position"], com1)
            # dm_control's forward velocity is the torso_linvel sensor on the torso's x axis.
            assert info["com_forward_velocity"] == pytest.approx(sensor1)
            velocities.append(info["x_velocity"])
            sensor_means.append(0.5 * (sensor0 + sensor1))
            x_prev = info["x_position"]
        # The finite difference tracks the velocity dm_control's run reward scores.
        gap = np.sqrt(np.mean(np.square(np.subtract(velocities, sensor_means))))
        assert gap < 0.2, gap
        assert np.std(velocities) > 0.05  # the dog does move under random actions
    finally:
        env.close()


def test_second_rendering_env_after_closing_one_is_not_blank():
    # The EGL pitfall: a renderer created after another one was closed drew black frames.
    first = make_dog("stand", EnvOptions(size=40, render=True))
    _, info = first.reset(seed=0)
    assert _not_blank(info["frame"])
    first.step(np.zeros(ACTION_SIZE))
    first.close()
    second = make_dog("stand", EnvOptions(size=40, render=True))
    try:
        _, info = second.reset(seed=0)
        assert _not_blank(info["frame"])
        _, _, _, _, info = second.step(np.zeros(ACTION_SIZE))
        assert _not_blank(info["frame"])
    finally:
        second.close()


@pytest.mark.parametrize(
    "call, needles",
    [
        (lambda: make_dog("fly", EnvOptions()), ["'fly'", "stand, walk, trot, run"]),
        (lambda: make_dog("run", EnvOptions(), action_repeat=0), ["action_repeat", ">= 1"]),
        (lambda: make_dog("run", EnvOptions(), time_limit=0), ["time_limit", ">= 1"]),
        (lambda: make_dog("run", EnvOptions(), action_repeat=1.5), ["action_repeat", ">= 1"]),
        (lambda: make_dog("run", EnvOptions(camera="top")), ["'top'", "y-axis, x-axis, side"]),
        (lambda: make_dog("run", EnvOptions(), repeat=2), ["'repeat'", *DOG_OPTION_KEYS]),
    ],
    ids=["task", "action_repeat", "time_limit", "fractional_repeat", "camera", "option"],
)
def test_bad_input_names_the_valid_choices(call, needles):
    with pytest.raises(TadpolError) as error:
        call()
    message = str(error.value)
    assert "\n" not in message
    for needle in needles:
        assert needle in message, message
    assert isinstance(error.value, ValueError)
