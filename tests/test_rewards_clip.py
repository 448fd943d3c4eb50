"""CLIP-SimPol on the tiny open_clip model: equals a cosine similarity computed here by hand, and
its image embedding is open_clip's own (closer to it than any wrong preprocessing comes)."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from PIL import Image

from tadpol.errors import MissingModelError, TadpolError
from tadpol.rewards import RewardSpec, build, load_backbone
from tadpol.rewards.clip_reward import cosine_reward, preprocess, vlmrm_reward
from tadpol.rewards.frames import to_unit_tensor


@pytest.fixture(scope="module")
def clip(tiny_model):
    return build(RewardSpec("clip", "a dog walking", model=str(tiny_model("tiny-clip"))))


def frames(b, h, w, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (b, h, w, 3), dtype=np.uint8)


@torch.no_grad()
def hand_image_embeddings(model, f):
    """open_clip's eval transform written out: shortest side -> 32 (bicubic), centre crop, normalise."""
    out = []
    mean = torch.tensor([0.48145466, 0.4578275, 0.40821073]).view(3, 1, 1)
    std = torch.tensor([0.26862954, 0.26130258, 0.27577711]).view(3, 1, 1)
    for img in f:
        x = torch.from_numpy(img).permute(2, 0, 1).float()[None] / 255
        h, w = img.shape[:2]
        nh, nw = (32, int(32 * w / h)) if h <= w else (int(32 * h / w), 32)
        x = F.interpolate(x, size=(nh, nw), mode="bicubic", antialias=True, align_corners=False).clamp(0, 1)
        top, left = int(round((nh - 32) / 2)), int(round((nw - 32) / 2))
        x = x[..., top:top + 32, left:left + 32]
        out.append(model.encode_image((x - mean) / std)[0])
    return torch.stack(out)


@torch.no_grad()
def test_reward_equals_hand_cosine(clip):
    model = clip.backbone.model
    f = frames(5, 97, 131)
    img = hand_image_embeddings(model, f)
    txt = model.encode_text(clip.backbone.tokenizer(["a dog walking"]))[0]
    expected = (img @ txt / img.norm(dim=-1) / txt.norm()).numpy()
    np.testing.assert_allclose(clip.score(f, np.zeros(5, int), np.arange(5)), expected, rtol=1e-4, atol=1e-5)


def wrong_pipelines(backbone, f):
    """Preprocessed frames `f` through deliberately wrong variants of our pipeline, by name."""
    cfg = backbone.preprocess_cfg
    x01 = to_unit_tensor(f, "cpu")
    return {
        "squashed, aspect ratio lost": preprocess(x01, {**cfg, "resize_mode": "squash"}),
        "bilinear, not bicubic": preprocess(x01, {**cfg, "interpolation": "bilinear"}),
        "not normalised": preprocess(x01, {**cfg, "mean": [0.0] * 3, "std": [1.0] * 3}),
        "flipped left-right": backbone.preprocess(np.ascontiguousarray(f[:, :, ::-1])),
        "height and width swapped": backbone.preprocess(np.ascontiguousarray(f.transpose(0, 2, 1, 3))),
    }


@torch.no_grad()
def test_our_embedding_is_open_clips_own_and_each_wrong_pipeline_is_told_apart(clip, tiny_model):
    import open_clip
    path = tiny_model("tiny-clip")
    _, _, pil_preprocess = open_clip.create_model_and_transforms("local-dir:" + str(path))
    backbone = clip.backbone
    f = frames(6, 97, 131, seed=3)  # not square: the short side is resized, the long one cropped
    theirs_pixels = torch.stack([pil_preprocess(Image.fromarray(x)) for x in f])
    theirs = backbone.embed_images(theirs_pixels)  # open_clip's PIL transform + encode_image
    ours_pixels = backbone.preprocess(f)
    assert ours_pixels.shape == theirs_pixels.shape == (6, 3, 32, 32)
    # PIL resizes in uint8: ours agrees to ~1/255 per pixel (std ~0.27 after normalising).
    assert (ours_pixels - theirs_pixels).abs().mean() < 0.01
    error = (backbone.embed_images(ours_pixels) - theirs).norm(dim=1).max()
    # Unit embeddings of unrelated frames lie close together on the tiny CLIP (cosine ~0.995):
    # the tolerance is a fraction of the distance between two frames' embeddings, not of 1.
    between_frames = torch.cdist(theirs, theirs) + torch.eye(len(f)) * 1e9
    assert error < between_frames.min() / 20, (error, between_frames.min())
    for name, pixels in wrong_pipelines(backbone, f).items():
        wrong = (backbone.embed_images(pixels) - theirs).norm(dim=1).min()
        assert wrong > 4 * error, (name, wrong, error)


def test_vlmrm_projection(clip):
    rng = np.random.default_rng(0)
    x, g, b = rng.standard_normal((4, 32)), rng.standard_normal(32), rng.standard_normal(32)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    g /= np.linalg.norm(g)
    # alpha = 0: 1 - 0.5 |x - g|^2 = x . g, the cosine similarity.
    np.testing.assert_allclose(vlmrm_reward(x, g, b, 0.0), cosine_reward(x, g), rtol=1e-5)
    # alpha = 1: only the component along d = g - b counts.
    d = g - b
    along = ((x - g) @ d) / np.linalg.norm(d)
    np.testing.assert_allclose(vlmrm_reward(x, g, b, 1.0), 1 - 0.5 * along**2, rtol=1e-5)

    spec = RewardSpec("clip", "a dog walking", model=clip.spec.model,
                      options={"baseline_prompts": ["a dog", "an animal"], "alpha": 0.5})
    proj = build(spec, clip.backbone)
    f = frames(3, 24, 24, seed=1)
    img = clip.backbone.forward([clip.backbone.check(clip, f, np.zeros(3, int), np.arange(3))])[0]
    base = clip.backbone.embed_texts(["a dog", "an animal"]).mean(0)
    np.testing.assert_allclose(proj.score(f, np.zeros(3, int), np.arange(3)),
                               vlmrm_reward(img, clip.text_embedding, base, 0.5), rtol=1e-5)


def test_score_many_mixed_prompts_equals_alone(clip):
    other = build(RewardSpec("clip", "a cat sleeping", model=clip.spec.model), clip.backbone)
    reqs = [(clip, frames(3, 97, 131, 4), np.zeros(3, int), np.arange(3)),
            (other, frames(4, 32, 32, 5), np.ones(4, int), np.arange(4))]
    default = [m.score(f, e, s) for m, f, e, s in reqs]
    clip.backbone.max_batch, old = 2, clip.backbone.max_batch
    try:
        alone = [m.score(f, e, s) for m, f, e, s in reqs]
        mixed = clip.backbone.score_many(reqs)
    finally:
        clip.backbone.max_batch = old
    for x, y, z in zip(alone, mixed, default):
        np.testing.assert_array_equal(x, y)  # one chunk shape: bit for bit (base.at_fixed_batch)
        np.testing.assert_allclose(x, z, rtol=1e-5, atol=1e-6)  # another shape: float rounding


def test_clip_errors(clip, tmp_path):
    with pytest.raises(TadpolError, match="takes 32x32 pixel images"):
        build(RewardSpec("clip", "x", model=clip.spec.model, resolution=64), clip.backbone)
    (tmp_path / "notclip").mkdir()
    with pytest.raises(MissingModelError, match="no open_clip_config.json"):
        load_backbone(RewardSpec("clip", "x", model=str(tmp_path / "notclip")))
    with pytest.raises(TadpolError, match="needs a pretrained tag"):
        load_backbone(RewardSpec("clip", "x", model="ViT-B-32"))
    with pytest.raises(MissingModelError, match="not on this machine"):
        load_backbone(RewardSpec("clip", "x", model="ViT-B-32/laion2b_s34b_b79k"))
