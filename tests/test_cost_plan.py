"""The cost plan of `python -m study plan` (study/cost.py, study/model_cost.py): FLOPs, parameters,
memory, GPU-hours, and the one-line refusals of a cluster that cannot hold a sweep's reward services."""

from pathlib import Path

import pytest
import torch
from conftest import PAPER_MODEL_COSTS, ROOT
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.utils.flop_counter import FlopCounterMode

from study import cost, model_cost
from study.__main__ import main
from study.sweep import load_sweep, profile_named
from tadpol.rewards.architectures import SD21_BASE_UNET, build_paper_modules

pytestmark = PAPER_MODEL_COSTS

SWEEPS = ROOT / "sweeps"


def _params(module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.fixture(scope="module")
def real_unet():
    """SD 2.1 base's UNet on the CPU (about 3.5 GB in fp32), built once. Its weights are zeros:
    FLOPs and allocations do not depend on the values, and a random initialisation of its 865M
    parameters would be most of the build (5 s of CPU against under 2)."""
    from diffusers import UNet2DConditionModel

    with torch.device("meta"):
        unet = UNet2DConditionModel(**SD21_BASE_UNET)
    unet = unet.to_empty(device="cpu").eval().requires_grad_(False)
    for tensor in [*unet.parameters(), *unet.buffers()]:
        tensor.zero_()
    return unet


@pytest.fixture(scope="module")
def meta_sd():
    return build_paper_modules("tadpol")


def _cost_plan(sweep: str, results: Path, card: str = "h100", gpus: int = 8):
    sweep = load_sweep(SWEEPS / f"{sweep}.yaml")
    profile = sweep.profile_for(profile_named("paper"))
    return cost.cost_plan(sweep, profile, sweep.trials(profile), results, cost.Cluster.create(card, gpus))


# --- FLOPs -----------------------------------------------------------------------------------------

@pytest.mark.slow  # builds SD 2.1's full-size UNet (3.5 GB)
def test_the_unet_flops_of_the_plan_are_those_of_running_the_real_unet(real_unet, meta_sd):
    # Running the real UNet at 64x64 latents takes too long on a CPU; at 8x8 (64-pixel frames) it
    # takes a second. The small shape stands for the large one because the meta count is the same
    # code path at both (the same modules, the same ops, only the tensor sizes differ), and at the
    # small shape it equals, exactly, what FlopCounterMode counts on real tensors.
    side = 8
    x = torch.randn(1, 4, side, side)
    t = torch.full((1,), 450, dtype=torch.long)
    text = torch.randn(1, 77, 1024)
    with torch.no_grad(), sdpa_kernel(SDPBackend.MATH), FlopCounterMode(display=False) as counter:
        real_unet(x, t, encoder_hidden_states=text)
    meta_at_side = model_cost.count_flops(model_cost.unet_stage(meta_sd["unet"], side, 1).call)
    assert meta_at_side == counter.get_total_flops()
    # The plan's UNet FLOPs per frame at 512x512 frames (64x64 latents) are the meta count there.
    plan_unet = model_cost.model_cost("tadpol")
    assert plan_unet.resolution == 512
    assert plan_unet.stage_flops["unet"] == model_cost.count_flops(model_cost.unet_stage(meta_sd["unet"], 64, 1).call)
    assert 7e11 < plan_unet.stage_flops["unet"] < 9e11  # ~0.8 TFLOP per pass, as widely quoted for SD at 512


@pytest.mark.slow  # builds SD 2.1's full-size UNet (3.5 GB)
def test_a_cpu_count_without_the_math_path_drops_the_attention(real_unet):
    # Why count_flops forces SDPA's math path: on a CPU, SDPA runs a fused kernel that the counter
    # does not register, and its FLOPs vanish without a word.
    x, t, text = torch.randn(1, 4, 8, 8), torch.full((1,), 450, dtype=torch.long), torch.randn(1, 77, 1024)
    with torch.no_grad(), FlopCounterMode(display=False) as default_path:
        real_unet(x, t, encoder_hidden_states=text)
    assert default_path.get_total_flops() < model_cost.count_flops(model_cost.unet_stage(real_unet, 8, 1).call)


def test_an_attention_op_the_counter_cannot_count_is_refused():
    # The fused CPU kernel, called directly: count_flops cannot force it onto the math path.
    q = torch.randn(1, 2, 16, 8)
    with pytest.raises(RuntimeError, match="flash_attention_for_cpu"):
        model_cost.count_flops(lambda: torch.ops.aten._scaled_dot_product_flash_attention_for_cpu(q, q, q))


def test_attention_flops_are_counted_as_a_hand_count_says(meta_sd):
    # The first transformer block at 64x64 latents: 4096 tokens of width 320, 5 heads of 64.
    block = meta_sd["unet"].down_blocks[0].attentions[0].transformer_blocks[0]
    n, width, text_tokens, text_width = 64 * 64, 320, 77, 1024
    hidden = torch.empty(1, n, width, device="meta")
    text = torch.empty(1, text_tokens, text_width, device="meta")
    # Self-attention: q, k, v and output projections (2 FLOPs a multiply-add), then the scores
    # (n x n, over the width) and their weighted sum of the values.
    self_attention = 4 * 2 * n * width * width + 2 * (2 * n * n * width)
    assert model_cost.count_flops(lambda: block.attn1(hidden)) == self_attention
    # Cross-attention: keys and values from the prompt's 77 tokens.
    cross = 2 * 2 * n * width * width + 2 * 2 * text_tokens * text_width * width + 2 * (2 * n * text_tokens * width)
    assert model_cost.count_flops(lambda: block.attn2(hidden, encoder_hidden_states=text)) == cross


def test_vid_tadpol_windows_round_each_episode_up_to_whole_clips():
    from study.run import settings_for

    sweep = load_sweep(SWEEPS / "table2.yaml")
    profile = sweep.profile_for(profile_named("paper"))
    trial = next(t for t in sweep.trials(profile) if t.reward == "vid-tadpol")
    settings = settings_for(trial, profile)
    # RPO samples 2048 steps per call; Walker2d's episodes last 1000: fragments 1000, 1000, 48,
    # in 16-frame windows, the last one end-aligned: 63 windows of 1000 frames = 1008 rows.
    assert cost.window_rows_per_frame(settings, 16, 16) == (1008 + 1008 + 48) / 2048


# --- parameters ---------------------------------------------------------------------------------------

def test_parameter_counts_are_the_published_ones(meta_sd):
    # Published sizes: SD 2.x's UNet 865.9M and its VAE 83.7M (the checkpoints' unet/ and vae/). The
    # text encoder is OpenCLIP ViT-H/14's text tower cut to 23 of its 24 layers (SD 2 conditions on
    # the penultimate layer; text_encoder/config.json says num_hidden_layers 23): 340.4M, the size
    # of the checkpoint's fp32 text_encoder (1.36 GB). The 354M often quoted is the full 24-layer
    # tower, which SD 2 does not load: the published checkpoint is the figure to trust here.
    assert _params(meta_sd["unet"]) == 865_910_724
    assert _params(meta_sd["vae"]) == 83_653_863
    assert _params(meta_sd["text_encoder"]) == 340_387_840
    # OpenCLIP ViT-bigG-14: 2.54B parameters in all, 1.84B in the image tower (open_clip's table).
    big_g = build_paper_modules("clip")["clip"]
    assert abs(_params(big_g) - 2.54e9) < 0.01e9
    assert abs(_params(big_g.visual) - 1.84e9) < 0.01e9
    # OpenAI's CLIP RN50 (LIV's architecture): 102M.
    assert abs(_params(build_paper_modules("liv")["clip"]) - 102.0e6) < 0.1e6
    # The plan's weights are these counts in fp16.
    sd = model_cost.model_cost("tadpol")
    assert sd.weights_bytes == 2 * (865_910_724 + 83_653_863 + 340_387_840)


def test_both_spellings_of_the_clip_model_map_to_vit_big_g():
    from tadpol.rewards.spec import RewardSpec

    for model in ("hf-hub:laion/CLIP-ViT-bigG-14-laion2B-39B-b160k", "ViT-bigG-14/laion2b_s39b_b160k"):
        spec = RewardSpec(family="clip", prompt="a dog walking", model=model, profile="paper")
        assert model_cost.costed(spec)
        assert model_cost.model_cost_for(spec).label == "OpenCLIP ViT-bigG-14"


# --- memory ---------------------------------------------------------------------------------------------

@pytest.mark.slow  # builds SD 2.1's full-size UNet (3.5 GB)
def test_the_meta_activation_estimate_matches_the_cpu_allocations(real_unet, meta_sd):
    # The estimate tracks live tensor bytes on the meta device; on real CPU tensors the profiler's
    # allocation events give the peak independently (SDPA on a CPU is a fused kernel too).
    from torch.profiler import ProfilerActivity, profile

    side, batch = 16, 2
    estimate = model_cost.peak_activation_bytes(model_cost.unet_stage(meta_sd["unet"], side, batch).call)
    stage = model_cost.unet_stage(real_unet, side, batch)
    with torch.no_grad(), profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        out = stage.call()
    del out
    live = peak = 0
    for event in sorted(prof.events(), key=lambda e: e.time_range.start):
        live += event.self_cpu_memory_usage
        peak = max(peak, live)
    assert abs(estimate - peak) <= 0.01 * peak


# --- GPU-hours and the plan -----------------------------------------------------------------------------

def test_gpu_hours_are_flops_over_peak_times_utilisation(tmp_path):
    plan = _cost_plan("table1", tmp_path)
    # No GPU run of the reward benchmark in an empty results folder: the stated default.
    assert plan.utilisation.value == cost.ASSUMED_UTILISATION
    assert "assumed, no GPU measurement in results/" in plan.utilisation.source
    (service,) = plan.services.values()
    flops = service.cost.stage_flops
    # 3 envs x 3 seeds at 1M env steps of each TADPol method, one frame per step: the paper's
    # (one UNet pass per frame) and the authors' code's (contrastive: the empty prompt's pass too).
    assert service.frames == 18_000_000
    paper_flops = 9_000_000 * (flops["vae"] + flops["unet"])
    authors_flops = 9_000_000 * (flops["vae"] + 2 * flops["unet"])
    by_hand = (paper_flops + authors_flops) / (989.5e12 * cost.ASSUMED_UTILISATION) / 3600
    assert plan.gpu_hours == pytest.approx(by_hand, rel=1e-9)
    assert plan.scoring_hours == pytest.approx(by_hand, rel=1e-9)  # one service on one GPU


def test_service_replicas_on_the_command_line(tmp_path, capsys):
    args = ["plan", str(SWEEPS / "table1.yaml"), "--profile", "paper", "--results", str(tmp_path)]
    assert main(args + ["--service-replicas", "2"]) == 0
    out = capsys.readouterr().out
    assert "1 service(s) side by side, 2 replicas of 1 GPU each" in out
    # Table 1's one SD service, two replicas of one GPU: two GPUs, in every line that counts them.
    assert "shared by every trial), 2 replicas of 1 GPU each" in out
    assert "the services reserve 2 GPU in all" in out and "fewer GPUs than 2 unless" in out
    assert main(args + ["--service-replicas", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("--service-replicas must be a positive integer, got 0") and len(err.splitlines()) == 1
    assert not any(tmp_path.iterdir()), "a plan must write nothing"


def test_replicas_split_a_services_scoring_and_reserve_a_gpu_each(tmp_path):
    import dataclasses

    sweep = load_sweep(SWEEPS / "table1.yaml")
    one = sweep.profile_for(profile_named("paper"))
    two = dataclasses.replace(one, service_replicas=2)
    plans = [cost.cost_plan(sweep, p, sweep.trials(p), tmp_path, cost.Cluster.create("h100", 8)) for p in (one, two)]
    assert plans[1].gpu_hours == pytest.approx(plans[0].gpu_hours, rel=1e-12)  # the same work
    assert plans[1].scoring_hours == pytest.approx(plans[0].scoring_hours / 2, rel=1e-12)  # on two GPUs
    (scoring,) = [line for line in plans[1].lines() if line.startswith("- scoring:")]
    assert "1 service(s) side by side, 2 replicas of 1 GPU each" in scoring
    assert "6 of the 8 GPUs score nothing (2 replicas per service" in scoring
    with pytest.raises(cost.CapacityError, match=r"reserve 2 GPU \(2 replicas of 1 GPU each\); --gpus 1 is fewer"):
        cost.cost_plan(sweep, two, sweep.trials(two), tmp_path, cost.Cluster.create("h100", 1))


def test_a_gpu_measurement_in_results_sets_the_utilisation(tmp_path):
    # The format benchmarks/reward_service.py writes on a GPU (its unet_share note).
    (tmp_path / "gpu").mkdir()
    (tmp_path / "gpu" / "bench_reward_service.md").write_text(
        "command: benchmarks/reward_service.py --direct-only\n\nNVIDIA H100 80GB HBM3, torch threads: 1; "
        "no Ray\n\n| model | frames |\n|---|---|\n| sd21-random | 512x512 |\n\n- sd21-random: UNet alone "
        "at 512x512 (latent 64x64), batch 32: 804 GFLOP/frame, 400.0 frames/s, 321.60 TFLOP/s, 49% of "
        "the measured matmul peak 650.0 TFLOP/s\n")
    plan = _cost_plan("table1", tmp_path)
    assert plan.utilisation.value == pytest.approx(321.6 / 989.5)
    assert "measured" in plan.utilisation.source


def test_the_runs_of_a_sweep_set_its_stepping_rate(tmp_path):
    import json

    from study.run import trial_run_dir

    sweep = load_sweep(SWEEPS / "table1.yaml")
    profile = sweep.profile_for(profile_named("paper"))
    trials = sweep.trials(profile)
    ran = next(t for t in trials if t.env == "hopper" and t.reward == "tadpol")
    folder = trial_run_dir(tmp_path, profile, ran)
    folder.mkdir(parents=True)
    (folder / "metrics.jsonl").write_text("".join(json.dumps({"charts/env_steps_per_s": v}) + "\n"
                                                  for v in (50.0, 60.0, 70.0)))
    plan = cost.cost_plan(sweep, profile, trials, tmp_path, cost.Cluster.create())
    rates = {(t.trial.method, t.trial.env): t.rate.train for t in plan.trials}
    paper_form = "TADPol (paper): one frame, raw"
    assert ran.method == paper_form
    assert rates[(paper_form, "hopper")] == 60.0  # the median, for every seed of that env and method
    assert rates[(paper_form, "walker2d")] == cost.ASSUMED_ENV_STEPS_PER_S  # no runs, no benchmarks here


def test_table3_is_fifteen_million_env_steps(tmp_path):
    from study.plan import plan

    text = plan(SWEEPS / "table3.yaml", "paper", tmp_path)
    # The paper's Table 3, 4 methods, and the authors' code's TADPol: 5 x 3 seeds x 1M env steps
    # (the local-only rows, Text2Reward's oracle-like stand-in and the dog pocket model, do not run).
    assert "15,000,000 env steps in all" in text
    costs = _cost_plan("table3", tmp_path)
    assert costs.env_steps == 15_000_000
    # The dog repeats each action twice: 500k frames per trial; Text2Reward scores states, no frames.
    assert costs.frames_by_model() == {"Stable Diffusion 2.1 base": 3_000_000, "OpenCLIP ViT-bigG-14": 1_500_000,
                                       "LIV (CLIP RN50)": 1_500_000}
    assert not any(tmp_path.iterdir()), "a plan must write nothing"


def test_several_sweeps_make_one_report_written_atomically(tmp_path, capsys):
    out = tmp_path / "paper" / "plan.md"
    code = main(["plan", str(SWEEPS / "table1.yaml"), str(SWEEPS / "table3.yaml"), str(SWEEPS / "profiles.yaml"),
                 "--profile", "paper", "--results", str(tmp_path), "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    text = out.read_text()
    assert text.startswith("# plan: 2 sweep(s), profile paper, 8 x h100")
    totals = [line for line in text.splitlines() if line.startswith(("| table1 |", "| table3 |", "| **total** |"))]
    assert [line.split(" | ")[0] for line in totals] == ["| table1", "| table3", "| **total**"]
    assert "| table3 | 15 | 15,000,000 |" in text and "| **total** | 51 | 51,000,000 |" in text
    assert "## plan: sweep table1" in text and "## plan: sweep table3" in text
    assert sorted(p.name for p in out.parent.iterdir()) == ["plan.md"]  # no temporary left behind


# --- refusals --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("args, words", [
    (["sweeps/table1.yaml", "--card", "gtx999"],
     ["unknown card 'gtx999'; choose one of: h100", "t4", "rtx3080"]),
    (["sweeps/table1.yaml", "--card", "rtx3080"],
     ["reward service tadpol-reward-sd-", "Stable Diffusion 2.1 base", "needs 13.", "card rtx3080 has 10 GiB"]),
    (["sweeps/table3.yaml", "--gpus", "2"],
     ["its 3 reward service(s) reserve 3 GPU", "--gpus 2"]),
])
def test_a_cluster_that_cannot_hold_the_sweep_is_refused_in_one_line(tmp_path, capsys, args, words):
    out = tmp_path / "plan.md"
    code = main(["plan", *[str(ROOT / a) if a.startswith("sweeps/") else a for a in args],
                 "--profile", "paper", "--results", str(tmp_path), "--out", str(out)])
    captured = capsys.readouterr()
    assert code != 0
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("study: error: ")
    assert all(w in lines[0] for w in words), lines[0]
    assert not any(tmp_path.iterdir()), "nothing is written"
