"""Sweep files and profiles: YAML validated on load, expanded into trials.

A sweep file (sweeps/<name>.yaml) names one table or ablation of the paper:

    name: table1                      # the Tune experiment (and results) name
    title: ...                        # one line for the table's heading
    table: table1                     # the layout study.tables uses
    agent: rpo                        # an agent of tadpol.agents.registry: rpo | ppo | tdmpc
    envs: [hopper, walker2d]
    methods:                          # one column each: a label and its reward options
      - {label: Environment Reward, reward: gt}
      - {label: TADPol, reward: tadpol, noise_level: 450}
    prompts:                          # per env (text rewards only); a list sweeps prompts
      hopper: [a one-legged stick figure jumping forward over a grid floor]
    profiles:                         # budget and seeds per profile (defaults in profiles.yaml)
      local: {steps: 20000, seeds: [0]}
      paper: {steps: 1000000, seeds: [1, 2, 3]}
                                      # eval_every / eval_episodes may be set here too
    hyperparameters: {rollout_steps: 512}   # the agent's preset fields this sweep changes
    video_frames: 500                 # TD-MPC: each trial films its final policy (video.mp4)

The grid is envs x methods x prompts(env) x seeds. Three rewards are no text reward and ignore
prompts (tadpol.rewards.kinds): `gt` (the env's own), `none` (the shaping terms alone, e.g.
`velocity_weight: 1.0`: appendix B.4's speed-only baseline) and `constant` (1 per step: survival
alone). A TADPol method may name a reward preset (`reward_preset: authors`, tadpol.rewards.presets):
its fields, under any the method sets itself.
Profiles (sweeps/profiles.yaml) are data too: reward-model defaults, frame size, resources.

Every error names the file, the line and the key, in one line, before anything runs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from tadpol.agents.registry import AGENT_NAMES, agent_named
from tadpol.errors import TadpolError
from tadpol.rewards.kinds import GT, NON_TEXT_REWARDS, shaping_problem

SWEEPS_DIR = Path(__file__).resolve().parent.parent / "sweeps"
PROFILES_FILE = SWEEPS_DIR / "profiles.yaml"
# The agents a sweep may name: every registered one (tadpol.agents.registry, no RLlib to import).
AGENTS = AGENT_NAMES
TABLES = ("table1", "table2", "table3", "prompts", "ablation", "pocket", "pocket-dog", "reference")

# Keys a method may carry beside label/reward: RewardSpec fields, a reward preset's name
# (tadpol.rewards.presets; the method's own keys override its fields) and shaping weights.
METHOD_REWARD_KEYS = ("model", "noise_level", "schedule", "kappa", "resolution", "dtype",
                      "contrastive", "options", "noise_level_range", "reward_preset")
METHOD_SHAPING_KEYS = ("c1", "c2", "variance_warmup", "velocity_weight")
# Keys that place a method in a table rather than define its reward: where it runs and which of
# the paper's published columns it is compared with.
METHOD_PLACEMENT_KEYS = ("envs", "profiles", "pocket_variant", "paper_column")


class SweepError(TadpolError):
    """A malformed sweep or profile file: `file:line: message`."""


# --- a YAML loader that remembers where each value was written --------------------------------

@dataclass
class Located:
    """A loaded YAML value with the line it started on (1-based)."""

    value: Any
    line: int


def _load_located(path: Path) -> Located:
    try:
        text = path.read_text()
    except OSError as error:
        raise SweepError(f"{path}: cannot read the sweep file ({error.strerror})") from None
    try:
        node = yaml.compose(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark else str(path)
        raise SweepError(f"{where}: not valid YAML ({getattr(error, 'problem', error)})") from None
    if node is None:
        raise SweepError(f"{path}:1: the file is empty")
    return _convert(node, path)


def _convert(node, path: Path) -> Located:
    line = node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        out = {}
        for key_node, value_node in node.value:
            key = key_node.value
            if key in out:
                raise SweepError(f"{path}:{key_node.start_mark.line + 1}: key {key!r} given twice")
            out[key] = _convert(value_node, path)
        return Located(out, line)
    if isinstance(node, yaml.SequenceNode):
        return Located([_convert(v, path) for v in node.value], line)
    # Scalars: let YAML's own resolver type them (ints, floats, bools, null, strings).
    return Located(yaml.safe_load(yaml.serialize(node)) if node.tag != "tag:yaml.org,2002:str"
                   else node.value, line)


class _Reader:
    """Typed access to a Located mapping, with errors that say file:line: key."""

    def __init__(self, path: Path, located: Located, where: str):
        self.path, self.where = path, where
        if not isinstance(located.value, dict):
            raise SweepError(f"{path}:{located.line}: {where} must be a mapping of keys")
        self.items, self.line = located.value, located.line

    def fail(self, key: str | None, message: str):
        line = self.items[key].line if key in self.items else self.line
        label = f"{self.where}.{key}" if key else self.where
        raise SweepError(f"{self.path}:{line}: {label}: {message}")

    def check_keys(self, known: tuple[str, ...], required: tuple[str, ...] = ()):
        for key in self.items:
            if key not in known:
                self.fail(key, f"unknown key; known keys: {', '.join(known)}")
        for key in required:
            if key not in self.items:
                self.fail(None, f"missing required key {key!r}")

    def get(self, key: str, kind, default=None, allowed=None):
        if key not in self.items:
            return default
        value = self.items[key].value
        if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
            self.fail(key, f"must be an integer, got {value!r}")
        if kind is str and (not isinstance(value, str) or not value.strip()):
            self.fail(key, f"must be a non-empty string, got {value!r}")
        if kind is float and (isinstance(value, bool) or not isinstance(value, (int, float))):
            self.fail(key, f"must be a number, got {value!r}")
        if kind is bool and not isinstance(value, bool):
            self.fail(key, f"must be true or false, got {value!r}")
        if allowed is not None and value not in allowed:
            self.fail(key, f"unknown value {value!r}; choose one of: {', '.join(map(str, allowed))}")
        return value

    def list_of(self, key: str, kind, default=None, allowed=None, nonempty=True) -> list:
        if key not in self.items:
            return default
        located = self.items[key]
        if not isinstance(located.value, list):
            self.fail(key, f"must be a list, got {_plain(located)!r}")
        if nonempty and not located.value:
            self.fail(key, "is empty; give at least one value")
        out = []
        for item in located.value:
            value = item.value
            ok = isinstance(value, kind) and not (kind is int and isinstance(value, bool))
            if not ok or (kind is str and not value.strip()):
                raise SweepError(f"{self.path}:{item.line}: {self.where}.{key}: "
                                 f"{value!r} is not a {kind.__name__}")
            if allowed is not None and value not in allowed:
                raise SweepError(f"{self.path}:{item.line}: {self.where}.{key}: unknown value "
                                 f"{value!r}; choose one of: {', '.join(allowed)}")
            out.append(value)
        return out


def _plain(located):
    if isinstance(located, Located):
        return _plain(located.value)
    if isinstance(located, dict):
        return {k: _plain(v) for k, v in located.items()}
    if isinstance(located, list):
        return [_plain(v) for v in located]
    return located


# --- profiles ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Profile:
    """How a sweep runs on one kind of machine (sweeps/profiles.yaml)."""

    name: str
    description: str
    reward_profile: str          # RewardSpec.profile: which default models text rewards use
    frame_size: int              # rendered frame side for text rewards
    steps: int                   # default budget per trial (env steps)
    seeds: tuple[int, ...]       # default seeds
    trial_cpus: float            # CPUs a trial reserves (its env runner and learner)
    max_concurrent_trials: int   # 0: as many as resources allow
    service_gpus: float          # GPUs each reward service reserves
    eval_every: int              # iterations between deterministic evaluations
    eval_episodes: int
    tdmpc_preset: str = "small"  # TD-MPC hyperparameter preset for agent: tdmpc sweeps
    service_replicas: int = 1    # actors per reward service, each reserving service_gpus; a
                                 # trial's scoring calls are spread over them (tadpol.service)
    family_substitutes: dict = field(default_factory=dict)  # family -> family for this profile
    stand_in: bool = False       # text-reward numbers from stub/tiny models (pipeline check)
    pocket: bool = False         # TADPol trials with no model use the env's committed pocket model
                                 # where it knows all the method's prompts (tadpol/rewards/pocket)
    tdmpc_steps: int | None = None  # budget per TD-MPC trial when it differs from `steps`
    rehearses: str | None = None  # a rehearsal of this profile: its code path and trial grid
                                  # (every sweep's seeds for it), with the keys set here changed
    hyperparameters: dict = field(default_factory=dict)  # agent -> its preset fields this profile
                                                         # changes (e.g. a rehearsal's shorter rollout)

    def preset_for(self, agent: str) -> str | None:
        """The preset this profile trains `agent` with (its `<agent>_preset`; None: the agent's
        default)."""
        return getattr(self, f"{agent}_preset", None)

    def hyperparameters_for(self, agent: str) -> dict:
        """The preset fields this profile changes for `agent`'s trials (none: {})."""
        return dict(self.hyperparameters.get(agent, {}))

    def steps_for(self, agent: str) -> int:
        """The default budget of `agent`'s trials (its `<agent>_steps` where set, else `steps`)."""
        return getattr(self, f"{agent}_steps", None) or self.steps

    def gpus_reserved(self, n_services: int) -> float:
        """GPUs that `n_services` reward services reserve: service_gpus for each replica."""
        return n_services * self.service_replicas * self.service_gpus

    def service_reservation(self) -> str:
        """What one reward service reserves, as the plan and the GPU checks say it: '1 GPU', or
        '2 replicas of 1 GPU'."""
        one = f"{self.service_gpus:g} GPU"
        return one if self.service_replicas == 1 else f"{self.service_replicas} replicas of {one}"

    def with_run_options(self, **options: int | None) -> Profile:
        """This profile with one run's own resource options, given as the fields they set
        (`service_replicas`: `--service-replicas`, actors per reward service;
        `max_concurrent_trials`: `--max-concurrent-trials`, trials at once); None keeps the
        profile's. Neither changes a number a trial makes: replicas score as one model, and each
        trial builds and seeds its own run."""
        changes = {name: value for name, value in options.items() if value is not None}
        for name, value in changes.items():
            if value < 1:
                flag = "--" + name.replace("_", "-")
                raise SweepError(f"{flag} must be a positive integer, got {value}")
        return dataclasses.replace(self, **{k: int(v) for k, v in changes.items()}) if changes else self

    def rehearsal_changes(self, base: Profile) -> list[str]:
        """'key: base value -> this value' for every setting a rehearsal changes (its header)."""
        skip = ("name", "description", "rehearses")

        def value(profile, key):  # a TD-MPC budget left unset is `steps`
            return (profile.tdmpc_steps or profile.steps) if key == "tdmpc_steps" else getattr(profile, key)

        return [f"{f.name}: {value(base, f.name)!r} -> {value(self, f.name)!r}"
                for f in dataclasses.fields(self)
                if f.name not in (*skip, "hyperparameters") and value(base, f.name) != value(self, f.name)
                ] + self._hyperparameter_changes(base)

    def _hyperparameter_changes(self, base: Profile) -> list[str]:
        """'agent field: base value -> this value' for every preset field this profile sets to
        another value than `base` trains that agent with (its preset, with its hyperparameters)."""
        lines = []
        for agent, fields in self.hyperparameters.items():
            registered = agent_named(agent)
            before = registered.preset_with(base.preset_for(agent) or registered.default_preset,
                                            base.hyperparameters_for(agent))
            lines += [f"{agent} {name}: {getattr(before, name)!r} -> {value!r}"
                      for name, value in fields.items() if getattr(before, name) != value]
        return lines


PROFILE_KEYS = tuple(f.name for f in dataclasses.fields(Profile) if f.name != "name")


def rehearsal_note(profile: Profile) -> str | None:
    """The first line of every output a rehearsal makes: what it is and what it changed."""
    if not profile.rehearses:
        return None
    changes = profile.rehearsal_changes(profile_named(profile.rehearses))
    return (f"REHEARSAL of the {profile.rehearses} profile with stand-in weights (tiny untrained "
            f"models at the paper's model ids): it tests that the {profile.rehearses} job runs, "
            "not the paper's claims. Changed to fit 2 CPU cores: " + "; ".join(changes))


def load_profiles(path: Path = PROFILES_FILE) -> dict[str, Profile]:
    from tadpol.rewards.spec import FAMILIES, PROFILES

    root = _Reader(path, _load_located(path), "profiles")
    profiles = {}
    for name, located in root.items.items():
        r = _Reader(path, located, name)
        rehearses = r.get("rehearses", str, None)
        # A rehearsal starts from the profile it rehearses; what it sets is what changes.
        base = {}
        if rehearses is not None:
            if rehearses not in profiles:
                r.fail("rehearses", f"must name a profile defined above it ({', '.join(profiles)})")
            base = dataclasses.asdict(profiles[rehearses])
            r.check_keys(PROFILE_KEYS, required=("description",))
        else:
            r.check_keys(PROFILE_KEYS, required=("description", "reward_profile", "frame_size",
                                                 "steps", "seeds"))
        substitutes = _plain(r.items.get("family_substitutes",
                                          Located(base.get("family_substitutes", {}), r.line)))
        if not isinstance(substitutes, dict) or any(
                k not in FAMILIES or v not in FAMILIES for k, v in substitutes.items()):
            r.fail("family_substitutes", f"must map reward families ({', '.join(FAMILIES)}) "
                   "to reward families")
        profile = Profile(
            name=name,
            description=r.get("description", str),
            reward_profile=r.get("reward_profile", str, base.get("reward_profile"), allowed=PROFILES),
            frame_size=_positive(r, "frame_size", base.get("frame_size")),
            steps=_positive(r, "steps", base.get("steps")),
            seeds=tuple(r.list_of("seeds", int, base.get("seeds"))),
            trial_cpus=float(r.get("trial_cpus", float, base.get("trial_cpus", 1.0))),
            max_concurrent_trials=r.get("max_concurrent_trials", int,
                                        base.get("max_concurrent_trials", 0)),
            service_gpus=float(r.get("service_gpus", float, base.get("service_gpus", 0.0))),
            eval_every=r.get("eval_every", int, base.get("eval_every", 5)),
            eval_episodes=_positive(r, "eval_episodes", base.get("eval_episodes", 5)),
            service_replicas=_positive(r, "service_replicas", base.get("service_replicas", 1)),
            tdmpc_preset=r.get("tdmpc_preset", str, base.get("tdmpc_preset", "small"),
                               allowed=agent_named("tdmpc").preset_names),
            family_substitutes=substitutes,
            stand_in=r.get("stand_in", bool, base.get("stand_in", False)),
            pocket=r.get("pocket", bool, base.get("pocket", False)),
            tdmpc_steps=_positive(r, "tdmpc_steps", base.get("tdmpc_steps")) if "tdmpc_steps" in r.items
            else base.get("tdmpc_steps"),
            rehearses=rehearses,
            hyperparameters=_merged(base.get("hyperparameters", {}), _read_profile_hyperparameters(r)),
        )
        profiles[name] = profile
    return profiles


def _merged(base: dict, given: dict) -> dict:
    """Per-agent hyperparameters `given` over `base`'s, field by field (a rehearsal keeps the fields
    of the profile it rehearses that it does not set)."""
    return {agent: {**base.get(agent, {}), **given.get(agent, {})} for agent in {**base, **given}}


def _positive(r: _Reader, key: str, default=None) -> int:
    value = r.get(key, int, default)
    if value is None or value <= 0:
        r.fail(key, f"must be a positive integer, got {value!r}")
    return value


# --- sweeps --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Method:
    """One column of a table: a label, a reward family and its options."""

    label: str
    reward: str
    reward_options: dict
    shaping: dict
    envs: tuple[str, ...] | None = None      # run on these of the sweep's envs only (None: all)
    profiles: tuple[str, ...] | None = None  # run under these profiles only (a variant that needs
                                             # a local pocket model has no paper-profile twin)
    pocket_variant: str | None = None        # which committed pocket model (frame, pair) a
                                             # pocket-using profile gives it (None: the default)
    paper_column: str | None = None          # the paper's published column it is compared with

    @property
    def takes_prompt(self) -> bool:
        return self.reward not in NON_TEXT_REWARDS

    def runs_on(self, env: str, profile: Profile) -> bool:
        # A rehearsal runs the rehearsed profile's grid.
        name = profile.rehearses or profile.name
        return (self.envs is None or env in self.envs) and (self.profiles is None or name in self.profiles)


@dataclass(frozen=True)
class Trial:
    """One training run of a sweep: everything `study.run` hands to the trainer."""

    sweep: str
    env: str
    method: str        # the method's label
    reward: str        # family after the profile's substitutes, or 'gt' / 'none'
    prompt: str | None
    seed: int
    steps: int
    agent: str
    reward_options: dict
    shaping: dict
    env_options: dict = field(default_factory=dict)  # tadpol.envs.make options (e.g. version)
    hyperparameters: dict = field(default_factory=dict)  # the agent's preset fields it changes

    @property
    def trial_id(self) -> str:
        """Stable across runs: a resumed sweep recognises its finished trials by it. A trial on
        the env's committed pocket model (`model: pocket`) is keyed by that model's weights too:
        the folder is remade in place (`make pocket`), and new weights are a new trial, never a
        finished one (nor a checkpoint to resume). A Text2Reward trial is keyed by its reward
        code's sha256 likewise: a checked-in function that is rewritten is a new trial."""
        data = dataclasses.asdict(self)
        for added in ("env_options", "hyperparameters"):
            if not data[added]:
                del data[added]  # the ids of trials made before the field existed stay theirs
        model = self.reward_options.get("model")
        from tadpol.rewards.pocket import is_pocket_name

        if self.reward == "text2reward":
            from tadpol.rewards.pocket.model import file_sha256
            from tadpol.rewards.spec import RewardSpec
            from tadpol.rewards.text2reward import resolve_code

            data["reward_code_sha256"] = file_sha256(resolve_code(RewardSpec(
                family="text2reward", prompt=self.prompt, **self.spec_options()))[0])

        if is_pocket_name(model):
            from tadpol.rewards.pocket import resolve_model
            from tadpol.rewards.pocket.model import read_info

            data["pocket_weights_sha256"] = read_info(resolve_model(model, self.env)).weights_sha256
        blob = json.dumps(data, sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:10]

    def spec_options(self) -> dict:
        """The RewardSpec fields of a text-reward trial beside family, prompt, profile and seed:
        the method's options over its reward preset's fields, with `model: pocket` resolved to the
        env's committed folder, and a state reward told its env (its checked-in function is chosen
        per env)."""
        from tadpol.rewards.pocket import resolve_model
        from tadpol.rewards.presets import with_preset
        from tadpol.rewards.spec import STATE_FAMILIES

        options = dict(self.reward_options)
        options = with_preset(options.pop("reward_preset", None), self.reward, options)
        if "model" in options:
            options["model"] = resolve_model(options["model"], self.env)
        if self.reward in STATE_FAMILIES:
            options["options"] = {"env": self.env, **options.get("options", {})}
        return options

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Sweep:
    path: Path
    name: str
    title: str
    table: str
    agent: str
    envs: tuple[str, ...]
    methods: tuple[Method, ...]
    prompts: dict
    budgets: dict   # profile -> {"steps", "seeds", "eval_every", "eval_episodes"} as written
    env_options: dict = field(default_factory=dict)  # for every trial's env (e.g. {version: v4})
    # The agent's preset fields every trial changes, over the profile's preset: part of a trial's
    # identity (a new value is a new trial).
    hyperparameters: dict = field(default_factory=dict)
    # Frames of its final policy each trial films into its run folder's video.mp4 (0: none); not
    # part of a trial's identity. The tables' contact sheets are cut from these films.
    video_frames: int = 0

    def profile_for(self, profile: Profile) -> Profile:
        """The profile as this sweep runs it: its evaluation cadence may be set per sweep (a
        1M-step run evaluating every 2048-step iteration would spend most of its time there).
        Evaluation is not part of a trial's identity: a finished trial stays finished."""
        if profile.rehearses:
            return profile  # a rehearsal's evaluation is part of its budget, the same everywhere
        budget = self.budgets.get(profile.name, {})
        overrides = {k: budget[k] for k in EVAL_OVERRIDES if k in budget}
        return dataclasses.replace(profile, **overrides) if overrides else profile

    def prompts_for(self, method: Method, env: str) -> list[str | None]:
        """The prompts `method` runs with on `env`: [None] for a method that takes none."""
        return self.prompts[env] if method.takes_prompt else [None]

    def cells(self, env: str, profile: Profile) -> list[tuple[Method, str | None]]:
        """The (method, prompt) pairs that run on `env` under `profile`, in the file's order: a
        table's rows."""
        return [(m, p) for m in self.methods if m.runs_on(env, profile) for p in self.prompts_for(m, env)]

    def trials(self, profile: Profile) -> list[Trial]:
        default_steps = profile.steps_for(self.agent)
        if profile.rehearses:
            # The rehearsed profile's grid (every seed it runs), at the rehearsal's budget.
            budget = self.budgets.get(profile.rehearses, {})
            steps = default_steps
        else:
            budget = self.budgets.get(profile.name, {})
            steps = budget.get("steps", default_steps)
        seeds = budget.get("seeds", list(profile.seeds))
        # The sweep's hyperparameters over the profile's, as its steps over the profile's; under a
        # rehearsal the profile's win, as its budget does (what fits the rehearsal's machine).
        ours, theirs = self.hyperparameters, profile.hyperparameters_for(self.agent)
        hyperparameters = {**ours, **theirs} if profile.rehearses else {**theirs, **ours}
        out = []
        for env in self.envs:
            for method in self.methods:
                if not method.runs_on(env, profile):
                    continue
                prompts = self.prompts_for(method, env)
                reward = method.reward if not method.takes_prompt else profile.family_substitutes.get(
                    method.reward, method.reward)
                options = dict(method.reward_options)
                if profile.pocket and reward == "tadpol" and "model" not in options:
                    from tadpol.rewards.pocket import DEFAULT_VARIANT, POCKET, knows

                    variant = method.pocket_variant or DEFAULT_VARIANT
                    # All of a method's prompts on one model, or the prompts' comparison (section
                    # 4.4, the variance penalty's aligned vs unaligned) would compare models too.
                    if all(knows(env, p, variant) for p in prompts):
                        options["model"] = POCKET if method.pocket_variant is None else f"{POCKET}:{variant}"
                for prompt in prompts:
                    for seed in seeds:
                        out.append(Trial(self.name, env, method.label, reward, prompt, seed,
                                         steps, self.agent, dict(options), dict(method.shaping),
                                         dict(self.env_options), dict(hyperparameters)))
        return out

    def method_named(self, label: str) -> Method:
        return next(m for m in self.methods if m.label == label)

    def paper_method(self, column: str) -> Method | None:
        """The method compared with the paper's published `column` (its label when none says)."""
        named = [m for m in self.methods if m.paper_column == column]
        if named:
            return named[0]
        plain = [m for m in self.methods if m.label == column and m.paper_column is None]
        return plain[0] if plain else None


EVAL_OVERRIDES = ("eval_every", "eval_episodes")
SWEEP_KEYS = ("name", "title", "table", "agent", "envs", "env_options", "methods", "prompts", "profiles",
              "hyperparameters", "video_frames")


def load_sweep(path: str | Path) -> Sweep:
    """Parse and validate a sweep file; every problem is one `file:line: key: message` error."""
    from tadpol.envs import ENV_NAMES

    path = Path(path)
    if not path.exists():
        raise SweepError(f"{path}: no such sweep file")
    root = _Reader(path, _load_located(path), "sweep")
    root.check_keys(SWEEP_KEYS, required=("name", "table", "envs", "methods"))
    name = root.get("name", str)
    envs = tuple(root.list_of("envs", str, allowed=ENV_NAMES))
    methods = _read_methods(root, path, envs)
    prompts = _read_prompts(root, path, envs, methods)
    budgets = _read_budgets(root, path)
    env_options = _read_env_options(root, envs)
    agent = root.get("agent", str, "rpo", allowed=AGENTS)
    video_frames = _read_video_frames(root, agent)
    return Sweep(path=path, name=name, title=root.get("title", str, name),
                 table=root.get("table", str, allowed=TABLES), agent=agent, envs=envs, methods=methods,
                 prompts=prompts, budgets=budgets, env_options=env_options,
                 hyperparameters=_read_hyperparameters(root, agent), video_frames=video_frames)


def _read_methods(root: _Reader, path: Path, envs: tuple[str, ...]) -> tuple[Method, ...]:
    """`methods`: a non-empty list of methods with distinct labels."""
    located = root.items["methods"]
    if not isinstance(located.value, list) or not located.value:
        root.fail("methods", "must be a non-empty list of {label, reward, ...}")
    methods, labels = [], set()
    for i, item in enumerate(located.value):
        r = _Reader(path, item, f"methods[{i}]")
        method = _read_method(r, envs)
        if method.label in labels:
            r.fail("label", f"label {method.label!r} is used twice")
        labels.add(method.label)
        methods.append(method)
    return tuple(methods)


def _read_method(r: _Reader, envs: tuple[str, ...]) -> Method:
    """One `methods[i]`: its reward, the options its reward model takes, its shaping and placement."""
    from tadpol.rewards.pocket import VARIANTS
    from tadpol.rewards.spec import FAMILIES

    r.check_keys(("label", "reward") + METHOD_REWARD_KEYS + METHOD_SHAPING_KEYS + METHOD_PLACEMENT_KEYS,
                 required=("label", "reward"))
    label = r.get("label", str)
    reward = r.get("reward", str, allowed=(*NON_TEXT_REWARDS, *FAMILIES))
    options = {k: _plain(r.items[k]) for k in METHOD_REWARD_KEYS if k in r.items}
    shaping = {k: _plain(r.items[k]) for k in METHOD_SHAPING_KEYS if k in r.items}
    if "reward_preset" in options:
        from tadpol.rewards.presets import with_preset

        try:  # the name and the family now, in the file's terms; the fields when a trial runs
            with_preset(options["reward_preset"], reward, {})
        except TadpolError as error:
            r.fail("reward_preset", str(error))
    if reward == GT and (options or shaping):
        r.fail(next(iter(options or shaping)), "a ground-truth method takes no reward options")
    if reward in NON_TEXT_REWARDS and reward != GT:
        if options:
            r.fail(next(iter(options)), f"a {reward!r} method has no reward model to take options")
        problem = shaping_problem(reward, shaping.get("velocity_weight"), shaping.get("c1"))
        if problem:
            r.fail("reward", problem)
    method_envs = r.list_of("envs", str, None, allowed=envs)
    method_profiles = r.list_of("profiles", str, None, allowed=tuple(load_profiles()))
    variant = r.get("pocket_variant", str, None, allowed=tuple(VARIANTS))
    if variant is not None and reward != "tadpol":
        r.fail("pocket_variant", "only a TADPol method scores with a pocket model")
    return Method(label, reward, options, shaping,
                  envs=tuple(method_envs) if method_envs else None,
                  profiles=tuple(method_profiles) if method_profiles else None,
                  pocket_variant=variant, paper_column=r.get("paper_column", str, None))


def _read_prompts(root: _Reader, path: Path, envs: tuple[str, ...], methods: tuple[Method, ...]
                  ) -> dict[str, list[str]]:
    """`prompts`: env -> a prompt or a list of them, for every env where a method takes a prompt."""
    from tadpol.envs import ENV_NAMES

    prompts: dict[str, list[str]] = {}
    if "prompts" in root.items:
        pr = _Reader(path, root.items["prompts"], "prompts")
        for env in pr.items:
            if env not in ENV_NAMES:
                pr.fail(env, f"unknown env; choose one of: {', '.join(ENV_NAMES)}")
            if env not in envs:
                pr.fail(env, f"has prompts but is not in envs ({', '.join(envs)})")
            value = pr.items[env].value
            prompts[env] = [value] if isinstance(value, str) else pr.list_of(env, str)
            if any(not p.strip() for p in prompts[env]):
                pr.fail(env, "holds an empty prompt")
    if any(m.takes_prompt for m in methods):
        missing = [e for e in envs if e not in prompts]
        if missing:
            root.fail("prompts", f"text-reward methods need prompts for {', '.join(missing)}")
    return prompts


def _read_budgets(root: _Reader, path: Path) -> dict[str, dict]:
    """`profiles`: profile name -> the steps, seeds and evaluation settings the sweep sets for it."""
    budgets = {}
    if "profiles" in root.items:
        known_profiles = load_profiles()
        pr = _Reader(path, root.items["profiles"], "profiles")
        for profile_name, located in pr.items.items():
            if profile_name not in known_profiles:
                pr.fail(profile_name, f"unknown profile; choose one of: {', '.join(known_profiles)}")
            b = _Reader(path, located, f"profiles.{profile_name}")
            b.check_keys(("steps", "seeds", *EVAL_OVERRIDES))
            budget = {}
            for key in ("steps", *EVAL_OVERRIDES):
                if key in b.items:
                    budget[key] = _positive(b, key)
            if "seeds" in b.items:
                budget["seeds"] = b.list_of("seeds", int)
            budgets[profile_name] = budget
    return budgets


def _read_env_options(root: _Reader, envs: tuple[str, ...]) -> dict:
    """`env_options`: tadpol.envs.make options, each tried on every env of the sweep."""
    env_options = _plain(root.items["env_options"]) if "env_options" in root.items else {}
    if not isinstance(env_options, dict):
        root.fail("env_options", "must be a mapping of tadpol.envs.make options, e.g. {version: v4}")
    if env_options:
        from tadpol.envs import make

        for env in envs:  # an option an env does not take is refused here, before anything runs
            try:
                make(env, **env_options).close()
            except TadpolError as error:
                root.fail("env_options", f"{env}: {error}")
    return env_options


def _read_hyperparameters(root: _Reader, agent: str) -> dict:
    """A sweep's `hyperparameters`: fields of its agent's preset (_checked_hyperparameters)."""
    if "hyperparameters" not in root.items:
        return {}
    return _checked_hyperparameters(root, _plain(root.items["hyperparameters"]), agent)


def _read_profile_hyperparameters(root: _Reader) -> dict:
    """A profile's `hyperparameters`: per agent, fields of its preset, e.g. {rpo: {rollout_steps: 512}}."""
    if "hyperparameters" not in root.items:
        return {}
    values = _plain(root.items["hyperparameters"])
    if not isinstance(values, dict) or not values or any(a not in AGENT_NAMES for a in values):
        root.fail("hyperparameters", f"must map agents ({', '.join(AGENT_NAMES)}) to their preset "
                  "fields, e.g. {rpo: {rollout_steps: 512}}")
    return {agent: _checked_hyperparameters(root, fields, agent) for agent, fields in values.items()}


def _checked_hyperparameters(root: _Reader, values, agent: str) -> dict:
    """`values` (the `hyperparameters` key of `root`) if they are fields of the agent's preset
    dataclass, each of its field's type, whose values together make a valid preset."""
    registered = agent_named(agent)
    defaults = registered.preset(registered.default_preset)
    fields = {f.name: getattr(defaults, f.name) for f in dataclasses.fields(defaults)}
    if not isinstance(values, dict) or not values:
        root.fail("hyperparameters", f"must be a mapping of {agent} preset fields, e.g. "
                  f"{{{next(iter(fields))}: {next(iter(fields.values()))!r}}}")
    for name, value in values.items():
        if name not in fields:
            root.fail("hyperparameters", f"{name!r} is not a field of the {agent} preset; choose from: "
                      f"{', '.join(fields)}")
        if not _of_type(value, fields[name]):
            root.fail("hyperparameters", f"{name} is of type {type(fields[name]).__name__} "
                      f"(its default is {fields[name]!r}), got {value!r}")
    try:
        registered.preset_with(registered.default_preset, values)
    except TadpolError as error:
        root.fail("hyperparameters", str(error))
    return values


def _of_type(value, default) -> bool:
    """Whether a YAML value can stand for a preset field whose default is `default` (an int
    for a float, a list of ints for a tuple; a bool is no number)."""
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(value, bool) and isinstance(default, bool)
    if isinstance(default, tuple):
        return isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    if isinstance(default, float):
        return isinstance(value, (int, float))
    return isinstance(value, type(default))


def _read_video_frames(root: _Reader, agent: str) -> int:
    """`video_frames`: frames of the final policy each trial films (0: none), for an agent that films."""
    video_frames = root.get("video_frames", int, 0)
    if video_frames < 0 or (video_frames and not agent_named(agent).records_video):
        filming = ", ".join(name for name in AGENTS if agent_named(name).records_video)
        root.fail("video_frames", f"films each trial's final policy: a number of frames >= 0, for an agent that "
                  f"records video ({filming})")
    return video_frames


def profile_named(name: str) -> Profile:
    profiles = load_profiles()
    if name not in profiles:
        from tadpol.errors import choices_error

        raise choices_error("profile", name, list(profiles))
    return profiles[name]
