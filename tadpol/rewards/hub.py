"""Finding model weights offline: a local folder or the local hub cache, never the network.

Every loader passes local_files_only, so an id that is not cached fails at once with one line
saying how to provide it, instead of after minutes of network timeouts on a machine without hub
access.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from tadpol.errors import MissingModelError, TadpolError

if TYPE_CHECKING:  # annotations only; torch is imported where it is used (tadpol.cli says why)
    import torch

HOW_TO_PROVIDE = ("give a local folder with --model DIR, write the tiny test models with "
                  "`tadpol models tiny --out DIR`, or run on a machine with hub access")

# What each family group's model is called in messages (the loaders' and the pre-flight check's).
MODEL_KINDS = {"sd": "Stable Diffusion", "video": "text-to-video", "clip": "CLIP", "liv": "LIV"}


def quiet_loading() -> None:
    """No per-load progress bars: a reward service loads on every restart, tests load often."""
    import diffusers
    import transformers

    transformers.utils.logging.disable_progress_bar()
    diffusers.utils.logging.disable_progress_bar()
    os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")


def torch_dtype(name: str) -> torch.dtype:
    """The torch dtype a resolved RewardSpec dtype names (float32, float16 or bfloat16)."""
    import torch

    dtype = getattr(torch, name, None)
    if not isinstance(dtype, torch.dtype):
        raise TadpolError(f"{name!r} is not a torch dtype (float32, float16 or bfloat16)")
    return dtype


def looks_like_path(model: str) -> bool:
    """A string meant as a folder (hub ids look like 'org/name', paths like '/x', './x', '~/x', 'a/b/c')."""
    return model.startswith(("/", ".", "~")) or model.count("/") >= 2 or os.sep != "/" and os.sep in model


def require_folder(model: str, what: str) -> None:
    """A clear MissingModelError when `model` is meant as a folder and is not one."""
    if os.path.exists(model) and not os.path.isdir(model):
        raise MissingModelError(f"{what} model {model!r} is a file, not a model folder; {HOW_TO_PROVIDE}")
    if looks_like_path(model) and not os.path.isdir(model):
        raise MissingModelError(f"{what} model folder {model!r} does not exist; {HOW_TO_PROVIDE}")


def missing(what: str, model: str, detail: str = "") -> MissingModelError:
    where = "folder" if os.path.isdir(model) else "id"
    extra = f" ({detail})" if detail else ""
    if where == "folder":
        return MissingModelError(f"{what} model folder {model!r} is incomplete or unreadable{extra}; {HOW_TO_PROVIDE}")
    return MissingModelError(
        f"{what} model {model!r} is not on this machine (not in the local hub cache){extra}; {HOW_TO_PROVIDE}")


HF_HUB_PREFIX = "hf-hub:"  # open_clip's way of naming a hub repository


def hub_repo_id(model: str) -> str | None:
    """The hub repository 'org/name' a model id names ('org/name' as given, open_clip's
    'hf-hub:org/name' too), or None for a path or anything else."""
    repo = model[len(HF_HUB_PREFIX):] if model.startswith(HF_HUB_PREFIX) else model
    if looks_like_path(repo) or repo.count("/") != 1:
        return None
    return repo


def cached_file(model: str, filename: str) -> str | None:
    """The local path of one file of hub model `model` (see hub_repo_id) in the local hub cache
    (HF_HUB_CACHE), or None: the same offline lookup the loaders make."""
    from huggingface_hub import try_to_load_from_cache

    repo = hub_repo_id(model)
    if repo is None:
        return None
    try:
        path = try_to_load_from_cache(repo, filename)
    except ValueError:  # not a valid repository id
        return None
    return path if isinstance(path, str) else None


def device_ok(device: str) -> None:
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise TadpolError(f"device {device!r} was asked for but this machine has no CUDA GPU; use --device cpu or auto")
