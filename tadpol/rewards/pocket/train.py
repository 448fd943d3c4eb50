"""Train a pocket model: collect captioned frames, fit an epsilon-prediction UNet, save with a card.

    make_pocket(PocketRecipe(env="hopper", variant="frame"), out)   # what `tadpol models pocket` runs

The recipe (every number in one dataclass): frames from the behaviour sources of data.py, captions
from captions.py, Stable Diffusion's scaled-linear betas, epsilon prediction, t drawn in
[t_min, t_max) only (a reward model is queried at t = 300..600, never asked to sample),
class-balanced batches, the caption dropped to the null label with probability `cfg_dropout` so
the same network gives the unconditional prediction, AdamW with a cosine decay over max_steps (the
time budget only stops a run that would take longer: the schedule never reads the clock, so a
recipe makes the same weights on a slow machine as on a fast one).

The weights kept are the checkpoint with the best validation score on validation frames (episodes
from seeds of their own, never the training or the benchmark's held-out seeds), scored the way the
reward scores a frame: one draw of source noise at t = 450, the caption with the lowest error wins.
The weights judged and kept are an exponential moving average of the trained ones (`ema_decay`).
The score (`selection`, SELECTIONS) is that caption accuracy, by default averaged with the
contrastive reward's rank correlations with the state measures the env's rules select (Hopper,
Walker2d: forward caption ~ vx, "moving backward" ~ -vx; the dog: each posture's measure).
Why: accuracy peaks early (a few hundred steps of batch 64 on Hopper pairs) and then falls while the
loss still falls, as the denoiser learns to read the noisy image and leans on the caption less; the
final weights of a long run were measurably worse rewards (see the card's validation table). And a
checkpoint chosen by accuracy alone ranked speeds less well (forward~vx 0.47 at t = 450) than the
same run's other checkpoints did on held-out draws.
"""

from __future__ import annotations

import copy
import math
import os
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from tadpol.errors import TadpolError
from tadpol.rewards.pocket.captions import SHARES_MODEL_OF, rules_for
from tadpol.rewards.pocket.data import FrameSet, collect_parallel, training_sources
from tadpol.rewards.pocket.evaluate import balanced_rows, measure_correlations
from tadpol.rewards.pocket.model import (
    BLOCK_CHANNELS,
    RESOLUTION_MULTIPLE,
    VARIANTS,
    PocketInfo,
    build_scheduler,
    build_unet,
    model_pixels,
    save,
)


@dataclass
class PocketRecipe:
    env: str = "hopper"
    variant: str = "frame"         # 'frame' (one frame) or 'pair' (frame t - frame_gap beside frame t)
    frame_gap: int = 4             # steps between the two frames of a pair (hopper: 4 x 8 ms)
    resolution: int = 32
    camera: str = "track"          # the env view frames are rendered from (RL runs must use it too)
    n_frames: int = 28_000         # training frames collected
    budget_s: float = 1000.0       # training time (collection not counted): a cap that stops a slow run early
    max_steps: int = 1000          # training steps, over which the learning rate's cosine runs
    batch_size: int = 64
    lr: float = 2e-3
    lr_final_fraction: float = 0.1
    weight_decay: float = 1e-4
    t_min: int = 150
    t_max: int = 750
    cfg_dropout: float = 0.15
    uncaptioned_fraction: float = 0.1  # share of each batch from frames with no caption (as null)
    ema_decay: float = 0.99        # the weights validated and kept: this EMA of the trained ones (0: raw)
    validation_frames: int = 4000  # frames from validation seeds (0: keep the final weights)
    validation_per_caption: int = 150
    validate_every: int = 50       # training steps between validations
    validation_noise_level: int = 450
    selection: str = "accuracy+measures"  # the validation score the kept weights maximise (SELECTIONS)
    seed: int = 0
    workers: int = 1               # collection processes
    threads: int = 0               # torch threads (0: leave torch's default)

    def __post_init__(self):
        rules_for(self.env)
        if self.env in SHARES_MODEL_OF:
            raise TadpolError(f"{self.env} shares the pocket model of {SHARES_MODEL_OF[self.env]}: make that one "
                              f"(--env {SHARES_MODEL_OF[self.env]})")
        if self.variant not in VARIANTS:
            from tadpol.errors import choices_error
            raise choices_error("pocket variant", self.variant, list(VARIANTS))
        for name in ("frame_gap", "n_frames", "max_steps", "batch_size", "resolution", "validate_every",
                     "validation_per_caption"):
            if int(getattr(self, name)) < 1:
                raise TadpolError(f"pocket recipe: {name} must be at least 1")
        if self.resolution % RESOLUTION_MULTIPLE:
            raise TadpolError(f"pocket recipe: resolution must be a multiple of {RESOLUTION_MULTIPLE} "
                              f"(the UNet halves it {RESOLUTION_MULTIPLE.bit_length() - 1} times), "
                              f"got {self.resolution}")
        if not 0 <= self.t_min < self.t_max <= 1000:
            raise TadpolError(f"pocket recipe: need 0 <= t_min < t_max <= 1000, got {self.t_min}, {self.t_max}")
        if self.validation_frames < 0:
            raise TadpolError("pocket recipe: validation_frames must be 0 or more")
        if not 0 < self.validation_noise_level < 1000:
            raise TadpolError("pocket recipe: validation_noise_level must lie in (0, 1000)")
        if not self.budget_s > 0:
            raise TadpolError("pocket recipe: budget_s must be positive")
        if not 0 <= self.ema_decay < 1:
            raise TadpolError(f"pocket recipe: ema_decay must lie in [0, 1), got {self.ema_decay}")
        if self.selection not in SELECTIONS:
            from tadpol.errors import choices_error
            raise choices_error("pocket selection", self.selection, list(SELECTIONS))

    def command(self) -> str:
        defaults = PocketRecipe(env=self.env)
        flags = [f"--env {self.env}"]
        for name, flag in (("variant", "--variant"), ("budget_s", "--budget-s"), ("n_frames", "--frames"),
                           ("max_steps", "--max-steps"), ("seed", "--seed"), ("frame_gap", "--frame-gap"),
                           ("resolution", "--resolution"),
                           ("camera", "--camera"), ("validation_frames", "--validation-frames"),
                           ("validate_every", "--validate-every"), ("selection", "--selection"),
                           ("ema_decay", "--ema-decay"),
                           ("workers", "--workers")):
            if getattr(self, name) != getattr(defaults, name):
                flags.append(f"{flag} {getattr(self, name)}")
        return "tadpol models pocket " + " ".join(flags)


class Examples:
    """Model inputs float32 [n, 3 * frames, R, R] in [-1, 1], cut on demand: a frame set's pixels are
    held once and a two-frame example is stacked when indexed (a 100k-frame pair set would
    otherwise hold every frame twice)."""

    def __init__(self, frames: FrameSet, variant: str, gap: int, resolution: int):
        import torch

        self.pixels = model_pixels(frames.frames, resolution)
        self.previous = torch.from_numpy(frames.previous_index(gap)) if VARIANTS[variant] == 2 else None

    def __len__(self) -> int:
        return len(self.pixels)

    def __getitem__(self, idx):
        import torch

        idx = torch.as_tensor(idx, dtype=torch.long)
        if self.previous is None:
            return self.pixels[idx]
        return torch.cat([self.pixels[self.previous[idx]], self.pixels[idx]], dim=1)


# Validation episodes: collect seeds (5000 + seed) * 1000 + i (held-out tests: 10000 + seed).
VALIDATION_SEED_OFFSET = 5000


# What the kept weights maximise on the validation frames:
#   accuracy        caption accuracy (the reward's decision rule);
#   accuracy+measures  the mean of caption accuracy and the contrastive reward's rank correlations
#                   with the rules' selection measures (Hopper, Walker2d: forward caption ~ vx,
#                   "moving backward" ~ -vx): an RL run reads the reward's ranking of states,
#                   which accuracy alone does not measure.
SELECTIONS = ("accuracy", "accuracy+measures")


def caption_errors(unet, alphas, x0, labels: list[int], noise_level: int, eps) -> np.ndarray:
    """mse [N, len(labels)] of every example under every label, with one source-noise draw `eps`
    per example shared by all labels: exactly how the reward compares captions."""
    import torch

    a = alphas[noise_level]
    noisy = a.sqrt() * x0 + (1 - a).sqrt() * eps
    mse = torch.empty(len(x0), len(labels))
    with torch.no_grad():
        for i in range(0, len(x0), 256):  # chunks bound the activations' memory
            x, e = noisy[i:i + 256], eps[i:i + 256]
            t = torch.full((len(x),), noise_level)
            for j, label in enumerate(labels):
                pred = unet(x, t, class_labels=torch.full((len(x),), label)).sample
                mse[i:i + len(x), j] = (pred - e).pow(2).flatten(1).mean(1)
    return mse.numpy()


def validation_metrics(unet, alphas, x0, labels, states, rules, noise_level: int, eps) -> dict:
    """Caption accuracy (the share of examples whose lowest-error caption is their own) and the
    contrastive reward's correlations with the rules' selection measures (`states`: the examples'
    root-state columns by name) on validation examples (checks benchmarks/pocket_eval.py reports on
    its own held-out frames), plus each selection's score."""
    captions = list(rules.captions)
    n = len(captions)
    mse = caption_errors(unet, alphas, x0, list(range(n + 1)), noise_level, eps)  # label n: the empty caption
    accuracy = float((mse[:, :n].argmin(1) == np.asarray(labels)).mean())
    measures = measure_correlations(mse[:, n:] - mse[:, :n], states, captions, rules.selection_measures)
    counted = [0.0 if math.isnan(c) else c for c in measures.values()]
    return {"accuracy": accuracy, **measures,
            "score": {"accuracy": accuracy, "accuracy+measures": (accuracy + sum(counted)) / (1 + len(counted))}}


def make_pocket(recipe: PocketRecipe, out: str | os.PathLike, overwrite: bool = False, progress=print) -> Path:
    """Collect, train and save a pocket model to `out` (atomically: built beside it, then renamed)."""
    import torch

    out = Path(out).expanduser().resolve()
    if out.exists() and not overwrite:
        raise TadpolError(f"{out} exists; pass --overwrite to replace it")
    if recipe.threads:
        torch.set_num_threads(recipe.threads)
    rules = rules_for(recipe.env)
    started = time.time()
    data = collect_data(recipe, rules, progress)
    validation = validation_set(recipe, progress) if recipe.validation_frames else None
    collect_s = time.time() - started
    examples = Examples(data, recipe.variant, recipe.frame_gap, recipe.resolution)
    model = build_model(recipe, len(rules.captions))
    run = train_loop(recipe, model, Batches(recipe, data, examples, rules.captions), validation, rules, progress)
    keep_weights(recipe, model, run, validation, rules, progress)
    info = calibrate(recipe, rules, model, run, examples, data, collect_s)
    save_folder(out, model.unet, info, model_card(recipe, info, rules, run.log, data))
    progress(f"saved {out} ({run.steps} steps, {run.train_s:.0f} s, loss {info.extra['final_loss']:.5f}, "
             f"kappa {info.default_kappa})")
    return out


def captioned_labels(data: FrameSet, captions) -> list[int]:
    """The labels of the captions that at least one collected frame carries."""
    counts = data.counts()
    return [i for i in range(len(captions)) if counts[captions[i]] > 0]


def collect_data(recipe: PocketRecipe, rules, progress) -> FrameSet:
    """The training frames, captioned by the env's rules; refused when fewer than two captions occur
    (nothing to tell apart)."""
    started = time.time()
    progress(f"collecting {recipe.n_frames} {recipe.env} frames ({', '.join(training_sources(recipe.env))}) ...")
    data = collect_parallel(recipe.env, recipe.n_frames, recipe.seed, size=recipe.resolution, workers=recipe.workers,
                            camera=recipe.camera)
    counts = data.counts()
    progress(f"  {len(data)} frames in {time.time() - started:.0f} s: "
             + ", ".join(f"{k} {v}" for k, v in counts.items()))
    if len(captioned_labels(data, rules.captions)) < 2:
        raise TadpolError(f"the collected frames hold fewer than two captions ({counts}); collect more frames")
    return data


@dataclass
class ValidationSet:
    """Class-balanced validation examples and what they are scored with."""

    x0: object                      # model inputs float32 [n, 3 * frames, R, R]
    labels: np.ndarray              # each example's caption label
    states: dict[str, np.ndarray]   # the examples' root-state columns by name (the rules' measures read them)
    eps: object                     # one source-noise draw per example, shared by every caption it is scored under


def validation_set(recipe: PocketRecipe, progress) -> ValidationSet:
    """Frames from episodes of validation seeds of their own (never the training or the held-out
    test seeds), `validation_per_caption` of each caption, with a fixed draw of source noise."""
    import torch

    progress(f"collecting {recipe.validation_frames} validation frames (seeds of their own) ...")
    vdata = collect_parallel(recipe.env, recipe.validation_frames, VALIDATION_SEED_OFFSET + recipe.seed,
                             size=recipe.resolution, workers=recipe.workers, camera=recipe.camera)
    rows = balanced_rows(vdata, recipe.validation_per_caption, recipe.seed)
    vx0 = Examples(vdata, recipe.variant, recipe.frame_gap, recipe.resolution)[rows]
    veps = torch.randn(vx0.shape, generator=torch.Generator().manual_seed(recipe.seed + 4))
    states = {q: vdata[q][rows] for q in ("height", "angle", "vx", "roll")}
    progress(f"  {len(rows)} class-balanced validation examples: {vdata.counts()}")
    return ValidationSet(x0=vx0, labels=vdata.label[rows], states=states, eps=veps)


class Batches:
    """Class-balanced training batches: each captioned example's caption drawn uniformly among the
    captions present, `uncaptioned_fraction` of the batch from frames with no caption (as the null
    label), and every label dropped to null with probability `cfg_dropout`."""

    def __init__(self, recipe: PocketRecipe, data: FrameSet, examples: Examples, captions):
        self.recipe = recipe
        self.examples = examples
        self.present = captioned_labels(data, captions)
        self.by_label = {i: np.flatnonzero(data.label == i) for i in self.present}
        self.uncaptioned = np.flatnonzero(data.label < 0)
        self.null = len(captions)
        self.rng = np.random.default_rng(recipe.seed + 1)

    def __call__(self):
        import torch

        recipe, rng = self.recipe, self.rng
        n_unc = int(round(recipe.batch_size * recipe.uncaptioned_fraction)) if len(self.uncaptioned) else 0
        n_cap = recipe.batch_size - n_unc
        cls = rng.choice(self.present, size=n_cap)
        idx = [int(rng.choice(self.by_label[c])) for c in cls]
        labels = list(cls)
        if n_unc:
            idx += list(rng.choice(self.uncaptioned, size=n_unc))
            labels += [self.null] * n_unc
        labels = np.asarray(labels)
        labels[rng.random(len(labels)) < recipe.cfg_dropout] = self.null
        return self.examples[np.asarray(idx)], torch.from_numpy(labels).long()


@dataclass
class PocketModel:
    """The network being trained and what trains it."""

    unet: object
    averaged: object | None   # the exponential moving average of unet's weights (None: ema_decay 0)
    alphas: object            # the noise schedule's cumulative alphas, float32 [1000]
    opt: object
    n_params: int


def build_model(recipe: PocketRecipe, n_captions: int) -> PocketModel:
    """The UNet initialised from the recipe's seed, its weight average, the schedule, the optimiser."""
    import torch

    unet = build_unet(recipe.variant, recipe.resolution, n_captions, recipe.seed)
    # The averaged weights are the ones validated and kept: between checkpoints 50 steps apart the
    # raw weights swing (validation forward~vx 0.58 -> 0.38 -> 0.55 at steps 200, 250, 300 of the
    # hopper pair recipe at lr 2e-3), an average over ~100 steps does not.
    averaged = copy.deepcopy(unet).eval().requires_grad_(False) if recipe.ema_decay else None
    alphas = build_scheduler().alphas_cumprod.float()
    opt = torch.optim.AdamW(unet.parameters(), lr=recipe.lr, weight_decay=recipe.weight_decay)
    return PocketModel(unet=unet, averaged=averaged, alphas=alphas, opt=opt,
                       n_params=sum(p.numel() for p in unet.parameters()))


@dataclass
class TrainingRun:
    """What the training loop leaves behind."""

    steps: int = 0
    train_s: float = 0.0
    losses: list[float] = field(default_factory=list)   # every step's loss
    log: list[tuple] = field(default_factory=list)      # (step, seconds, loss moving average) every 100 steps
    curve: list[dict] = field(default_factory=list)     # the validation curve: one dict per check
    best: tuple = (-math.inf, 0, None, None)            # (score, step, weights, that check)


def train_loop(recipe: PocketRecipe, model: PocketModel, batches: Batches, validation: ValidationSet | None, rules,
               progress) -> TrainingRun:
    """Epsilon-prediction steps until max_steps or the time budget, with the learning rate on a cosine
    over max_steps (`learning_rate`), the weight average updated every step, and a validation check
    every `validate_every` steps."""
    import torch

    unet, alphas, opt = model.unet, model.alphas, model.opt
    gen = torch.Generator().manual_seed(recipe.seed + 2)
    progress(f"training a {model.n_params:,}-parameter UNet ({recipe.variant}) for up to {recipe.budget_s:.0f} s ...")
    run, t0, loss_ema = TrainingRun(), time.time(), None
    unet.train()
    while run.steps < recipe.max_steps:
        elapsed = time.time() - t0
        if elapsed >= recipe.budget_s:
            break
        lr = learning_rate(recipe, run.steps)
        for g in opt.param_groups:
            g["lr"] = lr
        x0, labels = batches()
        t = torch.randint(recipe.t_min, recipe.t_max, (len(x0),), generator=gen)
        eps = torch.randn(x0.shape, generator=gen)
        a = alphas[t].view(-1, 1, 1, 1)
        noisy = a.sqrt() * x0 + (1 - a).sqrt() * eps
        loss = (unet(noisy, t, class_labels=labels).sample - eps).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        run.steps += 1
        if model.averaged is not None:
            update_average(model, recipe.ema_decay, run.steps)
        value = float(loss.detach())
        run.losses.append(value)
        loss_ema = value if loss_ema is None else 0.98 * loss_ema + 0.02 * value
        if run.steps % 100 == 0:
            run.log.append((run.steps, round(time.time() - t0, 1), loss_ema))
            progress(f"  step {run.steps:5d}  {time.time() - t0:6.0f} s  loss {loss_ema:.5f}  lr {lr:.2e}")
        if validation is not None and run.steps % recipe.validate_every == 0:
            validate(recipe, model, validation, rules, run, progress)
    run.train_s = time.time() - t0
    if run.steps == 0:
        raise TadpolError("the time budget ended before the first training step")
    return run


def learning_rate(recipe: PocketRecipe, step: int) -> float:
    """The learning rate of training step `step` (0-based): a cosine from lr down to
    lr * lr_final_fraction over max_steps. It follows steps, not the clock, so that a recipe makes
    the same weights on a slow machine as on a fast one; the time budget only stops a run early
    (the card then says so)."""
    decay = (1 - recipe.lr_final_fraction) * 0.5 * (1 + math.cos(math.pi * step / recipe.max_steps))
    return recipe.lr * (recipe.lr_final_fraction + decay)


def update_average(model: PocketModel, ema_decay: float, step: int) -> None:
    """EMA with the usual warm-up, min(decay, (1 + step) / (10 + step)): early weights fade fast."""
    import torch

    decay = min(ema_decay, (1 + step) / (10 + step))
    with torch.no_grad():
        for a, w in zip(model.averaged.parameters(), model.unet.parameters()):
            a.lerp_(w, 1 - decay)


def validate(recipe: PocketRecipe, model: PocketModel, validation: ValidationSet, rules, run: TrainingRun,
             progress) -> None:
    """Score the judged weights (the average, or the trained ones without one) at the run's step: a
    point of the curve, and the best checkpoint if it beats the earlier ones (ties keep the earlier)."""
    judged = model.averaged if model.averaged is not None else model.unet
    judged.eval()
    v = validation
    m = validation_metrics(judged, model.alphas, v.x0, v.labels, v.states, rules, recipe.validation_noise_level, v.eps)
    model.unet.train()
    measure_names = [measure.name for measure in rules.selection_measures]
    check = {"step": run.steps, **{k: round(m[k], 4) for k in ("accuracy", *measure_names)},
             "score": round(m["score"][recipe.selection], 4)}
    run.curve.append(check)
    if check["score"] > run.best[0]:
        run.best = (check["score"], run.steps, copy.deepcopy(judged.state_dict()), check)
    progress(f"  step {run.steps:5d}  validation accuracy {check['accuracy']:.3f}, contrastive "
             + ", ".join(f"{k} {check[k]:.2f}" for k in measure_names)
             + f": {recipe.selection} {check['score']:.3f} (best {run.best[0]:.3f} at step {run.best[1]})")


def keep_weights(recipe: PocketRecipe, model: PocketModel, run: TrainingRun, validation: ValidationSet | None, rules,
                 progress) -> None:
    """Load the weights kept into model.unet, frozen: the best validated checkpoint (the last step's
    weights are a candidate too), else the average, else the trained weights."""
    if validation is not None:
        if not run.curve or run.curve[-1]["step"] != run.steps:
            validate(recipe, model, validation, rules, run, progress)
        model.unet.load_state_dict(run.best[2])
        progress(f"kept the weights of step {run.best[1]} (validation {recipe.selection} {run.best[0]:.3f})")
    elif model.averaged is not None:
        model.unet.load_state_dict(model.averaged.state_dict())
    model.unet.eval().requires_grad_(False)


def calibrate(recipe: PocketRecipe, rules, model: PocketModel, run: TrainingRun, examples: Examples, data: FrameSet,
              collect_s: float) -> PocketInfo:
    """The model's description, with its default reward scales measured on the kept weights.

    kappa = 1 / the typical error on the training frames with their own captions at t = 450 (see
    tadpol_reward.kappa_for_typical_mse): where exp(-kappa * mse) is most sensitive. Likewise the
    contrastive scale = 1 / the typical caption effect: where sigmoid(scale * d) is most sensitive."""
    validated = recipe.validation_frames > 0
    typical, effect = typical_errors(model.unet, model.alphas, examples, data.label, len(rules.captions), recipe.seed)
    return PocketInfo(env=recipe.env, variant=recipe.variant, captions=list(rules.captions),
                      aliases=dict(rules.aliases), resolution=recipe.resolution, frame_gap=recipe.frame_gap,
                      camera=recipe.camera,
                      default_kappa=round(1.0 / typical, 3),
                      default_contrastive_scale=round(1.0 / max(effect, 1e-12), 1),
                      command=recipe.command(), seed=recipe.seed,
                      extra={"steps": run.steps, "train_s": round(run.train_s, 1), "collect_s": round(collect_s, 1),
                             "final_loss": round(float(np.mean(run.losses[-100:])), 6), "typical_mse_t450": typical,
                             "typical_caption_effect_t450": effect,
                             "parameters": model.n_params, "frames": data.counts(), "recipe": asdict(recipe),
                             "selected_step": run.best[1] if validated else run.steps,
                             "selection": recipe.selection if validated else None,
                             "validation_kept": run.best[3], "validation_curve": run.curve})


def save_folder(out: Path, unet, info: PocketInfo, card: str) -> None:
    """Write the model folder beside `out`, then rename it into place: an interrupted save never
    leaves a half folder, and an earlier model at `out` is replaced whole."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    os.chmod(tmp, 0o755)  # mkdtemp makes it private; the model folder is for everyone to read
    try:
        save(tmp, unet, info, card)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def typical_errors(unet, alphas, x_all, labels, null: int, seed: int, n: int = 512,
                   t: int = 450) -> tuple[float, float]:
    """On n captioned training examples at noise level t: the median error with their own caption,
    and the median caption effect |mse_uncond - mse_cond| (the scales of kappa and of the
    contrastive reward)."""
    import torch

    gen = torch.Generator().manual_seed(seed + 3)
    captioned = torch.from_numpy(np.flatnonzero(labels >= 0))
    idx = captioned[torch.randperm(len(captioned), generator=gen)[:n]]
    x0 = x_all[idx]
    lab = torch.from_numpy(labels[idx.numpy()]).long()
    eps = torch.randn(x0.shape, generator=gen)
    a = alphas[t]
    noisy, tt = a.sqrt() * x0 + (1 - a).sqrt() * eps, torch.full((len(x0),), t)
    with torch.no_grad():
        mse_c = (unet(noisy, tt, class_labels=lab).sample - eps).pow(2).flatten(1).mean(1)
        mse_u = (unet(noisy, tt, class_labels=torch.full_like(lab, null)).sample - eps).pow(2).flatten(1).mean(1)
    return float(mse_c.median()), float((mse_u - mse_c).abs().median())


def model_card(recipe: PocketRecipe, info: PocketInfo, rules, log, data: FrameSet) -> str:
    counts = data.counts()
    measure_names = [m.name for m in rules.selection_measures]
    suite = ("DeepMind Control's dog (tadpol/envs/dog.py), action repeat 2, grass floor"
             if recipe.env.startswith("dog-") else "Gymnasium v5, unhealthy termination off")
    inputs = f"frame t - {recipe.frame_gap} beside frame t" if recipe.variant == "pair" else "one frame"
    lines = [
        f"# Pocket TADPol reward model: {recipe.env}, {recipe.variant}",
        "",
        "A small text-conditioned diffusion model trained on this project's own rendered frames, so that a",
        "laptop run of TADPol learns from text. It is NOT Stable Diffusion and its numbers are not the paper's.",
        "",
        f"- made by: `{info.command}` (seed {recipe.seed}); remake all with `make pocket`",
        "- weights: `unet/diffusion_pytorch_model.safetensors`, sha256 `{weights_sha256}`",  # filled by save()
        f"- architecture: diffusers `UNet2DModel`, pixel space {recipe.resolution}x{recipe.resolution}, "
        f"{VARIANTS[recipe.variant] * 3} input channels ({inputs}), "
        f"channels {BLOCK_CHANNELS}, no attention, one class embedding per caption plus the empty caption; "
        f"{info.extra['parameters']:,} parameters",
        f"- noise: Stable Diffusion's scaled-linear betas (0.00085..0.012, 1000 steps), epsilon prediction, "
        f"t drawn in [{recipe.t_min}, {recipe.t_max})",
        f"- training: {info.extra['steps']} steps of batch {recipe.batch_size} in {info.extra['train_s']:.0f} s "
        f"(AdamW, lr {recipe.lr} cosine to {recipe.lr * recipe.lr_final_fraction:g} over {recipe.max_steps} steps"
        + (f"; stopped by the {recipe.budget_s:g} s budget before the cosine's end"
           if info.extra["steps"] < recipe.max_steps else "")
        + "), class-balanced, caption "
        f"dropped to empty with p = {recipe.cfg_dropout}; final loss {info.extra['final_loss']:.5f}; "
        + (f"weights: the exponential moving average of the trained ones (decay {recipe.ema_decay})"
           if recipe.ema_decay else "weights: the trained ones (no averaging)"),
        f"- default kappa: {info.default_kappa} (1 / median error {info.extra['typical_mse_t450']:.5f} at t = 450); "
        f"default contrastive scale: {info.default_contrastive_scale} (1 / median caption effect "
        f"|mse_u - mse_c| {info.extra['typical_caption_effect_t450']:.3g} at t = 450)",
        *selection_lines(recipe, info, measure_names),
        "",
        "## Data",
        "",
        f"{len(data)} frames of {recipe.env} ({suite}, {recipe.resolution}x{recipe.resolution}, "
        f"camera `{recipe.camera}`, "
        f"fast rendering) from the behaviour sources {', '.join(training_sources(recipe.env))} "
        f"({'tadpol/rewards/pocket/dog.py' if recipe.env.startswith('dog-') else 'tadpol/rewards/pocket/data.py'}), "
        f"collected in {info.extra['collect_s']:.0f} s.",
        "",
        "| caption | frames |",
        "|---|---|",
        *[f"| {k} | {v} |" for k, v in counts.items()],
        "",
        "## Caption rules (first match wins; tadpol/rewards/pocket/captions.py)",
        "",
        *[f"- {r}" for r in rules.describe()],
        "",
        "Prompts accepted: the captions above, and the aliases "
        + (", ".join(f"'{a}' -> '{c}'" for a, c in info.aliases.items()) or "(none)")
        + "; any other prompt is refused.",
        "",
        *validation_table(info, measure_names),
        "## Loss (moving average)",
        "",
        "| step | seconds | loss |",
        "|---|---|---|",
        *[f"| {s} | {sec:.0f} | {loss:.5f} |" for s, sec, loss in log[:: max(1, len(log) // 20)]],
        "",
    ]
    return "\n".join(lines)


def selection_lines(recipe: PocketRecipe, info: PocketInfo, measure_names: list[str]) -> list[str]:
    if not recipe.validation_frames:
        return ["- weights: the last step's (no validation)"]
    kept = info.extra["validation_kept"]
    what = ("caption accuracy" if recipe.selection == "accuracy" else
            f"mean of caption accuracy and the contrastive {' and '.join(measure_names)} rank correlations")
    return [f"- weights kept: step {info.extra['selected_step']} of {info.extra['steps']}, the best {what} "
            f"({kept['score']:.3f}; accuracy {kept['accuracy']:.3f}, chance {1 / len(info.captions):.2f}; "
            + "; ".join(f"{k} {kept[k]:.2f}" for k in measure_names) + ") on "
            f"{recipe.validation_frames} validation frames (collect seeds ({VALIDATION_SEED_OFFSET} + {recipe.seed}) "
            f"* 1000 + i; {recipe.validation_per_caption} per caption) at t = {recipe.validation_noise_level}, "
            f"checked every {recipe.validate_every} steps"]


def validation_table(info: PocketInfo, measure_names: list[str]) -> list[str]:
    curve = info.extra.get("validation_curve") or []
    if not curve:
        return []
    return ["## Validation", "", f"score: {info.extra['selection']}", "",
            "| step | accuracy | " + " | ".join(f"{k} contrastive" for k in measure_names) + " | score |",
            "|" + "---|" * (3 + len(measure_names)),
            *[f"| {c['step']} | {c['accuracy']:.3f} | " + " | ".join(f"{c[k]:.2f}" for k in measure_names)
              + f" | {c['score']:.3f} |" for c in curve], ""]
