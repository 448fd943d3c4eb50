"""The reward spec, its errors, frame validation, and the stub family."""

import json
import time

import numpy as np
import pytest

from tadpol.errors import MissingModelError, TadpolError
from tadpol.rewards import FAMILIES, RewardSpec, build, is_stand_in, load_backbone, stand_in_note
from tadpol.rewards.spec import FrozenOptions
from tadpol.rewards.stub import block_means


def test_defaults_and_round_trip():
    spec = RewardSpec("tadpol", "a dog walking")
    assert (spec.noise_level, spec.schedule, spec.seed, spec.contrastive, spec.dtype) == \
        (450, "per-episode", 0, False, "auto")
    spec2 = RewardSpec("clip", "a dog", model="m", options={"baseline_prompts": ["a dog", "an animal"], "alpha": 0.5})
    for s in (spec, spec2):
        d = json.loads(json.dumps(s.to_dict()))
        assert RewardSpec.from_dict(d) == s and hash(RewardSpec.from_dict(d)) == hash(s)
    assert spec2.options["baseline_prompts"] == ("a dog", "an animal")
    assert {spec: 1}[RewardSpec.from_dict(spec.to_dict())] == 1


def test_from_dict_rejects_unknown_and_missing():
    with pytest.raises(TadpolError, match="unknown reward spec field.*'noise'.*known: family, prompt"):
        RewardSpec.from_dict({"family": "tadpol", "prompt": "x", "noise": 3})
    with pytest.raises(TadpolError, match="missing prompt"):
        RewardSpec.from_dict({"family": "tadpol"})


def test_backbone_key_is_weights_only(tmp_path):
    a = RewardSpec("tadpol", "a dog walking", model=str(tmp_path), device="cpu", dtype="float32")
    b = RewardSpec("tadpol", "a cat", model=str(tmp_path), device="cpu", noise_level=300, kappa=3.0,
                   schedule="global", seed=4, contrastive=False)
    c = RewardSpec("tadpol", "a cat", model=str(tmp_path), device="cpu", contrastive=True)
    assert a.backbone_key == b.backbone_key == c.backbone_key == ("sd", str(tmp_path), "float32", "cpu")
    assert RewardSpec("tadpol", "x", model=str(tmp_path), dtype="float16", device="cpu").backbone_key != a.backbone_key
    assert RewardSpec("clip", "x", model=str(tmp_path), device="cpu").backbone_key != a.backbone_key
    assert RewardSpec("stub", "x").backbone_key == RewardSpec("stub", "y").backbone_key == ("stub",)
    assert RewardSpec("tadpol", "x", profile="paper", device="cpu").backbone_key[1] == \
        "stabilityai/stable-diffusion-2-1-base"


@pytest.mark.parametrize("kwargs,message", [
    (dict(prompt=""), "prompt is empty"),
    (dict(prompt="   "), "prompt is empty"),
    (dict(noise_level=0), "noise level 0 is out of range; use 1..999"),
    (dict(noise_level=1000), "noise level 1000 is out of range"),
    (dict(noise_level=4.5), "noise level must be an integer"),
    (dict(family="dalle"), "unknown reward family 'dalle'; choose one of: tadpol, clip, stub"),
    (dict(schedule="sometimes"), "unknown noise schedule 'sometimes'; choose one of: per-episode, global, per-frame"),
    (dict(kappa=-1.0), "kappa must be a positive"),
    (dict(dtype="int8"), "unknown dtype 'int8'"),
    (dict(device="tpu"), "unknown device 'tpu'"),
    (dict(profile="fast"), "unknown profile 'fast'"),
    (dict(options={"colour": 1}), "unknown tadpol reward option.*'colour'.*known: contrastive_form"),
    (dict(options={"contrastive_form": "cubic"}), "unknown contrastive form 'cubic'"),
    (dict(contrastive=True, kappa=2.0), "kappa has no effect with contrastive"),
    (dict(family="clip", kappa=2.0), "kappa is a TADPol option"),
    (dict(family="clip", contrastive=True), "contrastive scoring is a TADPol option"),
    (dict(family="clip", options={"alpha": 0.5}), "needs baseline_prompts"),
    (dict(family="stub", options={"x": 1}), "unknown stub reward option.*known: none"),
    (dict(model=""), "reward model is empty"),
    (dict(noise_level_range=(500, 400)), r"noise level range \[500, 400\) is empty"),
    (dict(noise_level_range=(0, 500)), "out of range"),
    (dict(noise_level_range=(400, 1001)), "out of range"),
    (dict(noise_level_range=(400,)), "two integers"),
    (dict(noise_level_range=(400.0, 500)), "noise level range low must be an integer"),
    (dict(noise_level_range=(100, 200)), "noise level 450 lies outside the noise level range"),
    (dict(family="clip", noise_level_range=(400, 500)), "noise level range is a TADPol option"),
])
def test_bad_specs(kwargs, message):
    base = dict(family="tadpol", prompt="a dog walking")
    with pytest.raises(TadpolError, match=message) as err:
        RewardSpec(**{**base, **kwargs})
    assert "\n" not in str(err.value)


def test_frozen_options_hashable_and_immutable():
    o = FrozenOptions({"a": [1, 2], "b": {"c": "d"}})
    assert hash(o) == hash(FrozenOptions({"b": {"c": "d"}, "a": (1, 2)}))
    assert o.to_json() == {"a": [1, 2], "b": {"c": "d"}}
    with pytest.raises(TypeError):
        o["a"] = 3  # type: ignore[index]


@pytest.fixture(scope="module")
def stub():
    return build(RewardSpec("stub", "a dog walking"))


def rgb(b, h, w, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (b, h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize("frames,message", [
    (np.zeros((2, 16, 16), np.uint8), "grayscale batch"),
    (np.zeros((2, 16, 16, 1), np.uint8), "3 RGB channels"),
    (np.zeros((2, 16, 16, 4), np.uint8), "3 RGB channels"),
    (np.zeros((2, 16, 16, 3), np.float32), "must be uint8"),
    (np.zeros((1, 2, 16, 16, 3), np.uint8), "4-D.*5-D"),
    (np.zeros((0, 16, 16, 3), np.uint8), "empty batch"),
    ([[1, 2, 3]], "numpy array"),
])
def test_bad_frames(stub, frames, message):
    with pytest.raises(TadpolError, match=message) as err:
        stub.score(frames, np.zeros(len(frames), int), np.zeros(len(frames), int))
    assert "\n" not in str(err.value)


def test_bad_keys(stub):
    f = rgb(3, 16, 16)
    with pytest.raises(TadpolError, match="got 3 frames but 2 episode ids"):
        stub.score(f, np.zeros(2, int), np.zeros(2, int))
    with pytest.raises(TadpolError, match="integers"):
        stub.score(f, np.zeros(3), np.zeros(3, int))
    with pytest.raises(TadpolError, match="scalar"):
        stub.score(f, 0, 0)


def test_stub_deterministic_prompt_dependent_and_fast(stub):
    f = rgb(4, 97, 131)  # odd size works
    r = stub.score(f, np.zeros(4, int), np.arange(4))
    assert r.dtype == np.float32 and r.shape == (4,) and np.all((r > 0) & (r < 1))
    assert np.array_equal(r, build(RewardSpec("stub", "a dog walking")).score(f, np.zeros(4, int), np.arange(4)))
    other = build(RewardSpec("stub", "a cat"), stub.backbone).score(f, np.zeros(4, int), np.arange(4))
    assert not np.allclose(r, other)
    big = rgb(2000, 32, 32)
    start = time.perf_counter()
    stub.score(big, np.zeros(2000, int), np.arange(2000))
    assert 2000 / (time.perf_counter() - start) > 1000  # thousands of frames/s
    assert is_stand_in(stub.spec) and stand_in_note(stub.spec) == stub.stand_in_note
    assert "not the paper" in stub.stand_in_note


def test_block_means_by_hand():
    f = rgb(1, 16, 24)
    m = block_means(f)
    expected = f[0, 2:4, 6:9].reshape(-1, 3).mean(0) / 127.5 - 1  # block (1, 2) of 2x3 pixels
    np.testing.assert_allclose(m.reshape(8, 8, 3)[1, 2], expected, rtol=1e-5)


def test_score_many_mixes_stub_prompts(stub):
    other = build(RewardSpec("stub", "a cat"), stub.backbone)
    fa, fb = rgb(3, 20, 20, 1), rgb(2, 40, 10, 2)
    ra, rb = stub.backbone.score_many([(stub, fa, np.zeros(3, int), np.arange(3)),
                                       (other, fb, np.zeros(2, int), np.arange(2))])
    np.testing.assert_array_equal(ra, stub.score(fa, np.zeros(3, int), np.arange(3)))
    np.testing.assert_array_equal(rb, other.score(fb, np.zeros(2, int), np.arange(2)))


def test_build_rejects_foreign_backbone(stub, tmp_path):
    with pytest.raises(TadpolError, match="backbone"):
        build(RewardSpec("tadpol", "x", model=str(tmp_path)), stub.backbone)
    with pytest.raises(MissingModelError, match="hf-hub:laion/CLIP-ViT-bigG-14-laion2B-39B-b160k.*not on this machine"):
        load_backbone(RewardSpec("clip", "x", profile="paper"))
    assert set(FAMILIES) >= {"tadpol", "clip", "stub"}


def test_a_noise_level_range_round_trips_and_specs_without_one_keep_their_dict():
    spec = RewardSpec("tadpol", "a dog walking", noise_level_range=[400, 500])
    assert spec.noise_level_range == (400, 500)
    d = json.loads(json.dumps(spec.to_dict()))
    assert d["noise_level_range"] == [400, 500]
    assert RewardSpec.from_dict(d) == spec and hash(RewardSpec.from_dict(d)) == hash(spec)
    # Written before the field existed, a run's settings hold no such key: they must stay equal.
    assert "noise_level_range" not in RewardSpec("tadpol", "a dog walking").to_dict()


def test_tables_say_which_noise_form_and_kappa_each_diffusion_reward_ran():
    from tadpol.rewards.options import DEFAULT_KAPPA
    from tadpol.rewards.pocket import model_for
    from tadpol.rewards.pocket.model import read_info
    from tadpol.rewards.presets import with_preset
    from tadpol.rewards.profiles import describe_reward_form

    # The paper profile's Stable Diffusion: no kappa from the paper, the reasoned default.
    paper = RewardSpec(family="tadpol", prompt="a hopper", profile="paper", noise_level=450)
    text = describe_reward_form(paper)
    assert text.startswith("t = 450, source noise per-episode; exp(-kappa * mse)")
    assert f"kappa {DEFAULT_KAPPA:g}: the paper gives none; reasoned, not measured" in text
    # A pocket model: its card's kappa, named as such.
    folder = model_for("hopper", "frame")
    pocket = RewardSpec(family="tadpol", prompt="hopping forward", profile="local", model=folder)
    assert f"kappa {read_info(folder).default_kappa:g} (the pocket model's card" in describe_reward_form(pocket)
    # The authors' preset: the drawn level and the contrastive form, no kappa.
    authors = RewardSpec(family="tadpol", prompt="a hopper", profile="paper",
                         **with_preset("authors", "tadpol", {}))
    assert describe_reward_form(authors) == (
        "t drawn per episode in [400, 500), source noise per-frame; contrastive (authors: how much the "
        "prompt lowers the error beyond the empty prompt), no kappa; scale 200 (the authors' later code's)")
    assert describe_reward_form(None) is None
    assert describe_reward_form(RewardSpec(family="clip", prompt="x", profile="paper")) is None
