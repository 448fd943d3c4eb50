"""The agents are one interface, registered once: every registered agent has the interface's
parts, and the CLI's and the study's agent and preset choices are the registry's. Fast: no Ray
starts (nothing here builds an Algorithm)."""

from __future__ import annotations

import inspect

import pytest

from tadpol.agents.base import Agent, SpeedBenchmark
from tadpol.agents.registry import AGENT_NAMES, AGENTS, agent_named
from tadpol.errors import TadpolError

METHODS = ("preset", "hyperparameters", "settings", "budget_problem", "check_run_options",
           "prepare_process", "build", "env_steps", "iteration_row", "evaluate", "summary_extras",
           "report_line", "check_video_options", "video", "policy", "speed_benchmark",
           "sampling_runners")


@pytest.mark.parametrize("name", list(AGENTS))
def test_every_registered_agent_has_the_interfaces_parts(name):
    agent = AGENTS[name]
    assert isinstance(agent, Agent) and agent.name == name and agent_named(name) is agent
    assert not inspect.isabstract(type(agent))
    for part in ("label", "description", "default_preset", "progress_label"):
        assert isinstance(getattr(agent, part), str) and getattr(agent, part), part
    for method in METHODS:
        assert callable(getattr(agent, method)), method
    presets = agent.presets
    assert presets and agent.default_preset in presets and tuple(presets) == agent.preset_names
    for preset_name, hp in presets.items():
        # Every preset is one hyperparameter dataclass that round-trips through config.json's dict.
        assert type(hp).from_dict(hp.to_dict()) == hp, preset_name
    settings = agent.settings(env="hopper", reward="gt", prompt=None, steps=5000)
    assert (settings.agent, settings.preset) == (name, agent.default_preset)
    assert settings.hyperparameters == presets[agent.default_preset].to_dict()
    assert settings.hp == presets[agent.default_preset]
    assert isinstance(agent.speed_benchmark(settings), SpeedBenchmark)
    assert agent.sampling_runners(settings) >= 1


def test_ppo_is_rpo_with_alpha_zero():
    rpo, ppo = agent_named("rpo"), agent_named("ppo")
    assert rpo.presets["cleanrl"].rpo_alpha == 0.5 and ppo.presets["cleanrl"].rpo_alpha == 0.0
    assert rpo.presets["cleanrl"].replace(rpo_alpha=0.0) == ppo.presets["cleanrl"]
    assert ppo.settings(env="hopper", reward="gt", prompt=None, steps=10).hp.rpo_alpha == 0.0


def test_an_unknown_agent_is_one_line_listing_the_registry():
    with pytest.raises(TadpolError) as error:
        agent_named("nope")
    message = str(error.value)
    assert "\n" not in message and "unknown agent 'nope'" in message
    assert all(name in message for name in AGENT_NAMES)


def test_options_an_agent_lacks_are_refused_in_one_line():
    rpo, tdmpc = agent_named("rpo"), agent_named("tdmpc")
    with pytest.raises(TadpolError, match="CPU only"):
        rpo.check_run_options(gpu=True)
    with pytest.raises(TadpolError, match="no video"):
        rpo.check_run_options(video_frames=10)
    tdmpc.check_run_options(gpu=True, video_frames=10)
    with pytest.raises(TadpolError, match="--with-reward.*TD-MPC run"):
        tdmpc.check_video_options("runs/x", with_reward=True)
    rpo.check_video_options("runs/x", with_reward=True)


def test_the_sweeps_agents_and_tdmpc_presets_are_the_registrys(tmp_path):
    from study import sweep

    assert tuple(sweep.AGENTS) == AGENT_NAMES
    path = tmp_path / "nope.yaml"
    path.write_text("name: nope\ntable: table1\nagent: nope\nenvs: [hopper]\n"
                    "methods:\n  - {label: Environment Reward, reward: gt}\n")
    with pytest.raises(sweep.SweepError) as error:
        sweep.load_sweep(path)
    message = str(error.value)
    assert "\n" not in message and "agent" in message and all(name in message for name in AGENT_NAMES)

    # A profile's TD-MPC preset must be one of the registry's TD-MPC presets, and each of them is taken.
    tdmpc_presets = agent_named("tdmpc").preset_names
    base = "local:\n  description: x\n  reward_profile: local\n  frame_size: 64\n  steps: 100\n  seeds: [0]\n"
    for name in tdmpc_presets:
        profiles = tmp_path / f"profiles-{name}.yaml"
        profiles.write_text(base + f"  tdmpc_preset: {name}\n")
        assert sweep.load_profiles(profiles)["local"].tdmpc_preset == name
    profiles = tmp_path / "profiles-bad.yaml"
    profiles.write_text(base + "  tdmpc_preset: cleanrl\n")
    with pytest.raises(sweep.SweepError) as error:
        sweep.load_profiles(profiles)
    assert all(name in str(error.value) for name in tdmpc_presets)


def test_a_profile_names_presets_and_budgets_per_agent():
    from study.sweep import profile_named

    profile = profile_named("local")
    assert profile.preset_for("tdmpc") == profile.tdmpc_preset
    assert profile.preset_for("rpo") is None and profile.steps_for("rpo") == profile.steps
    assert profile.steps_for("tdmpc") == (profile.tdmpc_steps or profile.steps)



def test_the_cli_asks_the_registry(tmp_path, refused):
    base = ["train", "--env", "hopper", "--reward", "gt", "--steps", "10", "--out", str(tmp_path / "r")]
    refused([*base, "--agent", "nope"], "unknown agent 'nope'", *AGENT_NAMES)
    # --preset and --hp are the chosen agent's: TD-MPC takes none of RPO's, and the reverse.
    refused([*base, "--agent", "tdmpc", "--preset", "cleanrl"], "unknown TD-MPC preset 'cleanrl'",
           *agent_named("tdmpc").preset_names)
    refused([*base, "--agent", "rpo", "--preset", "small"], "unknown preset 'small'", "cleanrl")
    refused([*base, "--agent", "tdmpc", "--hp", "rpo_alpha=0.1"], "--hp 'rpo_alpha=0.1'")
    refused([*base, "--agent", "ppo", "--hp", "horizon=3"], "--hp 'horizon=3'")
    assert not (tmp_path / "r").exists()


def test_the_cli_resolves_each_agents_settings_through_it(tmp_path):
    from tadpol.agents.commands import settings_from_args
    from tadpol.cli import build_parser

    for name, agent in AGENTS.items():
        args = build_parser().parse_args(["train", "--agent", name, "--env", "hopper", "--reward", "gt",
                                          "--steps", "5000", "--env-option", "version=v4",
                                          "--out", str(tmp_path / name)])
        settings = settings_from_args(args)
        assert (settings.agent, settings.preset) == (name, agent.default_preset)
        assert settings.env_options["version"] == "v4"
        assert settings == agent.settings(env="hopper", reward="gt", prompt=None, steps=5000,
                                          render={"size": "64", "quality": "fast"},
                                          env_options={"version": "v4"})
