"""Vid-TADPol on the tiny text-to-video model: the library equals the per-frame formula by hand,
and the windows cover every step of every episode fragment exactly once in the output."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch
import torch.nn.functional as F

from tadpol.errors import TadpolError
from tadpol.rewards import RewardSpec, build, load_backbone
from tadpol.rewards.tiny import TINY_VIDEO_CLIP_LENGTH
from tadpol.rewards.video_reward import episode_windows, window_bounds

PROMPT = "a stick figure walking across a grid floor"


@pytest.fixture(scope="module")
def tiny(tiny_model):
    return tiny_model("tiny-video")


@pytest.fixture(scope="module")
def backbone(tiny):
    return load_backbone(RewardSpec("vid-tadpol", PROMPT, model=str(tiny)))


def frames(b, h=32, w=32, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (b, h, w, 3), dtype=np.uint8)


def spec(bb, **kw):
    return RewardSpec("vid-tadpol", kw.pop("prompt", PROMPT), model=bb.key[1], **kw)


@torch.no_grad()
def by_hand(bb, f, eps, t, prompt, windows):
    """The formula with the raw components: per-frame VAE latents, add_noise written out, one 3-D
    UNet call per window, per-frame mean square error, averaged over the windows holding a frame."""
    x = torch.from_numpy(f).permute(0, 3, 1, 2).float() / 255.0 * 2.0 - 1.0
    x = F.interpolate(x, size=(32, 32), mode="bilinear", antialias=True, align_corners=False)
    z = bb.vae.encode(x).latent_dist.mean * bb.vae.config.scaling_factor
    abar = bb.scheduler.alphas_cumprod[t]
    noisy = abar.sqrt() * z + (1 - abar).sqrt() * eps
    ids = bb.tokenizer(prompt, padding="max_length", max_length=77, truncation=True, return_tensors="pt").input_ids
    emb = bb.text_encoder(ids)[0]
    errors = [[] for _ in range(len(f))]
    for rows in windows:
        video = noisy[list(rows)].permute(1, 0, 2, 3)[None]          # [1, C, F, h, w]
        pred = bb.unet(video, torch.tensor([t]), encoder_hidden_states=emb).sample[0].permute(1, 0, 2, 3)
        for k, row in enumerate(rows):
            errors[row].append(((eps[row] - pred[k]) ** 2).mean().item())
    return np.array([np.mean(e) for e in errors])


def test_reward_equals_the_per_frame_formula_by_hand(backbone):
    # Two episodes interleaved and out of order, a partial fragment (steps 40..45) and a one-step one.
    ep = np.array([7, 3, 7, 7, 3, 7, 7, 3, 7, 9])
    st = np.array([42, 1, 40, 41, 0, 44, 43, 2, 45, 0])
    f = frames(len(ep), 40, 28, seed=1)  # odd size: resized to 32x32
    model = build(spec(backbone, kappa=2.0, schedule="per-frame"), backbone)
    assert model.clip_length == TINY_VIDEO_CLIP_LENGTH == 4 and model.stride == 4
    # Episode 7 holds 6 steps: windows steps 40-43 and the end-aligned 42-45 (rows in step order);
    # episode 3 holds 3 < 4 steps: one shorter window; episode 9 one frame.
    ep7 = [2, 3, 0, 6, 5, 8]  # rows of steps 40..45
    windows = [ep7[0:4], ep7[2:6], [4, 1, 7], [9]]
    eps = model.noise_for(ep, st)
    mse = by_hand(backbone, f, eps, 450, PROMPT, windows)
    np.testing.assert_allclose(model.score(f, ep, st), np.exp(-2.0 * mse), rtol=1e-4)


def test_overlapping_stride_averages_by_hand(backbone):
    model = build(spec(backbone, noise_level=300, options={"clip_length": 3, "stride": 1}), backbone)
    ep, st = np.zeros(5, int), np.arange(5)
    f = frames(5, seed=2)
    windows = [[0, 1, 2], [1, 2, 3], [2, 3, 4]]
    mse = by_hand(backbone, f, model.noise_for(ep, st), 300, PROMPT, windows)
    np.testing.assert_allclose(model.score(f, ep, st), np.exp(-1.0 * mse), rtol=1e-4)  # tiny kappa 1


def test_contrastive_by_hand(backbone):
    model = build(spec(backbone, contrastive=True, options={"contrastive_form": "raw"}), backbone)
    ep, st = np.zeros(3, int), np.arange(3)
    f = frames(3, seed=7)
    eps = model.noise_for(ep, st)
    d = by_hand(backbone, f, eps, 450, "", [[0, 1, 2]]) - by_hand(backbone, f, eps, 450, PROMPT, [[0, 1, 2]])
    np.testing.assert_allclose(model.score(f, ep, st), d, rtol=1e-3, atol=1e-6)


def test_paper_model_absent_is_one_clear_line():
    from tadpol.errors import MissingModelError

    with pytest.raises(MissingModelError, match="damo-vilab/text-to-video-ms-1.7b.*not on this machine") as err:
        load_backbone(RewardSpec("vid-tadpol", PROMPT, profile="paper"))
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("n", range(1, 14))
@pytest.mark.parametrize("length,stride", [(4, 4), (4, 3), (4, 1), (5, 2), (1, 1), (16, 16)])
def test_window_bounds_cover_every_frame(n, length, stride):
    bounds = window_bounds(n, length, stride)
    covered = np.zeros(n, int)
    for a, b in bounds:
        assert 0 <= a < b <= n
        assert b - a == min(n, length)  # full windows (one shorter window only when n < length)
        covered[a:b] += 1
    assert covered.min() >= 1
    if stride == length and n > length:  # non-overlapping, but for the end-aligned last window
        assert covered.max() <= 2 and (covered == 2).sum() == (length - n % length) % length
    elif n <= length:
        assert len(bounds) == 1 and covered.max() == 1


def test_windows_keep_every_row_once_in_input_order(backbone):
    rng = np.random.default_rng(3)
    # Several episodes with fragments starting and ending anywhere, rows shuffled.
    keys = [(e, s) for e, (a, b) in {0: (5, 11), 1: (0, 3), 2: (100, 101), 3: (0, 5)}.items() for s in range(a, b)]
    order = rng.permutation(len(keys))
    ep = np.array([keys[i][0] for i in order])
    st = np.array([keys[i][1] for i in order])
    windows = episode_windows(ep, st, 4, 4)
    rows = np.concatenate(windows)
    assert set(rows.tolist()) == set(range(len(ep)))
    for w in windows:
        assert len(set(ep[w])) == 1 and np.all(np.diff(st[w]) == 1)

    model = build(spec(backbone), backbone)
    f = frames(len(ep), seed=4)
    r = model.score(f, ep, st)
    assert r.shape == (len(ep),) and r.dtype == np.float32 and np.all(np.isfinite(r))
    # An episode alone gives its rows the same rewards: one reward per row, in the input order.
    for e in (0, 3):
        sel = np.flatnonzero(ep == e)
        np.testing.assert_allclose(model.score(f[sel], ep[sel], st[sel]), r[sel], rtol=1e-5, atol=1e-6)
    # The sorted input gives the same rewards, permuted.
    srt = np.lexsort((st, ep))
    np.testing.assert_allclose(model.score(f[srt], ep[srt], st[srt]), r[srt], rtol=1e-5, atol=1e-6)


def test_duplicate_step_and_bad_windows_refused(backbone):
    model = build(spec(backbone), backbone)
    with pytest.raises(TadpolError, match="step 1 twice"):
        model.score(frames(3), np.zeros(3, int), np.array([0, 1, 1]))
    with pytest.raises(TadpolError, match="stride 5 exceeds clip_length 4"):
        RewardSpec("vid-tadpol", PROMPT, options={"clip_length": 4, "stride": 5})
    with pytest.raises(TadpolError, match="stride 6 exceeds clip_length 4"):
        build(spec(backbone, options={"stride": 6}), backbone)  # clip_length from the model
    with pytest.raises(TadpolError, match="unknown vid-tadpol reward option"):
        RewardSpec("vid-tadpol", PROMPT, options={"window": 3})


def test_noise_schedules_and_videofusion(backbone):
    ep, st = np.array([0, 0, 0, 1]), np.array([0, 1, 2, 0])
    per_ep = build(spec(backbone), backbone).noise_for(ep, st)
    assert torch.equal(per_ep[0], per_ep[2]) and not torch.equal(per_ep[0], per_ep[3])  # broadcast over time
    per_frame = build(spec(backbone, schedule="per-frame"), backbone).noise_for(ep, st)
    assert not torch.equal(per_frame[0], per_frame[1])
    vf = build(spec(backbone, options={"videofusion_base": 0.25}), backbone)
    noise = vf.noise_for(ep, st)
    resid = (noise - 0.5 * per_ep) / np.sqrt(0.75)  # eps = sqrt(l) base + sqrt(1 - l) residual
    assert not torch.allclose(resid[0], resid[1]) and abs(float(resid.std()) - 1.0) < 0.1
    np.testing.assert_allclose(build(spec(backbone, options={"videofusion_base": 1.0}), backbone)
                               .noise_for(ep, st), per_ep)
    with pytest.raises(TadpolError, match="videofusion_base.*per-episode or global"):
        build(spec(backbone, schedule="per-frame", options={"videofusion_base": 0.5}), backbone)


def test_mixed_specs_share_batches_and_match_alone(backbone):
    a = build(spec(backbone), backbone)
    b = build(spec(backbone, prompt="a dog", noise_level=250, contrastive=True, seed=3), backbone)
    reqs = [(a, frames(5, seed=5), np.array([0, 0, 0, 0, 1]), np.array([0, 1, 2, 3, 0])),
            (b, frames(4, seed=6), np.zeros(4, int), np.arange(4))]
    default = [m.score(f, e, s) for m, f, e, s in reqs]
    old = backbone.max_batch
    try:
        backbone.max_batch = 8  # two 4-frame windows per UNet call, mixing the requests
        alone = [m.score(f, e, s) for m, f, e, s in reqs]
        mixed = backbone.score_many(reqs)
    finally:
        backbone.max_batch = old
    for x, y, z in zip(alone, mixed, default):
        np.testing.assert_array_equal(x, y)  # one call shape: bit for bit (base.at_fixed_batch)
        # Another batch shape is another float32 summation order; with two torch threads that
        # moved a reward by 1.4e-4 of itself (kappa times the error difference), with one not at all.
        np.testing.assert_allclose(x, z, rtol=1e-3, atol=1e-5)
    assert np.all(np.isfinite(b.errors(*reqs[1][1:]).mse_uncond))  # the contrastive rows ran unconditionally too


@pytest.mark.slow
def test_tadpol_score_runs_vid_tadpol(tmp_path, monkeypatch):
    from tadpol.cli import main  # in-process: what the shell command runs

    monkeypatch.setenv("TADPOL_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "v.csv"
    assert main(["score", "--reward", "vid-tadpol", "--prompt", PROMPT, "--env", "walker2d", "--steps", "9",
                 "--size", "32", "--schedule", "per-frame", "--reward-option", "stride=2", "--out", str(out)]) == 0
    table = pd.read_csv(out)
    assert len(table) == 9 and table["reward"].between(0, 1).all()
    assert table["note"].str.startswith("stub/tiny models").all()
