"""The env contract on the Gymnasium tasks, and the registry (dog tasks: test_envs_dog.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import tadpol.envs as tenvs
from tadpol.errors import TadpolError

GYM_ENVS = ("hopper", "walker2d", "inverted-double-pendulum")


def _green_dominant(region: np.ndarray) -> bool:
    r, g, b = region.reshape(-1, 3).astype(float).mean(0)
    return g > 1.25 * r and g > 1.25 * b


@pytest.mark.parametrize("name", GYM_ENVS)
def test_builds_resets_steps_and_renders(name):
    env = tenvs.make(name, size=(48, 80), render=True)
    obs_a, info = env.reset(seed=3)
    assert obs_a.dtype == np.float64 or obs_a.dtype == np.float32
    assert env.observation_space.contains(obs_a.astype(env.observation_space.dtype))
    frame = info["frame"]
    assert frame.shape == (48, 80, 3) and frame.dtype == np.uint8
    assert frame.std() > 5.0, "blank frame"
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert info["frame"].shape == (48, 80, 3)
        assert info["gt_reward"] == reward
        if terminated or truncated:
            break
    obs_b, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs_a, obs_b)
    obs_c, _ = env.reset(seed=4)
    assert not np.array_equal(obs_a, obs_c)
    env.close()


def test_rendering_does_not_change_dynamics():
    """The frame is a pure view: with and without rendering the same actions give the same obs."""
    runs = []
    for render in (False, True):
        env = tenvs.make("hopper", render=render)
        obs, _ = env.reset(seed=0)
        rng = np.random.default_rng(0)
        trace = [obs]
        for _ in range(10):
            obs, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape))
            trace.append(obs)
        runs.append(np.array(trace))
        env.close()
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("name", ["hopper", "walker2d"])
def test_x_position_and_velocity_agree_with_mujoco(name):
    env = tenvs.make(name)
    physics_data = env.unwrapped.data
    _, info = env.reset(seed=0)
    assert info["x_position"] == pytest.approx(physics_data.qpos[0])
    x_prev = float(physics_data.qpos[0])
    dt = env.unwrapped.model.opt.timestep * env.unwrapped.frame_skip
    for _ in range(20):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        x_now = float(physics_data.qpos[0])
        assert info["x_position"] == pytest.approx(x_now)
        assert info["x_velocity"] == pytest.approx((x_now - x_prev) / dt)
        x_prev = x_now
        if terminated or truncated:
            break


def test_episode_metrics_on_the_last_step():
    env = tenvs.make("hopper", max_episode_steps=30, gym_kwargs={"terminate_when_unhealthy": False})
    _, info = env.reset(seed=1)
    x0 = info["x_position"]
    total_velocity, speed_sum, gt_return, steps = 0.0, 0.0, 0.0, 0
    # Random actions jerk the hopper back and forth: v_x changes sign within the episode.
    actions = np.random.default_rng(0).uniform(-1, 1, size=(30, 3))
    while True:
        _, reward, terminated, truncated, info = env.step(actions[steps])
        total_velocity += info["x_velocity"]
        speed_sum += abs(info["x_velocity"])
        gt_return += reward
        steps += 1
        if terminated or truncated:
            break
        assert "episode_distance" not in info
    assert truncated and steps == 30
    assert info["episode_length"] == steps
    assert info["episode_return_gt"] == pytest.approx(gt_return)
    assert info["episode_distance"] == pytest.approx(abs(info["x_position"] - x0))
    assert info["episode_total_velocity"] == pytest.approx(total_velocity)
    # The signed sum is the displacement / dt exactly; the sum of speeds is more once v_x turns.
    assert info["episode_total_velocity"] == pytest.approx(info["episode_displacement"] / env.physics.dt)
    assert info["episode_speed_sum"] == pytest.approx(speed_sum)
    assert info["episode_speed_sum"] > abs(info["episode_total_velocity"]) + 1e-3


@pytest.mark.parametrize("name", GYM_ENVS)
def test_grass_floor_is_green_and_stock_is_not(name):
    """The floor fills the lower part of the default view; grass makes it green."""
    frames = {}
    for floor in ("stock", "grass"):
        env = tenvs.make(name, size=64, render=True, floor=floor)
        _, info = env.reset(seed=0)
        frames[floor] = info["frame"]
        env.close()
    bottom = slice(56, 64)
    assert _green_dominant(frames["grass"][bottom])
    assert not _green_dominant(frames["stock"][bottom])


def test_grass_does_not_touch_the_agent():
    env_stock = tenvs.make("walker2d", floor="stock")
    env_grass = tenvs.make("walker2d", floor="grass")
    m_stock, m_grass = env_stock.unwrapped.model, env_grass.unwrapped.model
    floor = m_stock.geom("floor").id
    others = [g for g in range(m_stock.ngeom) if g != floor]
    np.testing.assert_array_equal(m_stock.geom_rgba[others], m_grass.geom_rgba[others])
    np.testing.assert_array_equal(m_stock.body_mass, m_grass.body_mass)
    np.testing.assert_array_equal(m_stock.geom_size, m_grass.geom_size)


def test_second_env_after_closing_the_first_still_renders():
    """The EGL pitfall from the notes: a renderer created after another was closed went black."""
    first = tenvs.make("hopper", size=32, render=True)
    first.reset(seed=0)
    first.close()
    second = tenvs.make("walker2d", size=32, render=True)
    _, info = second.reset(seed=0)
    assert info["frame"].std() > 5.0
    second.close()


@pytest.mark.parametrize("quality", ["fast", "smooth", "full"])
def test_every_quality_renders(quality):
    env = tenvs.make("hopper", size=32, render=True, quality=quality)
    _, info = env.reset(seed=0)
    assert info["frame"].std() > 5.0
    env.close()


def test_cameras():
    env = tenvs.make("hopper", size=32, render=True, camera="side")
    _, info = env.reset(seed=0)
    assert info["frame"].std() > 5.0
    assert env.camera_names[0] == "track"
    env.close()


def test_every_walker_view_renders_its_own_picture():
    frames = {}
    for camera in ("track", "side", "raised", "near"):
        env = tenvs.make("walker2d", size=32, render=True, camera=camera)
        _, info = env.reset(seed=0)
        frames[camera] = info["frame"].astype(np.int16)
        env.close()
        assert frames[camera].std() > 5.0, camera
    names = list(frames)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert np.abs(frames[a] - frames[b]).mean() > 2.0, (a, b)


def test_v4_is_selectable():
    env = tenvs.make("walker2d", version="v4")
    assert env.spec.id == "Walker2d-v4"
    assert env.unwrapped.spec.id == "Walker2d-v4"


@pytest.mark.parametrize(
    "options, message",
    [
        ({"size": 0}, "positive"),
        ({"size": -5}, "positive"),
        ({"size": "axb"}, "HxW"),
        ({"camera": "nope"}, "choose one of: track, side"),
        ({"floor": "mud"}, "choose one of: stock, grass"),
        ({"quality": "ultra"}, "fast, smooth, full"),
        ({"version": "v9"}, "v5, v4"),
        ({"colour": "red"}, "valid options"),
    ],
)
def test_bad_options_raise_value_error(options, message):
    with pytest.raises(ValueError, match=message):
        tenvs.make("hopper", **options)


def test_unknown_env_lists_choices():
    with pytest.raises(TadpolError, match="unknown env 'hoper'; choose one of: hopper"):
        tenvs.make("hoper")


def test_gymnasium_and_rllib_registration():
    env = gym.make("tadpol/walker2d", size=16, render=True)
    _, info = env.reset(seed=0)
    assert info["frame"].shape == (16, 16, 3)
    env.close()

    from ray.tune.registry import ENV_CREATOR, _global_registry

    tenvs.register_rllib()
    creator = _global_registry.get(ENV_CREATOR, "tadpol/inverted-double-pendulum")
    env = creator({"size": 16, "render": True})
    _, info = env.reset(seed=0)
    assert info["frame"].shape == (16, 16, 3)
    env.close()
