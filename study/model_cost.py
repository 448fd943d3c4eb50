"""What scoring one frame costs with each family's paper model (tadpol.rewards.architectures):
FLOPs per stage, parameters and the peak of live activations at the service's batch, counted by
running the model on the meta device (shapes only: a 2.5B-parameter model costs nothing to count).
The cost plan (study/cost.py) multiplies these by the frames a sweep scores.

A module of its own because it runs torch, which `python -m study` imports only when a plan
costs a model (tadpol/cli.py says why).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from functools import cache

import torch
import torch.nn.functional as F
from torch.overrides import TorchFunctionMode
from torch.utils._python_dispatch import TorchDispatchMode

from study.cost import GIB, RUNTIME_GIB

# --- counting on the meta device -------------------------------------------------------------------

def count_flops(forward) -> int:
    """The matmul and convolution FLOPs of `forward()` (torch's FlopCounterMode), no gradients.

    Attention is forced onto SDPA's math path, whose matmuls the counter sees: a fused kernel
    (`_scaled_dot_product_flash_attention_for_cpu` on a CPU) is not in the counter's registry
    and its FLOPs would be dropped without a word. On the meta device SDPA takes the math path
    anyway; forcing it makes a CPU count the same, and any attention op the counter cannot count
    that still reaches the dispatcher is refused (`_AttentionOps`).
    """
    from torch.nn.attention import SDPBackend, sdpa_kernel
    from torch.utils.flop_counter import FlopCounterMode

    seen = _AttentionOps()
    with torch.no_grad(), sdpa_kernel(SDPBackend.MATH), FlopCounterMode(display=False) as counter:
        with seen:
            forward()
    uncounted = sorted(str(op) for op in seen.ops if op.overloadpacket not in counter.flop_registry)
    if uncounted:
        raise RuntimeError(f"attention ops the FLOP counter does not count: {', '.join(uncounted)}")
    return int(counter.get_total_flops())


def peak_activation_bytes(forward) -> int:
    """The peak bytes of tensors created by `forward()` and alive at once (no gradients).

    Measured on the meta device by `_LiveBytes`: each new storage's bytes are added when an op
    creates it and taken off when Python drops the last tensor on it, which is when the CUDA
    caching allocator would reuse the memory; weights and inputs (made before) are not counted.
    Attention is taken to be a fused kernel (flash or memory-efficient, what SDPA picks on a GPU
    in fp16), which never holds the tokens x tokens matrix: `_FusedAttentionOutputs` stands in
    its output for it. The math path would hold that matrix (for SD's UNet at 64x64 latents and
    batch 32, about 20 GiB of it).
    """
    live = _LiveBytes()
    with torch.no_grad(), _FusedAttentionOutputs(), live:
        forward()
    return live.peak


class _AttentionOps(TorchDispatchMode):
    """Records the aten ops with 'attention' in their name that reach the dispatcher."""

    def __init__(self):
        super().__init__()
        self.ops = set()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if "attention" in func.name():
            self.ops.add(func)
        return func(*args, **(kwargs or {}))


class _LiveBytes(TorchDispatchMode):
    """Live bytes of the storages made under it, and their peak (see peak_activation_bytes)."""

    def __init__(self):
        super().__init__()
        self.live = self.peak = 0
        self._tensors_on: dict[int, int] = {}  # storage id -> live tensors on it

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        from torch.utils._pytree import tree_flatten

        out = func(*args, **(kwargs or {}))
        inputs = {t.untyped_storage()._cdata for t in tree_flatten((args, kwargs))[0]
                  if isinstance(t, torch.Tensor)}
        for tensor in tree_flatten(out)[0]:
            if not isinstance(tensor, torch.Tensor):
                continue
            storage = tensor.untyped_storage()
            key, nbytes = storage._cdata, storage.nbytes()
            if key not in self._tensors_on:
                if key in inputs:  # a view or in-place result on a weight or an input: not new
                    continue
                self._tensors_on[key] = 0
                self.live += nbytes
                self.peak = max(self.peak, self.live)
            self._tensors_on[key] += 1  # a view keeps its base's storage alive
            weakref.finalize(tensor, self._release, key, nbytes)
        return out

    def _release(self, key: int, nbytes: int) -> None:
        self._tensors_on[key] -= 1
        if not self._tensors_on[key]:
            del self._tensors_on[key]
            self.live -= nbytes


class _FusedAttentionOutputs(TorchFunctionMode):
    """F.scaled_dot_product_attention makes only its output, as a fused kernel does (no scores)."""

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func is F.scaled_dot_product_attention:
            query, value = args[0], args[2] if len(args) > 2 else kwargs["value"]
            return query.new_empty(query.shape[:-1] + value.shape[-1:])
        return func(*args, **kwargs)


# --- the paper's reward models ----------------------------------------------------------------------

# Tokens of a prompt embedding (CLIP's context length, SD21_TEXT's max_position_embeddings).
TEXT_TOKENS = 77
# Any diffusion timestep costs the same; the paper's.
NOISE_LEVEL = 450


@dataclass(frozen=True)
class Stage:
    """One network call of a reward model's forward, at a batch: its call and its inputs' bytes."""

    name: str
    call: object
    input_bytes: int


def _like(module):
    parameter = next(module.parameters())
    return dict(device=parameter.device, dtype=parameter.dtype)


def vae_encoder_stage(vae, resolution: int, batch: int) -> Stage:
    """What StableDiffusionBackbone.encode runs: the VAE encoder (and its quant conv) on images."""
    images = torch.randn(batch, 3, resolution, resolution, **_like(vae))
    return Stage(f"VAE encoder {resolution}x{resolution}", lambda: vae.encode(images).latent_dist.mean,
                 images.nbytes)


def unet_stage(unet, latent_side: int, batch: int, frames: int | None = None) -> Stage:
    """One UNet pass (StableDiffusionBackbone.denoise) on noisy latents with a prompt embedding;
    `frames`: the video UNet's window length ([batch, C, frames, h, w])."""
    like = _like(unet)
    channels = unet.config.in_channels
    shape = (batch, channels, latent_side, latent_side) if frames is None \
        else (batch, channels, frames, latent_side, latent_side)
    sample = torch.randn(shape, **like)
    t = torch.full((batch,), NOISE_LEVEL, device=like["device"], dtype=torch.long)
    text = torch.randn(batch, TEXT_TOKENS, unet.config.cross_attention_dim, **like)
    what = f"UNet {latent_side}x{latent_side}" + (f"x{frames} frames" if frames else "")
    return Stage(what, lambda: unet(sample, t, encoder_hidden_states=text).sample,
                 sample.nbytes + t.nbytes + text.nbytes)


def image_tower_stage(clip, batch: int) -> Stage:
    """ClipBackbone.embed_images: the CLIP image tower on preprocessed images."""
    size = clip.visual.image_size
    h, w = (size, size) if isinstance(size, int) else tuple(size)
    images = torch.randn(batch, 3, h, w, **_like(clip))
    return Stage(f"image tower {h}x{w}", lambda: clip.encode_image(images, normalize=True), images.nbytes)


def vae_scale(vae) -> int:
    # As StableDiffusionBackbone: the VAE halves the image once per block but the last.
    return 2 ** (len(vae.config.block_out_channels) - 1)


@dataclass(frozen=True)
class ModelCost:
    """A family's paper model: FLOPs per frame of each stage, parameters, activations."""

    family: str
    label: str
    resolution: int                  # the side frames are resized to
    stage_names: dict                # stage key -> what it is ('VAE encoder 512x512', ...)
    stage_flops: dict                # stage key -> FLOPs per frame (the video UNet: per frame of a window)
    params: dict                     # part -> parameters (everything the service loads)
    dtype: str
    batch: int                       # the service's rows per forward chunk
    activation_bytes: int            # peak over the stages, at `batch`, inputs included
    clip_length: int | None = None   # the video UNet's window length

    @property
    def weights_bytes(self) -> int:
        return sum(self.params.values()) * _dtype_bytes(self.dtype)

    @property
    def need_bytes(self) -> int:
        return self.weights_bytes + self.activation_bytes + int(RUNTIME_GIB * GIB)


def _dtype_bytes(dtype: str) -> int:
    return {"float16": 2, "bfloat16": 2, "float32": 4}[dtype]


@cache
def model_cost(family: str, resolution: int | None = None, clip_length: int | None = None,
               dtype: str = "float16") -> ModelCost:
    """The cost of the paper model of `family` (tadpol.rewards.architectures) at a frame
    resolution (None: the model's native one) and, for vid-tadpol, a window length (None: the
    video reward's default). FLOPs at batch 1; activations at the service's default batch."""
    from tadpol.rewards import DEFAULT_MAX_BATCH
    from tadpol.rewards.architectures import PAPER_ARCHITECTURES, build_paper_modules
    from tadpol.rewards.spec import FAMILY_GROUPS

    modules = build_paper_modules(family, "meta", getattr(torch, dtype))
    batch = DEFAULT_MAX_BATCH[FAMILY_GROUPS[family]]
    params = {part: sum(p.numel() for p in m.parameters()) for part, m in modules.items()}
    if family in ("tadpol", "vid-tadpol"):
        vae, unet = modules["vae"], modules["unet"]
        scale = vae_scale(vae)
        resolution = resolution or unet.config.sample_size * scale
        side = resolution // scale
        if family == "vid-tadpol":
            from tadpol.rewards.video_reward import DEFAULT_CLIP_LENGTH

            clip_length = clip_length or DEFAULT_CLIP_LENGTH
        windows = max(1, batch // clip_length) if clip_length else batch  # the video's batch counts frames
        # stage key -> (the stage on one frame, or one window of clip_length frames; at the service's batch)
        stages = {"vae": (vae_encoder_stage(vae, resolution, 1), vae_encoder_stage(vae, resolution, batch)),
                  "unet": (unet_stage(unet, side, 1, clip_length), unet_stage(unet, side, windows, clip_length))}
        frames_in = {"vae": 1, "unet": clip_length or 1}
    else:
        clip, clip_length = modules["clip"], None
        size = clip.visual.image_size
        resolution = size if isinstance(size, int) else size[0]
        stages = {"image": (image_tower_stage(clip, 1), image_tower_stage(clip, batch))}
        frames_in = {"image": 1}
    flops = {key: count_flops(one.call) // frames_in[key] for key, (one, _) in stages.items()}
    activations = max(peak_activation_bytes(batched.call) + batched.input_bytes for _, batched in stages.values())
    return ModelCost(family, PAPER_ARCHITECTURES[family], resolution,
                     {key: one.name for key, (one, _) in stages.items()}, flops, params, dtype, batch,
                     activations, clip_length)


def costed(spec) -> bool:
    """Whether a service's spec is costed at its family's paper architecture: every frame family
    but stub, tiny and pocket models (a stand-in in a hub cache is costed as the model it stands
    in for: the plan is for the real run)."""
    from tadpol.rewards.architectures import PAPER_ARCHITECTURES
    from tadpol.rewards.profiles import model_kind

    return spec.family in PAPER_ARCHITECTURES and model_kind(spec) not in ("stub", "tiny", "pocket")


def model_cost_for(spec) -> ModelCost:
    from tadpol.rewards.options import parse_options

    clip_length = parse_options(spec.family, spec.options).clip_length if spec.family == "vid-tadpol" else None
    dtype = "float16" if spec.dtype == "auto" else spec.dtype  # 'auto' is fp16 on a GPU
    return model_cost(spec.family, spec.resolution, clip_length, dtype)
