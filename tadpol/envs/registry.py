"""One registry of env names: `make(name, **options)` and the same names for RLlib and Tune."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym

from tadpol.envs.base import TadpolEnv, split_options
from tadpol.errors import choices_error


@dataclass(frozen=True)
class EnvEntry:
    name: str
    suite: str  # 'gymnasium' or 'dm_control'
    description: str
    # options dict -> env; the family module splits common EnvOptions from its own keys.
    build: Callable[[dict], TadpolEnv]


def _gym_entry(name: str, description: str) -> EnvEntry:
    def build(options: dict) -> TadpolEnv:
        from tadpol.envs.gym_mujoco import GYM_OPTION_KEYS, make_gym

        common, own = split_options(name, options, GYM_OPTION_KEYS)
        return make_gym(name, common, **own)

    return EnvEntry(name, "gymnasium", description, build)


def _dog_entry(task: str, description: str) -> EnvEntry:
    name = f"dog-{task}"

    def build(options: dict) -> TadpolEnv:
        # dm_control is imported only when a dog env is built: it is slow to import.
        from tadpol.envs.dog import DOG_OPTION_KEYS, make_dog

        common, own = split_options(name, options, DOG_OPTION_KEYS)
        return make_dog(task, common, **own)

    return EnvEntry(name, "dm_control", description, build)


ENVS: dict[str, EnvEntry] = {
    e.name: e
    for e in (
        _gym_entry("hopper", "Gymnasium Hopper (v5; v4 with version='v4'): one-legged hopping"),
        _gym_entry("walker2d", "Gymnasium Walker2d (v5; v4 with version='v4'): bipedal walking"),
        _gym_entry("inverted-double-pendulum",
                   "Gymnasium InvertedDoublePendulum (v5; v4 with version='v4'): balancing"),
        _dog_entry("stand", "DeepMind Control dog, stand task, grass floor"),
        _dog_entry("walk", "DeepMind Control dog, walk task (1-2 m/s), grass floor"),
        _dog_entry("trot", "DeepMind Control dog, trot task, grass floor"),
        _dog_entry("run", "DeepMind Control dog, run task (9-18 m/s), grass floor"),
    )
}

ENV_NAMES = tuple(ENVS)


def entry(name: str) -> EnvEntry:
    if name not in ENVS:
        raise choices_error("env", name, ENV_NAMES)
    return ENVS[name]


def make(name: str, **options) -> TadpolEnv:
    """Build env `name` with the common options (size, camera, floor, render, quality) and the
    env family's own (version for the Gym tasks; action_repeat, time_limit for the dog)."""
    return entry(name).build(options)


def _env_creator(name: str):
    def create(env_config=None):
        return make(name, **dict(env_config or {}))

    return create


def register_gymnasium() -> None:
    """`gymnasium.make("tadpol/hopper", size=64, ...)` for code that speaks gymnasium ids."""
    for name in ENV_NAMES:
        env_id = f"tadpol/{name}"
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=_env_creator_kwargs(name), disable_env_checker=True)


def _env_creator_kwargs(name: str):
    def create(**options):
        return make(name, **options)

    return create


def register_rllib() -> None:
    """Register every name with Ray Tune, so `config.environment("tadpol/hopper",
    env_config={...})` works in RLlib and in Tune trials (on every worker that imports this)."""
    from ray.tune.registry import register_env

    for name in ENV_NAMES:
        register_env(f"tadpol/{name}", _env_creator(name))
