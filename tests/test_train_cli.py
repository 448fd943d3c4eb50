"""`tadpol train` / `tadpol video` refuse bad input in one line, exit 2, and touch nothing.

No Ray cluster starts here: every refusal happens before the first Ray call."""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.slow  # starts Ray, trains or runs the CLI end to end: `make test`, not `make check`


def _train(out, *extra):
    return ["train", "--env", "hopper", "--reward", "gt", "--steps", "1000", "--out", str(out), *extra]


def _snapshot(folder):
    return {p.relative_to(folder): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def old_run(tmp_path):
    """A folder holding a run (config.json written the way train() writes it, plus results)."""
    from tadpol.agents.train import RunSettings, write_config

    run = tmp_path / "old"
    run.mkdir()
    write_config(run, RunSettings.create(env="hopper", reward="gt", prompt=None, steps=1000,
                                         render={"size": "64", "quality": "fast"}))
    (run / "metrics.jsonl").write_text('{"iteration": 1, "env_steps": 2048}\n')
    (run / "checkpoints").mkdir()
    (run / "checkpoints" / "latest").write_text("step_0000002048\n")
    return run



@pytest.mark.parametrize("argv, needles", [
    (["train", "--env", "moon-walker", "--reward", "gt", "--steps", "10"], ["unknown env 'moon-walker'", "hopper"]),
    (["train", "--env", "hopper", "--reward", "vibes", "--prompt", "x", "--steps", "10"],
     ["unknown reward 'vibes'", "gt"]),
    (["train", "--env", "hopper", "--reward", "gt", "--steps", "0"], ["--steps must be a positive"]),
    (["train", "--env", "hopper", "--reward", "gt", "--steps", "-5"], ["--steps must be a positive"]),
    (["train", "--env", "hopper", "--reward", "stub", "--steps", "10"], ["--prompt is required"]),
    (["train", "--env", "hopper", "--reward", "tadpol", "--prompt", "  ", "--steps", "10"], ["--prompt is required"]),
    (["train", "--env", "hopper", "--reward", "gt", "--steps", "10", "--agent", "sac"], ["unknown agent 'sac'"]),
    (["train", "--env", "hopper", "--reward", "gt", "--steps", "10", "--preset", "fast"], ["unknown preset 'fast'"]),
    (["train", "--env", "hopper", "--reward", "gt", "--steps", "10", "--hp", "alpha=1"], ["--hp 'alpha=1'"]),
    (["train", "--env", "hopper", "--reward", "stub", "--prompt", "x", "--steps", "10", "--noise-level", "0"],
     ["noise level 0"]),
    (["train", "--env", "hopper", "--reward", "gt", "--steps", "10", "--velocity-weight", "-1"], ["velocity_weight"]),
    (["train", "--env", "hopper", "--reward", "gt", "--steps", "10", "--env-option", "gravity=2"],
     ["unknown option 'gravity'"]),
    (["train", "--env", "hopper", "--reward", "none", "--steps", "10"], ["velocity bonus alone", "--velocity-weight"]),
    (["train", "--env", "hopper", "--reward", "constant", "--steps", "10", "--variance-c1", "0.5"],
     ["'constant' reward scores every step alike", "--variance-c1"]),
    (["train", "--env", "hopper", "--reward", "tadpol", "--prompt", "x", "--steps", "10", "--reward-preset", "sd"],
     ["unknown reward preset 'sd'", "paper, authors"]),
    (["train", "--env", "hopper", "--reward", "constant", "--steps", "10", "--reward-preset", "authors"],
     ["--reward-preset names a TADPol reward's form", "'constant'"]),
    (["train", "--env", "hopper", "--reward", "clip", "--prompt", "x", "--steps", "10", "--reward-preset", "paper"],
     ["reward preset 'paper' is a TADPol preset"]),
    (["train", "--env", "hopper", "--reward", "tadpol", "--prompt", "x", "--steps", "10", "--reward-preset", "authors",
      "--noise-level-range", "400", "300"], ["noise level range [400, 300) is empty"]),
    (["train", "--env", "hopper", "--reward", "tadpol", "--model", "pocket", "--prompt", "hopping forward",
      "--camera", "track", "--steps", "10"], ["trained on frames from camera 'raised'"]),
])
def test_bad_arguments_are_one_line_and_create_nothing(tmp_path, refused, argv, needles):
    out = tmp_path / "new-run"
    refused(argv + ["--out", str(out)], *needles)
    assert not out.exists()


def test_an_out_folder_with_another_run_is_refused_untouched(old_run, refused):
    before = _snapshot(old_run)
    refused(_train(old_run), "holds another run", "--resume")
    assert _snapshot(old_run) == before


def test_resume_must_match_the_run_and_needs_a_checkpoint(old_run, tmp_path, refused):
    before = _snapshot(old_run)
    refused(_train(old_run, "--resume", "--seed", "7"), "seed")
    refused(["train", "--env", "walker2d", "--reward", "gt", "--steps", "1000", "--out",
                    str(old_run), "--resume"], "env")
    # Same run, but the checkpoint `latest` names is not there.
    refused(_train(old_run, "--resume"), "no checkpoint")
    assert _snapshot(old_run) == before
    refused(_train(tmp_path / "nothing-here", "--resume"), "nothing to resume")
    assert not (tmp_path / "nothing-here").exists()


def test_a_folder_of_other_files_is_refused_untouched(tmp_path, refused):
    other = tmp_path / "photos"
    other.mkdir()
    (other / "cat.png").write_bytes(b"not really")
    refused(_train(other), "not empty")
    assert [p.name for p in other.iterdir()] == ["cat.png"]


def test_video_refuses_what_it_cannot_render(tmp_path, old_run, refused):
    refused(["video", str(tmp_path), "--out", str(tmp_path / "v.mp4")], "not a tadpol run folder")
    refused(["video", str(old_run), "--out", str(tmp_path / "v.mp4")], "no checkpoint")
    refused(["video", str(old_run), "--out", str(tmp_path / "v.avi")], ".mp4 or .gif")
    refused(["video", str(old_run), "--out", str(tmp_path / "v.mp4"), "--steps", "0"], "--steps")
    assert not list(tmp_path.glob("v.*"))


def test_config_json_of_a_run_is_complete(old_run):
    config = json.loads((old_run / "config.json").read_text())
    hp = config["settings"]["hyperparameters"]
    assert hp["learning_rate"] == 3e-4 and hp["rpo_alpha"] == 0.5 and hp["rollout_steps"] == 2048
    assert config["settings"]["env_options"]["render"] is False  # gt runs render nothing
    assert config["note"] is None


@pytest.mark.parametrize("extra, expected", [
    # The paper's TADPol: one level, per-episode noise, the raw reward.
    (["--reward-preset", "paper"], dict(noise_level=450, noise_level_range=None, schedule="per-episode",
                                        contrastive=False, options={})),
    # The authors' released code.
    (["--reward-preset", "authors"], dict(noise_level=450, noise_level_range=(400, 500), schedule="per-frame",
                                          contrastive=True, options={"contrastive_form": "authors"})),
    # Flags given beside a preset override its fields; a fixed level replaces its range.
    (["--reward-preset", "authors", "--noise-level", "300", "--schedule", "per-episode",
      "--reward-option", "contrastive_scale=50"],
     dict(noise_level=300, noise_level_range=None, schedule="per-episode", contrastive=True,
          options={"contrastive_form": "authors", "contrastive_scale": 50})),
    # A range alone reports its middle level.
    (["--noise-level-range", "100", "200"], dict(noise_level=150, noise_level_range=(100, 200),
                                                 schedule="per-episode", contrastive=False, options={})),
])
def test_reward_presets_set_the_spec_and_flags_override_them(tmp_path, extra, expected):
    from tadpol.agents.commands import settings_from_args
    from tadpol.cli import build_parser

    args = build_parser().parse_args(["train", "--env", "hopper", "--reward", "tadpol", "--prompt", "a hopper",
                                      "--steps", "100", "--out", str(tmp_path / "run"), *extra])
    spec = settings_from_args(args).spec
    got = {k: getattr(spec, k) for k in expected}
    got["options"] = dict(spec.options)
    assert got == expected


def test_reward_constant_settings_render_nothing_and_keep_other_kinds_identity():
    from tadpol.agents.train import RunSettings

    constant = RunSettings.create(env="hopper", reward="constant", prompt="ignored", steps=1000)
    assert constant.prompt is None and constant.spec is None and constant.env_options["render"] is False
    # The identity of a run written before the constant kind and the range existed is unchanged:
    # a text run's reward spec holds exactly the fields it held then.
    from tadpol.rewards import RewardSpec

    text = RunSettings.create(env="hopper", reward="stub", prompt="a hopper", steps=1000,
                              reward_spec=RewardSpec("stub", "a hopper"))
    assert sorted(text.identity()["reward_spec"]) == sorted(
        ["family", "prompt", "model", "noise_level", "schedule", "kappa", "resolution", "dtype", "device",
         "seed", "contrastive", "profile", "options"])


def test_tdmpc_takes_the_env_options_it_is_given(tmp_path):
    from tadpol.agents.commands import settings_from_args
    from tadpol.cli import build_parser

    args = build_parser().parse_args(["train", "--agent", "tdmpc", "--env", "hopper", "--reward", "gt",
                                      "--steps", "5000", "--env-option", "version=v4",
                                      "--env-option", "max_episode_steps=300", "--out", str(tmp_path / "run")])
    options = settings_from_args(args).env_options
    assert options["version"] == "v4" and int(options["max_episode_steps"]) == 300


def test_video_refuses_with_reward_for_a_tdmpc_run(tmp_path, refused):
    from tadpol.agents.tdmpc.train import tdmpc_settings
    from tadpol.agents.train import write_config

    run = tmp_path / "tdmpc"
    run.mkdir()
    write_config(run, tdmpc_settings(env="hopper", reward="gt", prompt=None, steps=5000))
    (run / "checkpoints").mkdir()
    before = _snapshot(run)
    refused(["video", str(run), "--out", str(tmp_path / "v.mp4"), "--with-reward"],
           "--with-reward", "TD-MPC run")
    assert _snapshot(run) == before and not list(tmp_path.glob("v.*"))


@pytest.mark.parametrize("raised, status, line", [
    (FileExistsError("results/x.md exists"), 2, "study: error: results/x.md exists"),
    (KeyboardInterrupt(), 130, "study: interrupted; run again"),
])
def test_both_command_lines_end_a_user_error_or_ctrl_c_in_one_line(capsys, raised, status, line):
    from tadpol.errors import exit_status

    def body():
        raise raised

    assert exit_status(body, "study", interrupted="interrupted; run again") == status
    assert capsys.readouterr().err == line + "\n"
    assert exit_status(lambda: None, "study") == 0 and exit_status(lambda: 3, "study") == 3
