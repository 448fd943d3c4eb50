"""Pocket models: small text-conditioned diffusion models trained here, on the project's own frames.

Stub and untrained tiny models prove the pipeline runs; a pocket model lets a two-core run show
TADPol's claim in miniature (a policy trained only on a text prompt does what it says). The parts:

    captions.py   the caption rules, one set per env (state -> caption)
    data.py       frames from diverse behaviour sources, captioned by the rules
    model.py      the folder format (diffusers UNet2DModel + SD's betas + pocket.json + card)
    train.py      the recipe and training loop (`tadpol models pocket`, `make pocket`)
    backbone.py   scoring through TADPol's reward code (family 'tadpol', model = the folder)
    evaluate.py   held-out caption accuracy and rank correlations (benchmarks/pocket_eval.py)

Committed models live in models/pocket/<env>-<variant> at the repository root; `model_for(env)` is
what the local profile's TADPol columns use.
"""

from __future__ import annotations

from pathlib import Path

from tadpol.rewards.pocket.captions import SHARES_MODEL_OF
from tadpol.rewards.pocket.model import VARIANTS, is_pocket

COMMITTED_DIR = Path(__file__).resolve().parents[3] / "models" / "pocket"

# The variant the local profile uses where both exist: one frame cannot show speed, two can
# (results/local/pocket_eval_hopper.md, the frame model's rows against the pair model's).
DEFAULT_VARIANT = "pair"



def committed_path(env: str, variant: str = DEFAULT_VARIANT) -> Path:
    return COMMITTED_DIR / f"{SHARES_MODEL_OF.get(env, env)}-{variant}"


def model_for(env: str, variant: str = DEFAULT_VARIANT) -> str | None:
    """The committed pocket model folder for `env`, or None where there is none."""
    path = committed_path(env, variant)
    return str(path) if is_pocket(path) else None


# A model name that means "the committed pocket model of this run's env" (sweeps, --model).
POCKET = "pocket"


def is_pocket_name(model) -> bool:
    return isinstance(model, str) and (model == POCKET or model.startswith(POCKET + ":"))


def resolve_model(model: str | None, env: str | None) -> str | None:
    """`pocket` (or `pocket:frame` / `pocket:pair`) -> the committed folder for `env`; else unchanged."""
    from tadpol.errors import TadpolError, choices_error

    if not is_pocket_name(model):
        return model
    variant = model.partition(":")[2] or DEFAULT_VARIANT
    if variant not in VARIANTS:
        raise choices_error("pocket variant", variant, list(VARIANTS))
    path = model_for(env, variant) if env else None
    if path is None:
        raise TadpolError(f"no committed pocket model for env {env!r} ({committed_path(env or 'ENV', variant)}); "
                          f"{how_to_make(env, variant)}")
    return path


def how_to_make(env: str | None, variant: str = DEFAULT_VARIANT) -> str:
    """What to do about a missing pocket model of `env`: the command that makes it, where the env has
    caption rules (its own or those of the env whose model it shares), else which envs have them."""
    from tadpol.rewards.pocket.captions import RULES

    model_env = SHARES_MODEL_OF.get(env, env) if env else None
    if model_env in RULES:
        return f"make one with: tadpol models pocket --env {model_env} --variant {variant}"
    shared = ", ".join(f"{e} (shares {m})" for e, m in sorted(SHARES_MODEL_OF.items()))
    return f"pocket models have caption rules for {', '.join(sorted(RULES))} only, and {shared}"


def knows(env: str, prompt: str, variant: str = DEFAULT_VARIANT) -> bool:
    """Whether the committed pocket model of `env` exists and accepts `prompt` (caption or alias)."""
    from tadpol.errors import TadpolError
    from tadpol.rewards.pocket.model import read_info

    path = model_for(env, variant)
    if path is None:
        return False
    try:
        read_info(path).label_of(prompt)
        return True
    except TadpolError:
        return False


def required_view(spec) -> tuple[str, int] | None:
    """The env view and frame size a reward spec's model was trained on, where its model says (a
    pocket model's card: its camera, and its resolution, at which its frames were rendered); None
    for any other reward. Frames from another view, or rendered at another size and resized, are
    out of its distribution."""
    from tadpol.rewards.pocket.model import read_info

    path = spec.resolved_model if spec is not None else None
    if path is None or not is_pocket(path):
        return None
    info = read_info(path)
    return info.camera, int(info.resolution)


def with_model_view(options: dict, specs) -> dict:
    """Render options with the camera and frame size the reward models need (see required_view).
    A camera asked for explicitly that differs is refused in one line rather than scored
    off-distribution; the frame size is the model's whatever was asked (a profile's default size
    is a rendering detail: these frames exist only for the reward)."""
    from tadpol.errors import TadpolError

    options = dict(options)
    for spec in specs:
        view = required_view(spec)
        if view is None:
            continue
        camera, size = view
        asked = options.get("camera")
        if asked is not None and asked != camera:
            raise TadpolError(f"the reward model {spec.resolved_model} was trained on frames from camera "
                              f"{camera!r}; this run renders from {asked!r} (leave --camera out)")
        options["camera"] = camera
        options["size"] = size
    return options


__all__ = ["required_view", "with_model_view", "POCKET", "is_pocket_name", "resolve_model", "knows",
           "COMMITTED_DIR", "DEFAULT_VARIANT", "VARIANTS", "committed_path", "model_for", "is_pocket"]
