"""Flags made from dataclass fields: each default and its explanation exist once, in the dataclass,
and `tadpol train --help` lists every field of every agent's preset."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from tadpol.fields import add_field_flag, describe_fields, field_docs


@dataclasses.dataclass(frozen=True)
class Example:
    steps: int = 10
    """how many steps"""
    rate: float = 0.5
    """a rate,
    over two lines"""
    verbose: bool = False
    untold: str = "x"  # a comment is no docstring


def test_field_docs_reads_the_string_under_each_field():
    assert field_docs(Example) == {"steps": "how many steps", "rate": "a rate, over two lines"}


def test_a_field_flag_takes_its_type_default_and_help_from_the_field():
    parser = argparse.ArgumentParser()
    add_field_flag(parser, Example, "steps")
    add_field_flag(parser, Example, "rate", "--the-rate")
    add_field_flag(parser, Example, "verbose")
    args = parser.parse_args([])
    assert (args.steps, args.rate, args.verbose) == (10, 0.5, False)
    args = parser.parse_args(["--steps", "3", "--the-rate", "0.25", "--verbose"])
    assert (args.steps, args.rate, args.verbose) == (3, 0.25, True)
    assert "how many steps (default 10)" in parser.format_help()
    with pytest.raises(SystemExit):
        parser.parse_args(["--steps", "many"])


def test_describe_fields_names_each_field_its_type_value_and_doc():
    assert describe_fields(Example(steps=4)) == [
        "steps (int, 4): how many steps", "rate (float, 0.5): a rate, over two lines",
        "verbose (bool, False)", "untold (str, 'x')"]


def test_train_help_lists_every_preset_field_and_the_run_settings_defaults():
    from tadpol.agents.registry import AGENTS
    from tadpol.agents.train import RunSettings
    from tadpol.cli import build_parser
    from tadpol.rewards.shaping import ShapingSpec

    parser = build_parser()
    train = next(a for a in parser._subparsers._group_actions[0].choices.items() if a[0] == "train")[1]
    text = train.format_help()
    for agent in AGENTS.values():
        preset = agent.preset(agent.default_preset)
        docs = field_docs(type(preset))
        for field in dataclasses.fields(preset):
            line = f"{field.name} ({field.type}, {getattr(preset, field.name)!r})"
            assert line in text, line
            assert docs.get(field.name), f"{type(preset).__name__}.{field.name} has no docstring"
    # The flags' defaults are the dataclasses' own.
    args = train.parse_args(["--env", "hopper", "--steps", "1", "--out", "x"])
    for name in ("eval_every", "eval_episodes", "checkpoint_every"):
        assert getattr(args, name) == getattr(RunSettings(env="e", reward="gt", prompt=None, steps=1), name)
    assert all(getattr(args, f.name) == f.default for f in dataclasses.fields(ShapingSpec))


def test_every_reward_spec_field_has_a_docstring_and_its_flag_shows_it():
    from tadpol.cli import build_parser
    from tadpol.rewards.spec import RewardSpec

    docs = field_docs(RewardSpec)
    assert set(docs) == {f.name for f in dataclasses.fields(RewardSpec)}
    parser = build_parser()
    subcommands = parser._subparsers._group_actions[0].choices
    for command in ("score", "train"):
        actions = {a.dest: a for a in subcommands[command]._actions}
        # family and prompt have flags of their own (--reward, --prompt); options come as
        # --reward-option KEY=VALUE; seed from the command's --seed.
        for name in set(docs) - {"family", "prompt", "options", "seed"}:
            assert actions[name].help.startswith(docs[name]), (command, name)
        args = subcommands[command].parse_args(
            ["--out", "x"] + (["--env", "hopper", "--steps", "1"] if command == "train" else []))
        for name in ("profile", "model", "kappa", "resolution", "dtype", "device"):
            assert getattr(args, name) == getattr(RewardSpec(family="stub", prompt="p"), name), name
