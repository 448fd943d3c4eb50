"""Pocket models: caption rules, the folder round trip, scoring through TADPol's code and the service."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from tadpol.errors import TadpolError
from tadpol.rewards import RewardSpec, build
from tadpol.rewards.pocket import COMMITTED_DIR, VARIANTS, knows, resolve_model
from tadpol.rewards.pocket.backbone import previous_rows
from tadpol.rewards.pocket.captions import RULES, RootState, resolve_prompt, rules_for
from tadpol.rewards.pocket.model import POCKET_FILE, WEIGHTS_FILE, file_sha256, read_info

# --- caption rules ---------------------------------------------------------------------------------

@pytest.mark.parametrize("state, caption", [
    (RootState(height=1.25, angle=0.0, vx=1.0), "hopping forward"),
    (RootState(height=1.25, angle=0.1, vx=-0.8), "moving backward"),
    (RootState(height=1.25, angle=-0.2, vx=0.05), "standing still"),
    (RootState(height=0.60, angle=0.0, vx=1.5), "falling down"),      # too low, whatever the speed
    (RootState(height=1.20, angle=0.7, vx=0.0), "falling down"),      # tipped over
    (RootState(height=1.20, angle=0.0, vx=0.3), None),                # between still and moving
])
def test_hopper_caption_rules(state, caption):
    assert rules_for("hopper").caption(state) == caption


def test_walker_rules_have_their_own_forward_caption_and_thresholds():
    rules = rules_for("walker2d")
    assert rules.caption(RootState(1.2, 0.0, 1.0)) == "walking forward"
    # Walker2d is healthy up to |angle| < 1: a lean of 0.7 is still upright for it, not for hopper.
    assert rules.caption(RootState(1.2, 0.7, 0.0)) == "standing still"
    assert rules_for("hopper").caption(RootState(1.2, 0.7, 0.0)) == "falling down"
    assert all(len(r.describe()) == 5 for r in RULES.values() if r.env in ("hopper", "walker2d"))


def test_prompt_outside_the_captions_is_refused_with_the_list():
    captions = rules_for("hopper").captions
    aliases = dict(rules_for("hopper").aliases)
    assert resolve_prompt("jumping forward", captions, aliases) == "hopping forward"
    with pytest.raises(TadpolError) as e:
        resolve_prompt("a dog doing a backflip", captions, aliases)
    message = str(e.value)
    assert "\n" not in message
    assert all(repr(c) in message for c in captions)


def test_previous_rows_pair_each_frame_with_the_one_gap_steps_earlier():
    episodes = np.array([0, 0, 1, 0, 1, 0, 0])
    steps = np.array([10, 11, 0, 12, 1, 13, 15])
    prev = previous_rows(episodes, steps, gap=2)
    # episode 0 steps 10, 11 have no frame 2 earlier in the request: its first row; 12 -> 10,
    # 13 -> 11, 15 -> 13; episode 1 steps 0, 1 -> its first row.
    assert prev.tolist() == [0, 0, 2, 0, 2, 1, 5]


def test_validation_metrics_are_accuracy_and_contrastive_speed_correlations_by_hand():
    from types import SimpleNamespace

    from scipy.stats import spearmanr

    from tadpol.rewards.pocket.captions import rules_for
    from tadpol.rewards.pocket.model import build_scheduler
    from tadpol.rewards.pocket.train import validation_metrics

    constants = torch.tensor([-0.6, -0.2, 0.2, 0.6, 0.0])  # captions 0..3, then the empty caption

    class ConstantPerCaption(torch.nn.Module):
        def forward(self, x, t, class_labels):
            return SimpleNamespace(sample=constants[class_labels].view(-1, 1, 1, 1).expand_as(x))

    gen = torch.Generator().manual_seed(1)
    x0 = torch.rand(60, 3, 4, 4, generator=gen) * 2 - 1
    eps = torch.randn(x0.shape, generator=gen) * 0.5 + torch.linspace(-1, 1, 60).view(-1, 1, 1, 1)
    labels = np.arange(60) % 4
    vx = np.random.default_rng(0).normal(size=60) + np.linspace(-1, 1, 60)
    captions = rules_for("hopper").captions
    m = validation_metrics(ConstantPerCaption(), build_scheduler().alphas_cumprod.float(), x0, labels, {"vx": vx},
                           rules_for("hopper"), 450, eps)
    # By hand: mse_k = mean((eps - c_k)^2); contrastive reward of caption k = mse_empty - mse_k.
    mse = ((eps.flatten(1).numpy()[:, :, None] - constants.numpy()) ** 2).mean(1)
    contrastive = mse[:, 4:5] - mse[:, :4]
    assert m["accuracy"] == pytest.approx(float((mse[:, :4].argmin(1) == labels).mean()))
    forward = spearmanr(contrastive[:, 1], vx).statistic
    backward = spearmanr(contrastive[:, captions.index("moving backward")], -vx).statistic
    assert m["forward~vx"] == pytest.approx(forward, abs=1e-9)
    assert m["backward~-vx"] == pytest.approx(backward, abs=1e-9)
    assert m["score"]["accuracy"] == m["accuracy"]
    assert m["score"]["accuracy+measures"] == pytest.approx((m["accuracy"] + forward + backward) / 3)
    assert abs(forward) > 0.3 and 0 < m["accuracy"] < 1  # the eps trend makes the checks non-trivial


@pytest.mark.parametrize("field,value,message", [
    ("validation_frames", -1, "validation_frames"), ("validate_every", 0, "validate_every"),
    ("ema_decay", 1.0, "ema_decay"), ("ema_decay", -0.1, "ema_decay"), ("selection", "loss", "selection"),
    ("resolution", 30, "resolution must be a multiple of 4"), ("resolution", 0, "resolution")])
def test_a_bad_recipe_is_refused_in_one_line(field, value, message):
    from tadpol.errors import TadpolError
    from tadpol.rewards.pocket.train import PocketRecipe

    with pytest.raises(TadpolError, match=message) as info:
        PocketRecipe(env="hopper", **{field: value})
    assert "\n" not in str(info.value)


def test_the_learning_rate_is_a_cosine_over_the_steps_whatever_the_clock():
    """lr 0.002 down to 0.1 of it over 400 steps: 0.002 at step 0, 0.0002 + 0.0018 / 2 halfway,
    0.0002 at the end; the time budget does not enter (a recipe makes the same weights on any
    machine fast enough to finish it)."""
    from tadpol.rewards.pocket.train import PocketRecipe, learning_rate

    recipe = PocketRecipe(env="dog-stand", max_steps=400, lr=0.002, lr_final_fraction=0.1)
    assert learning_rate(recipe, 0) == pytest.approx(0.002)
    assert learning_rate(recipe, 200) == pytest.approx(0.0002 + 0.0018 / 2)
    assert learning_rate(recipe, 100) == pytest.approx(0.0002 + 0.0018 * (1 + np.cos(np.pi / 4)) / 2)
    assert learning_rate(recipe, 400) == pytest.approx(0.0002)
    slow = PocketRecipe(env="dog-stand", max_steps=400, lr=0.002, lr_final_fraction=0.1, budget_s=1.0)
    assert [learning_rate(slow, k) for k in (0, 100, 399)] == [learning_rate(recipe, k) for k in (0, 100, 399)]


# --- a pocket model trained here, for a few seconds ------------------------------------------------

@pytest.fixture(scope="module")
def pocket_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("pocket") / "hopper-pair"
    # A fresh process: it renders (one GL context per process, see pocket/data.py).
    done = subprocess.run(
        [sys.executable, "-m", "tadpol.cli", "models", "pocket", "--env", "hopper", "--variant", "pair",
         "--frames", "200", "--budget-s", "60", "--max-steps", "12", "--threads", "1", "--camera", "raised",
         "--resolution", "16", "--validation-frames", "50", "--validate-every", "5",
         "--out", str(out)],
        capture_output=True, text=True, timeout=600, env=dict(os.environ, MUJOCO_GL="egl"))
    assert done.returncode == 0, done.stderr[-2000:]
    assert "hopping forward" in done.stdout  # the caption rules are printed with the model
    return out


@pytest.mark.slow
def test_trained_folder_reloads_by_path_and_matches_its_card(pocket_dir):
    info = read_info(pocket_dir)
    assert info.kind == "pocket" and info.variant == "pair" and info.env == "hopper"
    assert info.weights_sha256 == file_sha256(pocket_dir / WEIGHTS_FILE)
    assert info.command.startswith("tadpol models pocket --env hopper --variant pair")
    assert info.extra["steps"] == 12
    # Validated at steps 5, 10 and the last; the weights kept are the best score's (first on ties),
    # the score being the mean of accuracy and the two contrastive speed correlations (the default).
    curve = info.extra["validation_curve"]
    assert [c["step"] for c in curve] == [5, 10, 12] and info.extra["selection"] == "accuracy+measures"
    for c in curve:
        speed = [0.0 if np.isnan(c[k]) else c[k] for k in ("forward~vx", "backward~-vx")]
        assert c["score"] == pytest.approx((c["accuracy"] + sum(speed)) / 3, abs=2e-4)
    best = max(curve, key=lambda c: (c["score"], -c["step"]))
    assert info.extra["selected_step"] == best["step"] and info.extra["validation_kept"] == best
    best_step = best["step"]
    assert info.camera == "raised" and "--camera raised" in info.command
    assert info.resolution == 16 and "--resolution 16" in info.command
    card = (pocket_dir / "README.md").read_text()
    assert info.weights_sha256 in card and info.command in card
    assert "falling down" in card and "torso height" in card  # data and caption rules
    assert f"weights kept: step {best_step} of 12" in card and "## Validation" in card
    assert "exponential moving average of the trained ones (decay 0.99)" in card
    assert "cosine to 0.0002 over 12 steps), class-balanced" in card and "stopped by" not in card  # it ran them all


@pytest.mark.slow
def test_runs_scored_by_a_pocket_model_render_from_its_camera_at_its_resolution(pocket_dir):
    from tadpol.agents.train import reward_env_options

    spec = RewardSpec(family="tadpol", prompt="hopping forward", model=str(pocket_dir))
    # The model was trained on frames rendered at 16 x 16: a run renders at that size, not the
    # profile's (resizing 32 or 64 to 16 is not what it saw).
    assert reward_env_options({"size": 32}, spec) == {"size": 16, "camera": "raised", "render": True,
                                                      "state": False}
    assert reward_env_options({"camera": "raised"}, spec)["camera"] == "raised"
    with pytest.raises(TadpolError, match="trained on frames from camera 'raised'; this run renders from 'track'"):
        reward_env_options({"camera": "track"}, spec)
    # Other rewards keep the view asked for (or the env's default).
    assert "camera" not in reward_env_options({}, None)
    assert reward_env_options({"camera": "side"}, RewardSpec(family="stub", prompt="x"))["camera"] == "side"


def _frames(n, seed=0, size=48):
    return np.random.default_rng(seed).integers(0, 256, (n, size, size, 3), dtype=np.uint8)


@pytest.mark.slow
def test_reward_equals_the_formula_computed_by_hand(pocket_dir):
    from diffusers import DDPMScheduler, UNet2DModel

    info = read_info(pocket_dir)
    spec = RewardSpec(family="tadpol", prompt="hopping forward", model=str(pocket_dir), noise_level=450,
                      schedule="per-frame", seed=3)
    model = build(spec)
    frames, episodes, steps = _frames(6), np.array([0, 0, 0, 1, 1, 1]), np.array([0, 1, 5, 0, 4, 8])
    rewards = model.score(frames, episodes, steps)

    # By hand: the diffusers pieces loaded on their own, the pair built from frame indices.
    unet = UNet2DModel.from_pretrained(pocket_dir / "unet").eval()
    abar = DDPMScheduler.from_pretrained(pocket_dir / "scheduler").alphas_cumprod[450]
    x = torch.nn.functional.interpolate(torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 127.5 - 1,
                                        size=(16, 16), mode="bilinear", antialias=True, align_corners=False)
    gap = info.frame_gap  # 4: row 2 (step 5) pairs with step 1 (row 1), row 5 (step 8) with step 4 (row 4)
    before = x[[0, 0, 1, 3, 3, 4]]
    x = torch.cat([before, x], 1)
    eps = model.noise_for(episodes, steps)
    with torch.no_grad():
        pred = unet(abar.sqrt() * x + (1 - abar).sqrt() * eps, torch.full((6,), 450),
                    class_labels=torch.full((6,), 1)).sample
    mse = (pred - eps).pow(2).flatten(1).mean(1).numpy()
    assert gap == 4
    np.testing.assert_allclose(rewards, np.exp(-info.default_kappa * mse), rtol=1e-4)


def test_contrastive_uses_the_empty_caption():
    # A committed single-frame model: trained, so its captions move its predictions well beyond
    # float rounding, and its input is the frame alone, easy to rebuild by hand.
    from diffusers import DDPMScheduler, UNet2DModel

    folder = COMMITTED_DIR / "hopper-frame"
    info = read_info(folder)
    spec = RewardSpec(family="tadpol", prompt="moving backward", model=str(folder), contrastive=True,
                      schedule="per-frame", seed=1, noise_level=450, options={"contrastive_form": "raw"})
    model = build(spec)
    frames, keys = _frames(4), (np.zeros(4, int), np.arange(4))
    errors = model.errors(frames, *keys)
    np.testing.assert_array_equal(
        model.score(frames, *keys),
        (errors.mse_uncond.astype(np.float64) - errors.mse_cond.astype(np.float64)).astype(np.float32))

    # By hand, the UNet at every label: the unconditional errors are the empty caption's (the label
    # after the captions), the conditional ones the prompt's, and no other label gives either.
    unet = UNet2DModel.from_pretrained(folder / "unet").eval()
    abar = DDPMScheduler.from_pretrained(folder / "scheduler").alphas_cumprod[450]
    x = torch.nn.functional.interpolate(torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 127.5 - 1,
                                        size=(info.resolution,) * 2, mode="bilinear", antialias=True,
                                        align_corners=False)
    eps = model.noise_for(*keys)
    with torch.no_grad():
        noisy = abar.sqrt() * x + (1 - abar).sqrt() * eps
        mse_of_label = [(unet(noisy, torch.full((4,), 450), class_labels=torch.full((4,), label)).sample - eps)
                        .pow(2).flatten(1).mean(1).numpy() for label in range(len(info.captions) + 1)]
    empty, prompt = len(info.captions), info.captions.index("moving backward")
    np.testing.assert_allclose(errors.mse_uncond, mse_of_label[empty], rtol=1e-4)
    np.testing.assert_allclose(errors.mse_cond, mse_of_label[prompt], rtol=1e-4)
    for label, mse in enumerate(mse_of_label):
        if label != empty:
            assert not np.allclose(errors.mse_uncond, mse, rtol=1e-4), f"label {label} is not the empty caption"


@pytest.mark.slow
def test_sigmoid_contrastive_scale_comes_from_the_card_unless_given(pocket_dir):
    info = read_info(pocket_dir)
    assert info.default_contrastive_scale > 0
    base = dict(family="tadpol", model=str(pocket_dir), schedule="per-frame", seed=1, prompt="hopping forward",
                contrastive=True)
    frames, keys = _frames(4), (np.zeros(4, int), np.arange(4))
    for options, scale in (({"contrastive_form": "sigmoid"}, info.default_contrastive_scale),
                           ({"contrastive_form": "sigmoid", "contrastive_scale": 7.0}, 7.0)):
        model = build(RewardSpec(options=options, **base))
        d = model.errors(frames, *keys).mse_uncond - model.errors(frames, *keys).mse_cond
        np.testing.assert_allclose(model.score(frames, *keys), 1 / (1 + np.exp(-scale * d)), rtol=1e-5)


@pytest.mark.slow
def test_unknown_prompt_is_one_line_listing_the_captions(pocket_dir):
    with pytest.raises(TadpolError) as e:
        build(RewardSpec(family="tadpol", prompt="a dog walking", model=str(pocket_dir)))
    assert "'hopping forward'" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.slow
def test_service_scores_exactly_like_the_in_process_model(pocket_dir, local_ray):
    from tadpol.service import RewardClient

    spec = RewardSpec(family="tadpol", prompt="standing still", model=str(pocket_dir), contrastive=True)
    frames, episodes, steps = _frames(9, seed=4), np.repeat([0, 1, 2], 3), np.tile([0, 1, 2], 3)
    alone = build(spec).score(frames, episodes, steps)
    served = RewardClient(spec).score(frames, episodes, steps)
    # Same weights, same chunk shape, another process: bit for bit (the noise is keyed, the
    # network calls have one fixed shape).
    np.testing.assert_array_equal(served, alone)


# --- the committed models ------------------------------------------------------------------------

COMMITTED = sorted(p for p in COMMITTED_DIR.glob("*") if (p / POCKET_FILE).is_file())


def test_the_committed_hopper_models_exist():
    assert {p.name for p in COMMITTED} >= {f"hopper-{v}" for v in VARIANTS}


@pytest.mark.parametrize("folder", COMMITTED, ids=lambda p: p.name)
def test_committed_weights_match_their_card_and_name_the_command(folder):
    info = read_info(folder)
    assert file_sha256(folder / WEIGHTS_FILE) == info.weights_sha256
    assert info.command.startswith(f"tadpol models pocket --env {info.env}")
    card = (folder / "README.md").read_text()
    assert info.command in card and info.weights_sha256 in card


def test_weights_that_do_not_match_the_card_are_refused_at_load(tmp_path):
    import shutil

    folder = tmp_path / "hopper-frame"
    shutil.copytree(COMMITTED_DIR / "hopper-frame", folder)
    spec = RewardSpec(family="tadpol", prompt="hopping forward", model=str(folder))
    build(spec)  # the copy, as committed, loads
    command = read_info(folder).command
    # One weight changed in its last byte: the file still loads as a UNet, only the hash tells.
    weights = folder / WEIGHTS_FILE
    changed = bytearray(weights.read_bytes())
    changed[-1] ^= 0xFF
    weights.write_bytes(bytes(changed))
    with pytest.raises(TadpolError) as refused:
        build(spec)
    message = str(refused.value)
    assert "does not match the sha256" in message and command in message and "\n" not in message
    # A card that names no hash cannot vouch for its weights either.
    card = json.loads((folder / POCKET_FILE).read_text())
    card["weights_sha256"] = ""
    (folder / POCKET_FILE).write_text(json.dumps(card))
    with pytest.raises(TadpolError, match="names no weights_sha256") as refused:
        build(spec)
    assert "\n" not in str(refused.value)


def test_pocket_model_name_resolves_per_env_and_sweeps_use_it_where_it_knows_the_prompt():
    from study.sweep import SWEEPS_DIR, load_sweep, profile_named

    assert resolve_model("pocket", "hopper") == str(COMMITTED_DIR / "hopper-pair")
    assert resolve_model("some/hub-id", "hopper") == "some/hub-id"
    # The advice a missing model gets is a command that runs: the model of the env it is shared
    # from, and no command at all where no caption rules exist (the CLI would refuse the env).
    with pytest.raises(TadpolError, match=r"make one with: tadpol models pocket --env dog-stand --variant frame$"):
        resolve_model("pocket:frame", "dog-walk")
    with pytest.raises(TadpolError, match=r"caption rules for dog-stand, hopper, walker2d only") as refused:
        resolve_model("pocket", "inverted-double-pendulum")
    assert "tadpol models pocket" not in str(refused.value)
    assert knows("hopper", "a one-legged stick figure jumping forward over a grid floor")
    assert not knows("hopper", "try your best")

    local = profile_named("local")
    table1 = {(t.env, t.method): t for t in load_sweep(SWEEPS_DIR / "table1.yaml").trials(local)}
    paper_form = "TADPol (paper): one frame, raw"
    assert table1[("hopper", paper_form)].reward_options.get("model") == "pocket:frame"
    assert table1[("hopper", "TADPol variant: two frames, contrastive sigmoid")].reward_options.get("model") \
        == "pocket:pair"
    assert "model" not in table1[("inverted-double-pendulum", paper_form)].reward_options
    # A variant restricted to envs with a pocket model has no trial elsewhere.
    assert ("inverted-double-pendulum", "TADPol variant: two frames, contrastive sigmoid") not in table1
    # A method whose prompts the pocket model does not all know keeps one model for all of them.
    prompts = {t.prompt: t for t in load_sweep(SWEEPS_DIR / "prompts.yaml").trials(local)}
    assert "model" not in prompts["hopping forward"].reward_options
    assert "model" not in prompts["try your best"].reward_options
    pocket = {(t.method, t.prompt): t for t in load_sweep(SWEEPS_DIR / "pocket.yaml").trials(local)}
    assert all(t.reward_options.get("model") == "pocket" for (m, _), t in pocket.items() if m != "Environment Reward")
    # The paper profile never substitutes.
    paper = {(t.env, t.method): t for t in load_sweep(SWEEPS_DIR / "table1.yaml").trials(profile_named("paper"))}
    assert "model" not in paper[("hopper", paper_form)].reward_options
    # ... and a local-only variant has no paper-profile trial.
    assert not any("two frames" in method for _, method in paper)


def test_a_remade_pocket_model_makes_its_trials_new(tmp_path, monkeypatch):
    # `make pocket` rewrites models/pocket/ENV-VARIANT in place: a finished trial on the old
    # weights must not count as finished (or be resumed) on the new ones.
    import shutil

    import tadpol.rewards.pocket as pocket
    from study.sweep import Trial

    shutil.copytree(COMMITTED_DIR / "hopper-pair", tmp_path / "hopper-pair")
    monkeypatch.setattr(pocket, "COMMITTED_DIR", tmp_path)
    trial = Trial("s", "hopper", "TADPol", "tadpol", "hopping forward", 0, 100, "rpo", {"model": "pocket"}, {})
    explicit = Trial("s", "hopper", "TADPol", "tadpol", "hopping forward", 0, 100, "rpo", {"model": "/some/dir"}, {})
    before, before_explicit = trial.trial_id, explicit.trial_id
    card = tmp_path / "hopper-pair" / POCKET_FILE
    data = json.loads(card.read_text())
    data["weights_sha256"] = "0" * 64
    card.write_text(json.dumps(data))
    assert trial.trial_id != before
    assert explicit.trial_id == before_explicit  # other models are keyed by their name alone
