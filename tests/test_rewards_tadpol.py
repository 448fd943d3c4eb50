"""TADPol on the tiny Stable Diffusion: the library equals the formula computed here by hand."""

import time

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tadpol.errors import MissingModelError, TadpolError
from tadpol.rewards import RewardSpec, build, load_backbone
from tadpol.rewards.tiny import write_tiny_sd


@pytest.fixture(scope="module")
def tiny(tiny_model):
    return tiny_model("tiny-sd")


@pytest.fixture(scope="module")
def tiny_v(tmp_path_factory):
    return write_tiny_sd(tmp_path_factory.mktemp("vpred") / "tiny-sd-v", seed=0, prediction_type="v_prediction")


@pytest.fixture(scope="module")
def backbone(tiny):
    return load_backbone(RewardSpec("tadpol", "a dog walking", model=str(tiny)))


def frames(b, h=32, w=32, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (b, h, w, 3), dtype=np.uint8)


def by_hand(bb, frames_u8, eps, t, prompt, resolution=32):
    """Every step of the formula, written out with the raw components: the per-frame error."""
    target, pred = target_and_prediction(bb, frames_u8, eps, t, prompt, resolution)
    return ((target - pred) ** 2).mean(dim=(1, 2, 3)).numpy()


@torch.no_grad()
def target_and_prediction(bb, frames_u8, eps, t, prompt, resolution=32):
    """What the UNet should predict for these frames and what it predicts, from the raw components."""
    x = torch.from_numpy(frames_u8).permute(0, 3, 1, 2).float() / 255.0 * 2.0 - 1.0
    x = F.interpolate(x, size=(resolution, resolution), mode="bilinear", antialias=True, align_corners=False)
    z = bb.vae.encode(x).latent_dist.mean * bb.vae.config.scaling_factor
    abar = bb.scheduler.alphas_cumprod[t]
    noisy = abar.sqrt() * z + (1 - abar).sqrt() * eps
    ids = bb.tokenizer(prompt, padding="max_length", max_length=77, truncation=True, return_tensors="pt").input_ids
    emb = bb.text_encoder(ids)[0].expand(len(x), -1, -1)
    pred = bb.unet(noisy, torch.full((len(x),), t), encoder_hidden_states=emb).sample
    if bb.scheduler.config.prediction_type == "v_prediction":
        target = abar.sqrt() * eps - (1 - abar).sqrt() * z
    else:
        target = eps
    return target, pred


def test_scheduler_is_sd_scaled_linear_ddim(backbone):
    abar = backbone.scheduler.alphas_cumprod
    assert type(backbone.scheduler).__name__ == "DDIMScheduler"
    np.testing.assert_allclose([abar[400], abar[450], abar[500]], [0.424, 0.347, 0.276], atol=1e-3)


@pytest.mark.parametrize("noise_level,kappa", [(450, None), (200, 3.0)])
def test_epsilon_reward_equals_hand_formula(backbone, noise_level, kappa):
    spec = RewardSpec("tadpol", "a dog walking", model=backbone.key[1], noise_level=noise_level, kappa=kappa)
    model = build(spec, backbone)
    f = frames(6, 97, 131)  # odd size: resized to 32x32
    ep, st = np.array([0, 0, 0, 7, 7, 2**40]), np.arange(6)
    eps = model.noise_for(ep, st)
    mse = by_hand(backbone, f, eps, noise_level, "a dog walking")
    k = 1.0 if kappa is None else kappa  # the tiny model's marker default
    np.testing.assert_allclose(model.score(f, ep, st), np.exp(-k * mse), rtol=1e-5)
    assert model.score(f, ep, st).dtype == np.float32


def test_read_only_frames_score_the_same_without_a_warning(backbone):
    # Ray hands the service its frames as read-only views of the object store.
    import warnings

    model = build(RewardSpec("tadpol", "a dog walking", model=backbone.key[1]), backbone)
    f = frames(4)
    locked = f.copy()
    locked.setflags(write=False)
    ep, st = np.zeros(4, np.int64), np.arange(4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(model.score(locked, ep, st), model.score(f, ep, st))


def test_v_prediction_compares_velocity(tiny_v):
    model = build(RewardSpec("tadpol", "a dog walking", model=str(tiny_v), kappa=2.0))
    bb = model.backbone
    assert bb.scheduler.config.prediction_type == "v_prediction"
    f, ep, st = frames(4, seed=1), np.array([1, 1, 2, 2]), np.arange(4)
    mse = by_hand(bb, f, model.noise_for(ep, st), 450, "a dog walking")
    np.testing.assert_allclose(model.score(f, ep, st), np.exp(-2.0 * mse), rtol=1e-5)
    # ... and an epsilon target would have given a different number.
    eps = model.noise_for(ep, st)
    with torch.no_grad():
        x = F.interpolate(torch.from_numpy(f).permute(0, 3, 1, 2).float() / 127.5 - 1, size=(32, 32),
                          mode="bilinear", antialias=True)
        z = bb.vae.encode(x).latent_dist.mean * bb.vae.config.scaling_factor
        noisy = bb.scheduler.add_noise(z, eps, torch.tensor(450))
        emb = bb.embed_prompt("a dog walking").expand(4, -1, -1)
        pred = bb.unet(noisy, torch.full((4,), 450), encoder_hidden_states=emb).sample
    eps_mse = ((eps - pred) ** 2).mean(dim=(1, 2, 3)).numpy()
    assert not np.allclose(eps_mse, mse, rtol=1e-3)
    np.testing.assert_allclose(model.errors(f, ep, st).mse_cond, mse, rtol=1e-5)


@pytest.mark.parametrize("form", ["symlog", "raw", "sigmoid"])
def test_contrastive_equals_hand_formula(backbone, form):
    spec = RewardSpec("tadpol", "a dog walking", model=backbone.key[1], contrastive=True,
                      options={"contrastive_form": form, "contrastive_scale": 50.0})
    model = build(spec, backbone)
    f, ep, st = frames(3, 40, 24, seed=2), np.array([3, 3, 4]), np.array([0, 1, 0])
    eps = model.noise_for(ep, st)
    mse_c = by_hand(backbone, f, eps, 450, "a dog walking")
    mse_u = by_hand(backbone, f, eps, 450, "")
    d = mse_u - mse_c
    if form == "raw":
        expected = d
    elif form == "symlog":
        expected = symlog(50.0 * d)
    else:
        expected = 1.0 / (1.0 + np.exp(-50.0 * d))
    np.testing.assert_allclose(model.score(f, ep, st), expected, rtol=1e-4, atol=1e-6)


def symlog(x):
    return np.sign(x) * np.log1p(np.abs(x))


@pytest.mark.parametrize("options, prediction_gap_scale, error_gap_scale", [
    ({}, 2000.0, 200.0),                          # the authors' scale, 200, the default
    ({"contrastive_scale": 50.0}, 500.0, 50.0),   # a scale of 50: ten times it, and it
])
def test_authors_contrastive_equals_hand_formula(backbone, options, prediction_gap_scale, error_gap_scale):
    # symlog(2000 * mean((eps_text - eps_uncond)^2)) + symlog(200 * (mse_uncond - mse_text)), every
    # part from the UNet's two raw predictions computed here.
    spec = RewardSpec("tadpol", "a dog walking", model=backbone.key[1], contrastive=True,
                      options={"contrastive_form": "authors", **options})
    model = build(spec, backbone)
    f, ep, st = frames(3, 40, 24, seed=2), np.array([3, 3, 4]), np.array([0, 1, 0])
    eps = model.noise_for(ep, st)
    target, eps_text = target_and_prediction(backbone, f, eps, 450, "a dog walking")
    _, eps_uncond = target_and_prediction(backbone, f, eps, 450, "")
    prediction_gap = ((eps_text - eps_uncond) ** 2).mean(dim=(1, 2, 3)).double().numpy()
    mse_text = ((target - eps_text) ** 2).mean(dim=(1, 2, 3)).double().numpy()
    mse_uncond = ((target - eps_uncond) ** 2).mean(dim=(1, 2, 3)).double().numpy()
    assert np.all(prediction_gap > 1e-6)  # the prompt moves the prediction: both terms count
    expected = symlog(prediction_gap_scale * prediction_gap) + symlog(error_gap_scale * (mse_uncond - mse_text))
    np.testing.assert_allclose(model.score(f, ep, st), expected, rtol=1e-4, atol=1e-6)


def test_score_many_mixed_specs_equals_alone_bit_for_bit(backbone):
    path = backbone.key[1]
    a = build(RewardSpec("tadpol", "a dog walking", model=path), backbone)
    b = build(RewardSpec("tadpol", "a cat jumping", model=path, noise_level=300, schedule="per-frame",
                         kappa=2.5), backbone)
    c = build(RewardSpec("tadpol", "a horse", model=path, contrastive=True, seed=5), backbone)
    assert a.spec.backbone_key == b.spec.backbone_key == c.spec.backbone_key
    reqs = [(a, frames(5, 97, 131, 3), np.arange(5), np.arange(5)),
            (b, frames(4, 32, 32, 4), np.zeros(4, int), np.arange(4)),
            (c, frames(3, 50, 20, 5), np.array([9, 9, 9]), np.arange(3))]
    # Specs in place of models: built once on the backbone and kept. (Default chunk size.)
    by_spec = backbone.score_many([(m.spec, f, e, s) for m, f, e, s in reqs])
    assert backbone.model_for(a.spec) is backbone.model_for(a.spec)
    old = backbone.max_batch
    try:
        backbone.max_batch = 4  # chunks that straddle requests
        alone = [m.score(f, e, s) for m, f, e, s in reqs]
        one_by_one = [np.concatenate([m.score(f[i:i + 1], e[i:i + 1], s[i:i + 1]) for i in range(len(f))])
                      for m, f, e, s in reqs]
        mixed = backbone.score_many(reqs)
    finally:
        backbone.max_batch = old
    for x, y, z in zip(alone, mixed, one_by_one):
        # Bit for bit: every network call has the fixed shape of max_batch rows, so a frame's
        # score does not depend on its neighbours, contrastive or not (base.at_fixed_batch).
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)
    for x, y in zip(alone, by_spec):
        # Another chunk size is another kernel: equal up to float rounding only. (The contrastive
        # form multiplies a difference of errors by 200: float noise grows with it.)
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-5)
    assert not np.allclose(alone[0][:4], alone[1])


def test_prompt_embedding_cached_once(backbone):
    spec = RewardSpec("tadpol", "a cached prompt", model=backbone.key[1])
    m = build(spec, backbone)
    assert m.prompt_embedding is backbone.embed_prompt("a cached prompt")
    assert m.prompt_embedding.shape == (77, 32)


def test_bad_resolution_and_missing_models(tiny, tmp_path):
    with pytest.raises(TadpolError, match="multiple of 8"):
        build(RewardSpec("tadpol", "x", model=str(tiny), resolution=36))
    with pytest.raises(MissingModelError, match="does not exist.*tadpol models tiny"):
        load_backbone(RewardSpec("tadpol", "x", model=str(tmp_path / "no" / "such" / "model")))
    (tmp_path / "empty").mkdir()
    with pytest.raises(MissingModelError, match="incomplete or unreadable"):
        load_backbone(RewardSpec("tadpol", "x", model=str(tmp_path / "empty")))
    start = time.time()
    with pytest.raises(MissingModelError) as err:
        load_backbone(RewardSpec("tadpol", "x", profile="paper"))
    msg = str(err.value)
    assert "stabilityai/stable-diffusion-2-1-base" in msg and "not on this machine" in msg and "\n" not in msg
    assert "--model" in msg and "hub access" in msg
    assert time.time() - start < 20  # offline lookup, no network timeouts


def test_authors_preset_scores_each_frame_at_its_episodes_drawn_level(backbone):
    # The authors' released code: t drawn per episode from [400, 500), fresh source noise every
    # step, symlog(2000 * mean((eps_text - eps_uncond)^2)) + symlog(200 * (mse_uncond - mse_text)).
    from tadpol.rewards.noise import noise_levels
    from tadpol.rewards.presets import with_preset

    spec = RewardSpec("tadpol", "a dog walking", model=backbone.key[1], seed=3,
                      **with_preset("authors", "tadpol", {}))
    assert (spec.noise_level_range, spec.schedule, spec.contrastive) == ((400, 500), "per-frame", True)
    model = build(spec, backbone)
    f, ep, st = frames(4, 40, 24, seed=6), np.array([3, 3, 8, 11]), np.array([0, 1, 0, 5])
    levels = noise_levels(spec, ep)
    assert levels[0] == levels[1] and len(set(levels[1:])) == 3  # these episodes drew three levels
    eps = model.noise_for(ep, st)
    assert not torch.equal(eps[0], eps[1])  # per-frame: fresh noise at every step
    expected = []
    for i in range(len(f)):  # each frame by hand at its own level
        target, eps_text = target_and_prediction(backbone, f[i:i + 1], eps[i:i + 1], int(levels[i]), "a dog walking")
        _, eps_uncond = target_and_prediction(backbone, f[i:i + 1], eps[i:i + 1], int(levels[i]), "")
        gap = ((eps_text - eps_uncond) ** 2).mean().double().item()
        d = ((target - eps_uncond) ** 2).mean().double().item() - ((target - eps_text) ** 2).mean().double().item()
        expected.append(symlog(2000.0 * gap) + symlog(200.0 * d))
    alone = model.score(f, ep, st)
    np.testing.assert_allclose(alone, expected, rtol=1e-4, atol=1e-6)
    # Batched beside a fixed-level request, each row keeps its own level (bit for bit).
    fixed = build(RewardSpec("tadpol", "a dog walking", model=backbone.key[1], noise_level=300), backbone)
    mixed = backbone.score_many([(fixed, frames(3, 32, 32, 7), np.arange(3), np.zeros(3, int)), (model, f, ep, st)])
    np.testing.assert_array_equal(mixed[1], alone)
    np.testing.assert_array_equal(mixed[0], fixed.score(frames(3, 32, 32, 7), np.arange(3), np.zeros(3, int)))
