"""Text2Reward: a language model writes a dense reward function over the env's STATE; no vision.

The reward interface is frames-based; this family is the one exception, and the extension is small:

  * `RewardSpec.input_kind == "state"` (spec.STATE_FAMILIES) and the model's `needs == "state"`.
  * `model.score_states(states, episode_ids, steps) -> float32 [B]`, one state mapping per step,
    the state AFTER the step (the frames-based families' o_{t+1}). A state is what
    `read_state(env, info, action)` returns right after `obs, r, term, trunc, info = env.step(action)`:
    a dict of numpy arrays and floats with the fields of the env's description
    (descriptions.STATE_FIELDS). Relabelling keeps one such dict per step beside the frame (a few
    hundred bytes; the dog's is ~1.6 kB) and calls score_states instead of score.
  * `score(frames, ...)` (and the service, which only moves frames) refuses with one line: the
    function is cheap Python, so it runs in the caller's process, `build(spec)` in-process.
  * episode_ids / steps are checked like everyone's but unused: the functions are Markovian.

The function: `options.code_file` (`--reward-code FILE`), or the checked-in one for (env, prompt)
in generated/ (generated/index.json; `options.variant` picks among an (env, prompt)'s: the
default, or `oracle-like`, which restates the env's own reward); `options.env` names the state
description (from the command's --env, or the file's '# env:' header). Each file starts with a header saying how it was
produced ('# produced_by: llm' -- a model wrote it, see client.py -- or 'stand-in': written here
by hand in Text2Reward's format until an endpoint is configured); stand-ins carry
profiles.TEXT2REWARD_STAND_IN_NOTE on every output. The code runs in sandbox.py.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tadpol.errors import TadpolError
from tadpol.rewards.base import Backbone, Request, RewardModel
from tadpol.rewards.noise import as_keys
from tadpol.rewards.options import Text2RewardOptions, parse_options
from tadpol.rewards.spec import RewardSpec
from tadpol.rewards.text2reward.descriptions import (
    DESCRIPTIONS,
    ENV_KINDS,
    STATE_FIELDS,
    check_state,
    env_kind,
    read_state,
)
from tadpol.rewards.text2reward.sandbox import SandboxError, State, compile_reward

GENERATED = Path(__file__).parent / "generated"

__all__ = ["Text2RewardReward", "Text2RewardBackbone", "read_state", "read_header", "resolve_code",
           "checked_in_entry", "variant_note",
           "provenance", "generated_index", "DESCRIPTIONS", "ENV_KINDS", "STATE_FIELDS", "SandboxError"]


def generated_index() -> list[dict]:
    """The checked-in functions: [{'env', 'prompt', 'file', 'produced_by'}, ...]."""
    return json.loads((GENERATED / "index.json").read_text())


def read_header(text: str) -> dict:
    """The '# key: value' lines at the top of a reward-code file (env, prompt, produced_by)."""
    out = {}
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        key, sep, value = line[1:].strip().partition(":")
        if sep and key.strip() in ("env", "prompt", "produced_by"):
            out.setdefault(key.strip(), value.strip())
    return out


def resolve_code(spec: RewardSpec) -> tuple[Path, str]:
    """(code file, env kind) of a text2reward spec, or a one-line TadpolError saying what is missing."""
    options: Text2RewardOptions = parse_options("text2reward", spec.options)
    if options.code_file is not None:
        path = Path(os.path.expanduser(options.code_file))
        if not path.is_file():
            raise TadpolError(f"text2reward reward code {path} does not exist")
        declared = read_header(path.read_text(errors="replace")).get("env")
        kind = options.env or (env_kind(declared) if declared else None)
        if kind is None:
            raise TadpolError(f"text2reward reward code {path} names no env ('# env: NAME' header); "
                              "give the env (--env, or reward option env=NAME)")
        if declared and options.env and env_kind(declared) != options.env:
            raise TadpolError(f"text2reward reward code {path} is for {declared}, not {options.env}")
        return path, kind
    if options.env is None:
        raise TadpolError("text2reward needs the env whose state it scores (--env NAME or reward option env=NAME)")
    entry = checked_in_entry(options.env, spec.prompt, options.variant)
    if entry is not None:
        return GENERATED / entry["file"], options.env
    known = "; ".join(f"{e['env']}: {e['prompt']!r}" + (f" ({e['variant']})" if "variant" in e else "")
                      for e in generated_index())
    variant = "" if options.variant == "default" else f" (variant {options.variant})"
    raise TadpolError(f"no checked-in text2reward function for {options.env} and {spec.prompt!r}{variant} "
                      f"(have {known}); give one with --reward-code FILE, or write one with an endpoint "
                      "configured (python -m tadpol.rewards.text2reward.client)")


def checked_in_entry(env: str, prompt: str, variant: str = "default") -> dict | None:
    """The generated/index.json entry of the checked-in function for (env kind, prompt, variant)."""
    for entry in generated_index():
        if (entry["env"] == env and entry["prompt"].strip().lower() == prompt.strip().lower()
                and entry.get("variant", "default") == variant):
            return entry
    return None


def variant_note(spec: RewardSpec) -> str | None:
    """What a checked-in variant says of itself on every output ('oracle-like: restates the env's
    reward ...'), or None."""
    options: Text2RewardOptions = parse_options("text2reward", spec.options)
    if options.variant == "default" or options.env is None:
        return None
    entry = checked_in_entry(options.env, spec.prompt, options.variant)
    return entry.get("note") if entry is not None else None


def provenance(spec: RewardSpec) -> str:
    """'generated' (a language model wrote it) or 'stand-in' (by hand, or unknown)."""
    try:
        path, _ = resolve_code(spec)
        produced_by = read_header(path.read_text(errors="replace")).get("produced_by", "")
    except TadpolError:
        return "stand-in"
    return "generated" if produced_by.lower().startswith("llm") else "stand-in"


class Text2RewardReward(RewardModel):
    """A sandboxed generated reward function over the env state (see the module doc)."""

    needs = "state"

    def __init__(self, spec: RewardSpec, backbone: Text2RewardBackbone):
        super().__init__(spec, backbone)
        self.options: Text2RewardOptions = parse_options("text2reward", spec.options)
        self.code_file, self.env = resolve_code(spec)
        self.code = self.code_file.read_text()
        self.function = compile_reward(self.code, STATE_FIELDS[self.env], self.options.time_limit_s,
                                       filename=str(self.code_file))

    def score(self, frames, episode_ids, steps) -> np.ndarray:
        raise TadpolError(_FRAMES_REFUSAL)

    def score_states(self, states: Sequence, episode_ids, steps) -> np.ndarray:
        """Rewards float32 [B] for B per-step state mappings (see read_state)."""
        if isinstance(states, dict) or not isinstance(states, Sequence):
            raise TadpolError("text2reward states must be a sequence of per-step state mappings")
        as_keys(episode_ids, steps, batch=len(states))
        if not len(states):
            raise TadpolError("got no states; give at least one")
        out = np.empty(len(states), np.float32)
        for i, state in enumerate(states):
            out[i] = self.function(State(check_state(state, self.env, i)))
        return out

    def finish(self, raw):  # never reached: check() refuses frames
        raise TadpolError(_FRAMES_REFUSAL)


_FRAMES_REFUSAL = ("the text2reward reward scores the env state, not frames: call "
                   "score_states(states, episode_ids, steps) in-process with one state per step "
                   "(tadpol.rewards.text2reward.read_state(env, info, action))")


class Text2RewardBackbone(Backbone):
    """No weights: the reward models hold their own sandboxed functions."""

    def __init__(self, max_batch: int = 4096):
        super().__init__(("text2reward",), max_batch)

    def make(self, spec: RewardSpec) -> Text2RewardReward:
        return Text2RewardReward(spec, self)

    def check(self, model, frames, episode_ids, steps) -> Request:
        raise TadpolError(_FRAMES_REFUSAL)

    def forward(self, requests: Sequence[Request]) -> list:
        raise TadpolError(_FRAMES_REFUSAL)
