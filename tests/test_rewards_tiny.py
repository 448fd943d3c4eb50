"""Tiny models: deterministic from the seed, saved and reloaded by path; profiles and stand-in notes."""

import json

import numpy as np
import open_clip
import pytest
import torch
from safetensors.torch import load_file

from tadpol.rewards import RewardSpec, build, default_model, is_stand_in, model_kind, stand_in_note
from tadpol.rewards.tiny import MARKER, clip_tokenizer, write_tiny_model, write_tiny_models


def weights(folder):
    files = sorted(p for p in folder.rglob("*.safetensors"))
    return {str(p.relative_to(folder)) + ":" + k: v for p in files for k, v in load_file(str(p)).items()}


def test_same_seed_identical_weights_other_seed_differs(tmp_path):
    a = write_tiny_models(tmp_path / "a", seed=0)
    b = write_tiny_models(tmp_path / "b", seed=0)
    c = write_tiny_model("tiny-sd", tmp_path / "c", seed=1)
    for name in ("tiny-sd", "tiny-clip"):
        wa, wb = weights(a[name]), weights(b[name])
        assert wa.keys() == wb.keys() and len(wa) > 10
        assert all(torch.equal(wa[k], wb[k]) for k in wa)
    wc = weights(c)
    assert any(not torch.equal(wa_v, wc[k]) for k, wa_v in weights(a["tiny-sd"]).items())
    info = json.loads((a["tiny-sd"] / MARKER).read_text())
    assert 0.5e6 < info["unet_params"] < 1.2e6 and 0.4e6 < info["vae_params"] < 1.0e6
    assert {p.name for p in a["tiny-sd"].iterdir()} >= {"vae", "unet", "scheduler", "tokenizer", "text_encoder"}


def test_reloaded_by_path_scores_the_same(tmp_path):
    path = write_tiny_model("tiny-sd", tmp_path, seed=0)
    f = np.random.default_rng(0).integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)
    r1 = build(RewardSpec("tadpol", "a dog", model=str(path))).score(f, np.zeros(2, int), np.arange(2))
    r2 = build(RewardSpec("tadpol", "a dog", model=str(path))).score(f, np.zeros(2, int), np.arange(2))
    np.testing.assert_array_equal(r1, r2)
    assert np.all((r1 > 0) & (r1 < 1))


def test_offline_tokenizer_is_clips():
    full = clip_tokenizer()
    ids = full("a dog walking across a grid floor").input_ids
    assert ids == open_clip.get_tokenizer("ViT-B-32")(["a dog walking across a grid floor"])[0][: len(ids)].tolist()
    assert len(full) == 49408
    small = clip_tokenizer(2000)
    assert len(small) == 2000 + 2 * 256 + 2
    assert small.convert_ids_to_tokens(small("a dog").input_ids) == \
        ["<|startoftext|>", "a</w>", "dog</w>", "<|endoftext|>"]


def test_local_profile_writes_on_first_use(tmp_path, monkeypatch):
    monkeypatch.setenv("TADPOL_CACHE", str(tmp_path / "cache"))
    spec = RewardSpec("clip", "a dog", profile="local")
    assert spec.resolved_model == default_model("clip", "local") == \
        str(tmp_path / "cache" / "tiny-models" / "tiny-clip")
    r = build(spec).score(np.zeros((1, 20, 20, 3), np.uint8), np.zeros(1, int), np.zeros(1, int))
    assert r.shape == (1,)
    assert (tmp_path / "cache" / "tiny-models" / "tiny-clip" / MARKER).is_file()
    assert not [p for p in (tmp_path / "cache" / "tiny-models").iterdir() if p.name.startswith(".")]  # no temp left
    assert model_kind(spec) == "tiny" and is_stand_in(spec) and "not the paper" in stand_in_note(spec)


def test_paper_models_are_not_stand_ins():
    spec = RewardSpec("tadpol", "a dog walking", profile="paper")
    assert default_model("tadpol", "paper") == "stabilityai/stable-diffusion-2-1-base"
    assert default_model("clip", "paper") == "hf-hub:laion/CLIP-ViT-bigG-14-laion2B-39B-b160k"
    assert default_model("stub", "paper") is None
    assert model_kind(spec) == "pretrained" and stand_in_note(spec) is None
    assert model_kind(RewardSpec("stub", "x")) == "stub"


def test_unknown_tiny_model(tmp_path):
    from tadpol.errors import TadpolError
    with pytest.raises(TadpolError, match="unknown tiny model 'tiny-gpt'"):
        write_tiny_model("tiny-gpt", tmp_path)
