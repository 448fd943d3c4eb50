"""Does a pocket model know its captions? Held-out frames, scored through the TADPol reward code.

For each model folder and noise level, every held-out frame is scored under every caption (raw
`exp(-kappa mse_c)` and contrastive `mse_u - mse_c`, through `build(RewardSpec(...))`, the path
training uses), with per-frame source noise shared by all captions of a frame. Reported:

- accuracy: the caption with the highest reward is the frame's true caption (the same under both
  forms: mse_u is a constant of the frame), on a class-balanced sample of captioned frames;
- Spearman rank correlations, over the same frames, of a caption's reward with the state quantity
  it names (the rules' `measures`): Hopper and Walker2d: forward caption with vx, "moving
  backward" with -vx, "falling down" with -height, and the forward caption with the torso lean
  (what one frame can show instead of speed); the dog: standing with torso height, hind legs with
  torso pitch, rolling with |torso roll|, walking with vx;
- for a measure that names a probe source (`Measure.source`: the dog's rise from standing onto
  its hind legs), the same correlation on every frame of that source, collected apart from the
  held-out frames (`with_probes`) and captioned or not, with the reward's mean rank percentile in
  bins of the quantity (`rank_profile`): whether the reward rises along the poses between two
  captions, the ones an agent passes through on its way to the posture.

`random_control(folder, out)` writes the same architecture with freshly initialised weights, the
control that should sit at chance. `caption_reference` is a reference at the other end: the rank
correlations of a reward that knows each frame's caption and nothing else (1 on the frame's own
caption, 0 on the others), on the same frames; and of the same reward with its ties broken at
random, what a continuous reward that separates the captions perfectly and orders nothing
within them reaches. Where no caption follows a measure closely (the dog's torso height, which
the hind-legs frames top) the reference sits low, and a model passes it only where its reward
follows the quantity within or across captions on its own, which the captions never taught it.

Two diagnostics split a correlation's shortfall between telling a caption's frames apart and
ordering frames by the quantity: `separation`, the share of (own frame, other frame) pairs a
caption's contrastive reward orders right (the area under its ROC curve as a detector of its
caption), and `separated_correlations`, each measure's correlation again with the caption's frames
lifted above all others and the model's order kept within both groups: what the model's ordering
would reach if its separation were perfect.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from tadpol.rewards.pocket.captions import rules_for
from tadpol.rewards.pocket.data import FrameSet, collect_dog, collect_parallel, sources_for
from tadpol.rewards.pocket.model import build_unet, read_info, save

NOISE_LEVELS = (300, 450, 600)
PROBE_FRAMES = 1000  # frames of each probe source (`Measure.source`), every one scored
INTERVAL_DRAWS = 1000  # resamples of the held-out episodes behind each correlation's interval


def spearman(a, b) -> float:
    ra, rb = pd.Series(a).rank().to_numpy(), pd.Series(b).rank().to_numpy()
    if ra.std() == 0 or rb.std() == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])


def measure_correlations(rewards: np.ndarray, states, captions: list[str], measures) -> dict[str, float]:
    """{measure name: Spearman of its caption's reward with its signed quantity} (rewards [N, K], one
    column per caption; `states`: root-state columns by name, one row per reward row)."""
    out = {}
    for m in measures:
        values = m.values(states)
        kept = ~np.isnan(values)  # a measure may leave frames out (Measure.level_below)
        out[m.name] = spearman(rewards[kept, captions.index(m.caption)], values[kept])
    return out


def episode_interval(reward: np.ndarray, values: np.ndarray, episodes: np.ndarray, level: float = 0.9,
                     draws: int = INTERVAL_DRAWS, seed: int = 0) -> tuple[float, float]:
    """The central `level` interval of spearman(reward, values) over `draws` resamples of whole
    episodes, with replacement (frames of one episode are alike, so they count as one draw); frames
    whose value is NaN left out, as the correlation leaves them."""
    kept = ~np.isnan(values)
    reward, values = np.asarray(reward)[kept], values[kept]
    _, episode = np.unique(np.asarray(episodes)[kept], return_inverse=True)
    members = [np.flatnonzero(episode == i) for i in range(int(episode.max()) + 1)] if len(episode) else []
    if len(members) < 2:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    stats = [spearman(reward[pick], values[pick]) for pick in
             (np.concatenate([members[i] for i in rng.integers(len(members), size=len(members))])
              for _ in range(draws))]
    lo, hi = np.nanpercentile(stats, [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


def separation(reward: np.ndarray, label: np.ndarray, k: int) -> float:
    """The share of (frame of caption k, frame of another caption) pairs in which `reward` (one value
    per frame) ranks caption k's frame higher, ties counting half: the Mann-Whitney statistic, the
    area under the ROC curve of the reward as a detector of caption k. 0.5 is chance, 1 every own
    frame above every other; NaN without frames on both sides."""
    own = np.asarray(label) == k
    n_own, n_other = int(own.sum()), int((~own).sum())
    if not n_own or not n_other:
        return float("nan")
    ranks = pd.Series(reward).rank().to_numpy()
    return float((ranks[own].sum() - n_own * (n_own + 1) / 2) / (n_own * n_other))


def separated_correlations(rewards: np.ndarray, label: np.ndarray, states, captions: list[str],
                           measures) -> dict[str, float]:
    """`measure_correlations` with each measure's caption's frames lifted above every other frame
    under that caption's reward, the order within the caption's frames and within the rest kept:
    what the reward's own ordering reaches once its caption is separated perfectly."""
    lifted = np.array(rewards, dtype=np.float64, copy=True)
    for k in range(lifted.shape[1]):
        column = lifted[:, k]
        lifted[:, k] = column + (np.ptp(column) + 1.0) * (np.asarray(label) == k)
    return measure_correlations(lifted, states, captions, measures)


def bin_labels(edges) -> list[str]:
    """Names of the bins between consecutive `edges` ('< 0.25', '0.25-0.5', ..., '> 1')."""
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        out.append(f"< {hi:g}" if lo == -np.inf else f"> {lo:g}" if hi == np.inf else f"{lo:g}-{hi:g}")
    return out


def rank_profile(reward: np.ndarray, values: np.ndarray, edges) -> dict[str, float]:
    """{bin: the mean rank percentile (0 lowest, 1 highest) of `reward` among the frames whose
    value is not NaN, over the frames whose value lies in that bin} (NaN for an empty bin): where
    the reward ranks along the quantity, free of its scale."""
    kept = ~np.isnan(values)
    pct = (pd.Series(reward[kept]).rank().to_numpy() - 0.5) / max(int(kept.sum()), 1)
    which = np.digitize(values[kept], edges[1:-1])
    return {name: float(pct[which == i].mean()) if (which == i).any() else float("nan")
            for i, name in enumerate(bin_labels(edges))}


def held_out(env: str, n_frames: int, seed: int, workers: int = 1, camera: str | None = None) -> FrameSet:
    """Fresh-seed frames (seeds far from any recipe's: 10_000 + seed), rendered from `camera`. The
    same seed gives the same episodes from every camera (the behaviour never reads the frames)."""
    return collect_parallel(env, n_frames, 10_000 + seed, workers=workers, camera=camera)


def probe_sources(rules) -> list[str]:
    """The behaviour sources the rules' measures read as probes of their own (`Measure.source`)."""
    return sorted({m.source for m in rules.measures if m.source is not None})


def with_probes(frames: FrameSet, env: str, rules, n_frames: int, seed: int, camera: str | None) -> FrameSet:
    """`frames` followed by `n_frames` frames of each probe source the rules' measures read (seeds
    of their own: 20_000 + seed, ...), as episodes of their own; the rows before them unchanged."""
    probes = [collect_dog(env, n_frames, 20_000 + seed + i, camera=camera, only=source)
              for i, source in enumerate(probe_sources(rules))]
    return FrameSet.concat([frames, *probes]) if probes else frames


def balanced_rows(frames: FrameSet, per_caption: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rows = []
    for label in range(len(frames.captions)):
        idx = np.flatnonzero(frames.label == label)
        rows.append(rng.choice(idx, size=min(per_caption, len(idx)), replace=False))
    return np.sort(np.concatenate(rows))


def random_control(folder: str | Path, out: str | Path, seed: int = 12345) -> Path:
    """The same architecture and card with untrained weights (the chance-level control)."""
    info = read_info(folder)
    out = Path(out)
    if out.exists():
        shutil.rmtree(out)
    info.command = f"tadpol.rewards.pocket.evaluate.random_control({Path(folder).name!r}, seed={seed})"
    info.kind = "pocket"
    info.extra = {"control": "random init", "seed": seed}
    save(out, build_unet(info.variant, info.resolution, len(info.captions), seed), info,
         "# Random-weights control (not trained)\n")
    return out


def score_captions(folder: str | Path, frames: FrameSet, noise_level: int, seed: int = 0) -> dict:
    """Per-frame errors under every caption: {'mse_c': [N, K], 'mse_u': [N]} (all frames, in order,
    so the pair variant sees each frame's predecessor)."""
    from tadpol.rewards import RewardSpec, build, load_backbone

    info = read_info(folder)
    # Only the first caption's spec is contrastive: the empty-caption error is the same for all.
    specs = [RewardSpec(family="tadpol", prompt=c, model=str(folder), noise_level=noise_level,
                        schedule="per-frame", contrastive=(i == 0), seed=seed, device="cpu")
             for i, c in enumerate(info.captions)]
    backbone = load_backbone(specs[0])
    mse_c, mse_u = [], None
    for spec in specs:
        errors = build(spec, backbone).errors(frames.frames, frames.episode, frames.step)
        mse_c.append(errors.mse_cond)
        mse_u = errors.mse_uncond if mse_u is None else mse_u
    return {"mse_c": np.stack(mse_c, 1).astype(np.float64), "mse_u": np.asarray(mse_u, np.float64),
            "kappa": backbone.default_kappa}


CAPTION_REFERENCE = "caption rules (1 on the frame's caption, 0 elsewhere)"
TIE_BROKEN_REFERENCE = "caption rules, ties broken at random"


def caption_indicator(label: np.ndarray, n_captions: int, tie_noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """[N, K]: 1 on each frame's own caption, 0 elsewhere, plus uniform noise in [0, tie_noise).
    With 0 < tie_noise < 1, every frame of a caption still scores above every other frame under
    that caption, in random order among themselves: what a continuous reward that separates the
    captions perfectly, and knows nothing else, would give."""
    indicator = (label[:, None] == np.arange(n_captions)[None, :]).astype(np.float64)
    if tie_noise:
        indicator += tie_noise * np.random.default_rng(seed).random(indicator.shape)
    return indicator


def root_states(frames: FrameSet, rows: np.ndarray) -> dict[str, np.ndarray]:
    """The root-state columns the measures read, for the scored rows."""
    return {q: frames[q][rows] for q in ("height", "angle", "vx", "roll")}


def measure_rows(measure, rows: np.ndarray, frames: FrameSet, env: str) -> np.ndarray:
    """The frames a measure reads: every frame of its probe source (`Measure.source`), captioned or
    not, or the scored rows."""
    if measure.source is None:
        return rows
    return np.flatnonzero(frames.source == sources_for(env).index(measure.source))


def profile_columns(measure, reward: np.ndarray, states) -> dict[str, float]:
    """A measure's rank-profile columns ('<name> at <bin>') for its caption's reward (one value per
    frame of the measure), none without bins."""
    if not measure.bins:
        return {}
    profile = rank_profile(reward, measure.values(states), measure.bins)
    return {f"{measure.name} at {b}": v for b, v in profile.items()}


def caption_reference(frames: FrameSet, rows: np.ndarray, captions: list[str], rules, tie_noise: float = 0.0,
                      seed: int = 0) -> dict:
    """The correlations `metrics` reports, for the reward that is the caption indicator itself
    (`caption_indicator`; with tie_noise, its ties broken at random; 0 on a frame with no caption)."""
    label = frames.label[rows]
    indicator = caption_indicator(label, len(captions), tie_noise, seed)
    out = {"frames": int(len(rows)), "accuracy": 1.0, "chance": 1.0 / len(captions)}
    for k, caption in enumerate(captions):
        out[f"recall: {caption}"] = 1.0 if (label == k).any() else float("nan")
        out[f"separation: {caption}"] = separation(indicator[:, k], label, k)
    for measure in rules.measures:
        at = measure_rows(measure, rows, frames, rules.env)
        reward = indicator if at is rows else caption_indicator(frames.label[at], len(captions), tie_noise, seed)
        states = root_states(frames, at)
        value = measure_correlations(reward, states, captions, [measure])[measure.name]
        out[f"{measure.name} raw"] = out[f"{measure.name} contrastive"] = value
        out[f"{measure.name} separated"] = value  # already separated perfectly
        out.update(profile_columns(measure, reward[:, captions.index(measure.caption)], states))
    out["caption effect (median |mse_u - mse_c|)"] = out["median mse"] = float("nan")
    return out


def metrics(frames: FrameSet, scores: dict, rows: np.ndarray, captions: list[str], rules) -> dict:
    kappa = scores["kappa"]
    raw_all = np.exp(-kappa * scores["mse_c"])
    contrastive_all = scores["mse_u"][:, None] - scores["mse_c"]
    raw, contrastive, label = raw_all[rows], contrastive_all[rows], frames.label[rows]
    picked = raw.argmax(1)
    out = {"frames": int(len(rows)), "accuracy": float((picked == label).mean()),
           "chance": 1.0 / len(captions)}
    for k, caption in enumerate(captions):  # per-caption recall: which captions the model confuses
        out[f"recall: {caption}"] = float((picked[label == k] == k).mean()) if (label == k).any() else float("nan")
        out[f"separation: {caption}"] = separation(contrastive[:, k], label, k)
    for measure in rules.measures:
        at = measure_rows(measure, rows, frames, rules.env)
        states = root_states(frames, at)
        for form, r in (("raw", raw_all[at]), ("contrastive", contrastive_all[at])):
            out[f"{measure.name} {form}"] = measure_correlations(r, states, captions, [measure])[measure.name]
        own = contrastive_all[at, captions.index(measure.caption)]  # the measure's caption's reward
        out[f"{measure.name} contrastive 5%"], out[f"{measure.name} contrastive 95%"] = episode_interval(
            own, measure.values(states), frames.episode[at])
        out[f"{measure.name} separated"] = separated_correlations(
            contrastive_all[at], frames.label[at], states, captions, [measure])[measure.name]
        out.update(profile_columns(measure, own, states))
    out["caption effect (median |mse_u - mse_c|)"] = float(np.median(np.abs(contrastive)))
    out["median mse"] = float(np.median(scores["mse_c"][rows]))
    return out


def mean_of_draws(folder: str | Path, frames: FrameSet, noise_level: int, seed: int, draws: int) -> list[dict]:
    """`score_captions` under `draws` source-noise draws (noise seeds seed, seed + 1, ...): element
    d - 1 holds the errors averaged over the first d draws. One draw is the reward training uses;
    more show how much of what a model misses is the noise of a single draw."""
    out, sum_c, sum_u = [], 0.0, 0.0
    for d in range(draws):
        scores = score_captions(folder, frames, noise_level, seed + d)
        sum_c, sum_u = sum_c + scores["mse_c"], sum_u + scores["mse_u"]
        out.append({**scores, "mse_c": sum_c / (d + 1), "mse_u": sum_u / (d + 1)})
    return out


def evaluate(folders: dict[str, str | Path], env: str, n_frames: int = 3000, per_caption: int = 450,
             noise_levels=NOISE_LEVELS, seed: int = 0, draws: tuple[int, ...] = (1,),
             progress=print) -> pd.DataFrame:
    """One row per (model, noise level, number of noise draws averaged); `folders` maps a label to
    a pocket folder. Each model is shown the held-out episodes rendered from its own camera."""
    rules = rules_for(env)
    by_camera: dict[str, tuple[FrameSet, np.ndarray]] = {}
    out = []
    for label, folder in folders.items():
        info = read_info(folder)
        if info.camera not in by_camera:
            progress(f"collecting {n_frames} held-out {env} frames (fresh seeds, camera {info.camera}) ...")
            frames = held_out(env, n_frames, seed, camera=info.camera)
            rows = balanced_rows(frames, per_caption, seed)
            progress(f"  {len(frames)} frames; scoring {len(rows)} class-balanced: {frames.counts()}")
            if probe_sources(rules):
                progress(f"collecting {PROBE_FRAMES} frames of each probe ({', '.join(probe_sources(rules))}) ...")
                frames = with_probes(frames, env, rules, PROBE_FRAMES, seed, info.camera)
            by_camera[info.camera] = frames, rows
            for name, tie_noise in ((CAPTION_REFERENCE, 0.0), (TIE_BROKEN_REFERENCE, 0.5)):
                out.append({"model": name, "variant": "-", "camera": info.camera, "noise_level": "-",
                            "noise_draws": "-",
                            **caption_reference(frames, rows, info.captions, rules, tie_noise, seed)})
        frames, rows = by_camera[info.camera]
        for t in noise_levels:
            averaged = mean_of_draws(folder, frames, t, seed, max(draws))
            for d in sorted(draws):
                m = metrics(frames, averaged[d - 1], rows, info.captions, rules)
                out.append({"model": label, "variant": info.variant, "camera": info.camera, "noise_level": t,
                            "noise_draws": d, **m})
                progress(f"  {label} t={t}, {d} noise draw(s): accuracy {m['accuracy']:.2f}, contrastive "
                         + ", ".join(f"{x.name} {m[x.name + ' contrastive']:.2f}" for x in rules.measures))
    return pd.DataFrame(out)
