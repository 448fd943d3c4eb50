"""LIV: a checkpoint in LIV's own key layout loads into open_clip's ModifiedResNet CLIP, embeds frames
as LIV's own transform does (closer to it than any wrong preprocessing comes) and scores the cosine
similarity; a checkpoint with missing or unexpected keys is refused in one line."""

from __future__ import annotations

import copy
import shutil

import numpy as np
import pandas as pd
import pytest
import torch

from tadpol.errors import MissingModelError, TadpolError
from tadpol.rewards import RewardSpec, build, load_backbone
from tadpol.rewards.clip_reward import preprocess
from tadpol.rewards.frames import to_unit_tensor
from tadpol.rewards.liv_reward import LIV_PREFIX, map_liv_keys

PROMPT = "a dog walking"


@pytest.fixture(scope="module")
def tiny(tiny_model):
    return tiny_model("tiny-liv")


@pytest.fixture(scope="module")
def liv(tiny):
    return build(RewardSpec("liv", PROMPT, model=str(tiny)))


def frames(b, h, w, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (b, h, w, 3), dtype=np.uint8)


def open_clip_tokens(texts):
    import open_clip

    return open_clip.get_tokenizer("RN50")(texts)  # CLIP's BPE, as LIV's model uses


def livs_input(f) -> torch.Tensor:
    """Frames as LIV's model takes them: float [B, 3, H, W], divided by 255 (written out here, not
    our to_unit_tensor, so that the reference shares none of our preprocessing)."""
    return torch.from_numpy(np.ascontiguousarray(f)).permute(0, 3, 1, 2).float() / 255.0


def livs_own_transform(size: int):
    """LIV's `transforms_tensor` (its models/model_liv.py), from torchvision as LIV builds it:
    Resize(short side, antialias=None: on tensors, no antialiasing), CenterCrop, CLIP's mean/std."""
    from torchvision import transforms as T

    return torch.nn.Sequential(T.Resize(size, antialias=None), T.CenterCrop(size),
                               T.Normalize((0.48145466, 0.4578275, 0.40821073),
                                           (0.26862954, 0.26130258, 0.27577711)))


def wrong_pipelines(backbone, f):
    """Preprocessed frames `f` through deliberately wrong variants of our pipeline, by name."""
    cfg = backbone.preprocess_cfg
    x01 = to_unit_tensor(f, "cpu")
    return {
        "antialiased resize (not LIV's)": preprocess(x01, {**cfg, "antialias": True}),
        "squashed, aspect ratio lost": preprocess(x01, {**cfg, "resize_mode": "squash"}),
        "not normalised": preprocess(x01, {**cfg, "mean": [0.0] * 3, "std": [1.0] * 3}),
        "flipped left-right": backbone.preprocess(np.ascontiguousarray(f[:, :, ::-1])),
    }


def embedding_errors(backbone, reference: torch.Tensor, f) -> tuple[float, float, dict]:
    """(largest distance of our embeddings of `f` from `reference`, smallest distance between two
    frames' reference embeddings, {wrong pipeline: its smallest distance from `reference`})."""
    ours = (backbone.embed_images(backbone.preprocess(f)) - reference).norm(dim=1).max().item()
    between_frames = (torch.cdist(reference, reference) + torch.eye(len(f)) * 1e9).min().item()
    wrong = {name: (backbone.embed_images(x) - reference).norm(dim=1).min().item()
             for name, x in wrong_pipelines(backbone, f).items()}
    return ours, between_frames, wrong


def assert_told_apart(ours: float, between_frames: float, wrong: dict) -> None:
    # The tiny LIV maps every frame to nearly one point (frames' embeddings ~1e-4 apart, their
    # scores ~2e-4): a tolerance must be a small fraction of that spread, and every wrong
    # pipeline must land far outside it.
    assert ours < between_frames / 100, (ours, between_frames)
    for name, distance in wrong.items():
        assert distance > 100 * max(ours, 1e-7), (name, distance, ours)


@torch.no_grad()
def test_liv_layout_checkpoint_loads_and_scores_the_cosine(liv, tiny):
    raw = torch.load(tiny / "model.pt", weights_only=True)
    assert list(raw) == ["liv"] and all(k.startswith(LIV_PREFIX) for k in raw["liv"])
    assert f"{LIV_PREFIX}visual.attnpool.q_proj.weight" in raw["liv"]  # the ModifiedResNet's attention pool
    model = liv.backbone.model
    assert type(model.visual).__name__ == "ModifiedResNet"
    for k, v in model.state_dict().items():  # every weight is the checkpoint's
        assert torch.equal(v, raw["liv"][LIV_PREFIX + k]), k
    f = frames(6, 150, 200, seed=1)  # larger than the model's 64: shrunk, then cropped
    reference = model.encode_image(livs_own_transform(64)(livs_input(f)), normalize=True)
    assert_told_apart(*embedding_errors(liv.backbone, reference, f))
    text = model.encode_text(open_clip_tokens([PROMPT]), normalize=True)[0]
    expected = (reference @ text).numpy()
    r = liv.score(f, np.zeros(6, int), np.arange(6))
    assert np.abs(r - expected).max() < np.ptp(expected) / 100, (r, expected)
    assert r.dtype == np.float32 and np.all(np.abs(r) <= 1)


def test_potential_difference_within_episodes(liv, tiny):
    pot = build(RewardSpec("liv", PROMPT, model=str(tiny), options={"potential": True}), liv.backbone)
    f = frames(6, 64, 64, seed=2)
    ep, st = np.array([4, 4, 4, 8, 8, 4]), np.array([0, 1, 2, 5, 6, 4])
    v = liv.score(f, ep, st)
    expected = np.array([0.0, v[1] - v[0], v[2] - v[1], 0.0, v[4] - v[3], 0.0])  # step 3 of ep 4 absent
    np.testing.assert_allclose(pot.score(f, ep, st), expected, atol=1e-6)


def _copy(tiny, tmp_path, edit):
    folder = tmp_path / "liv-edited"
    shutil.copytree(tiny, folder)
    raw = torch.load(folder / "model.pt", weights_only=True)
    torch.save(edit(raw), folder / "model.pt")
    return folder


def test_missing_unexpected_and_misshapen_keys_are_refused(tiny, tmp_path):
    def drop(raw):
        for k in [k for k in raw["liv"] if "attnpool" in k or k.endswith("ln_final.bias")]:
            del raw["liv"][k]
        return raw

    with pytest.raises(TadpolError, match=r"does not match.*missing: .*attnpool") as err:
        load_backbone(RewardSpec("liv", PROMPT, model=str(_copy(tiny, tmp_path / "a", drop))))
    assert "\n" not in str(err.value) and "..." in str(err.value)

    def extra(raw):
        raw["liv"]["module.model.visual.fc.weight"] = torch.zeros(3)
        return raw

    with pytest.raises(TadpolError, match=r"1 unexpected: visual\.fc\.weight"):
        load_backbone(RewardSpec("liv", PROMPT, model=str(_copy(tiny, tmp_path / "b", extra))))

    def reshape(raw):
        raw["liv"][LIV_PREFIX + "text_projection"] = torch.zeros(32, 16)
        return raw

    with pytest.raises(TadpolError, match=r"wrong shape: text_projection \(32, 16\) vs \(32, 32\)"):
        load_backbone(RewardSpec("liv", PROMPT, model=str(_copy(tiny, tmp_path / "c", reshape))))


@torch.no_grad()
def test_fp16_bare_state_dict_and_openai_extras_are_accepted(liv, tiny, tmp_path):
    def bare_fp16(raw):
        state = {k[len("module."):]: v.half() if v.is_floating_point() else v for k, v in raw["liv"].items()}
        state["context_length"] = torch.tensor(77)  # OpenAI's non-weight entries are dropped
        return {k: v for k, v in state.items() if not k.endswith("num_batches_tracked")}

    other = build(RewardSpec("liv", PROMPT, model=str(_copy(tiny, tmp_path, bare_fp16))))
    # The model it builds is ours with every weight rounded to fp16, nothing else changed.
    rounded = copy.deepcopy(liv.backbone.model)
    for _name, value in rounded.state_dict().items():
        if value.is_floating_point():
            value.copy_(value.half().float())
    for name, value in other.backbone.model.state_dict().items():
        if value.is_floating_point():  # (BatchNorm's counters, absent from it, are unused at eval)
            assert torch.equal(value, rounded.state_dict()[name]), name
    f = frames(6, 150, 200, seed=3)
    reference = rounded.encode_image(livs_own_transform(64)(livs_input(f)), normalize=True)
    assert_told_apart(*embedding_errors(other.backbone, reference, f))
    text = rounded.encode_text(open_clip_tokens([PROMPT]), normalize=True)[0]
    expected = (reference @ text).numpy()
    r = other.score(f, np.zeros(6, int), np.arange(6))
    assert np.abs(r - expected).max() < np.ptp(expected) / 100, (r, expected)


def test_rn50_names_match_openai_clip_keys():
    """LIV's RN50 keys (OpenAI CLIP's names, as LIV's clip/model.py defines them) are open_clip RN50's."""
    import open_clip

    with torch.device("meta"):
        rn50 = open_clip.CLIP(**dict(open_clip.get_model_config("RN50"), quick_gelu=True))
    expected = rn50.state_dict()
    openai_names = ["visual.conv1.weight", "visual.bn3.running_var", "visual.layer1.0.downsample.0.weight",
                    "visual.layer4.2.conv3.weight", "visual.attnpool.positional_embedding",
                    "visual.attnpool.c_proj.bias", "transformer.resblocks.11.attn.in_proj_weight",
                    "transformer.resblocks.0.mlp.c_fc.weight", "token_embedding.weight", "positional_embedding",
                    "ln_final.weight", "text_projection", "logit_scale"]
    assert set(openai_names) <= set(expected)
    assert expected["visual.attnpool.c_proj.weight"].shape == (1024, 2048)
    checkpoint = {"liv": {LIV_PREFIX + k: v for k, v in expected.items()}}
    assert set(map_liv_keys(checkpoint, expected, "x")) == set(expected)


def test_absent_models(tmp_path):
    with pytest.raises(MissingModelError, match="jasonyma/LIV.*not on this machine"):
        load_backbone(RewardSpec("liv", PROMPT, profile="paper"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(MissingModelError, match="no model.pt"):
        load_backbone(RewardSpec("liv", PROMPT, model=str(tmp_path / "empty")))
    with pytest.raises(TadpolError, match="unknown liv reward option"):
        RewardSpec("liv", PROMPT, options={"alpha": 1})


@pytest.mark.slow
def test_tadpol_score_runs_liv(tmp_path, monkeypatch):
    from tadpol.cli import main  # in-process: what the shell command runs

    monkeypatch.setenv("TADPOL_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "liv.csv"
    assert main(["score", "--reward", "liv", "--prompt", PROMPT, "--env", "hopper", "--steps", "6", "--size", "32",
                 "--reward-option", "potential=true", "--out", str(out)]) == 0
    table = pd.read_csv(out)
    assert len(table) == 6 and table["reward"].iloc[0] == 0.0
