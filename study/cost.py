"""What a sweep will cost on a GPU cluster, before anything runs: `python -m study plan ... --card`.

    python -m study plan sweeps/table3.yaml --profile paper --gpus 8 --card h100

Per reward service (one per reward model, tadpol.service) and per sweep:

    frames scored   per trial: env steps / action repeat (one rendered frame per agent step)
    FLOPs           frames x FLOPs per frame of the family's paper architecture, counted on the
                    meta device (study/model_cost.py: shapes only, so a 2.5B-parameter model
                    costs nothing to count)
    memory          weights (parameters x dtype bytes) + the peak of live activations at the
                    service's batch + a fixed runtime allowance, against the card's memory
    GPU-hours       FLOPs / (card's fp16 dense peak x utilisation)
    wall-clock      the larger of the scoring time (each service on its own GPU) and the
                    env-stepping time (the trials, as many at once as the cluster's CPUs allow)

Every assumption the numbers rest on is printed with them (`NOTES`, `CostPlan.lines`).
"""

from __future__ import annotations

import heapq
import json
import math
import re
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from tadpol.agents.registry import agent_named
from tadpol.errors import TadpolError, choices_error

if TYPE_CHECKING:
    from study.model_cost import ModelCost

# --- the cluster -----------------------------------------------------------------------------------

DEFAULT_CARD = "h100"
DEFAULT_GPUS = 8
# CPUs per GPU when --cpus is not given: a cloud 8-GPU node (AWS p5.48xlarge: 192 vCPUs for 8 H100).
CPUS_PER_GPU = 24
# The share of the card's fp16 dense peak a reward model is assumed to reach when no GPU run of
# benchmarks/reward_service.py is in results/ (a batched fp16 UNet with its convolutions, norms and
# attention typically reaches a third or so of the tensor-core peak).
ASSUMED_UTILISATION = 0.35
# Memory beside weights and activations: the CUDA context, cuBLAS/cuDNN workspaces, the caching
# allocator's fragmentation, the service's per-request buffers.
RUNTIME_GIB = 1.0
# Env steps per second per trial when results/ has neither runs nor benchmarks to read it from.
ASSUMED_ENV_STEPS_PER_S = 100.0

GIB = 2 ** 30


@dataclass(frozen=True)
class Card:
    label: str
    memory_gib: float        # the vendor's "GB" of GPU memory (HBM and GDDR capacities are binary)
    fp16_tflops: float       # dense fp16 tensor-core peak (no sparsity; FP32 accumulate, as torch uses)
    device_names: str        # regex on torch.cuda.get_device_name(): which measurements are this card


# Published figures, from each vendor datasheet or architecture whitepaper:
#   NVIDIA H100 Tensor Core GPU datasheet (SXM5: 80 GB, FP16 tensor 1,979 TFLOPS with sparsity)
#   NVIDIA H200 Tensor Core GPU datasheet (SXM: 141 GB, FP16 tensor 1,979 TFLOPS with sparsity)
#   NVIDIA A100 Tensor Core GPU datasheet (40 / 80 GB, FP16 tensor 312 TFLOPS, 624 with sparsity)
#   NVIDIA L40S datasheet (48 GB GDDR6, FP16 tensor 362.05 TFLOPS, 733 with sparsity)
#   NVIDIA A10 Tensor Core GPU datasheet (24 GB GDDR6, FP16 tensor 125 TFLOPS, 250 with sparsity)
#   NVIDIA T4 Tensor Core GPU datasheet (16 GB GDDR6, FP16/FP32 mixed precision 65 TFLOPS)
#   NVIDIA Ada Lovelace GPU architecture whitepaper, RTX 4090 (24 GB GDDR6X, FP16 tensor with FP32
#     accumulate 165.2 TFLOPS, 330.4 with sparsity)
#   NVIDIA Ampere GA102 GPU architecture whitepaper, RTX 3080 (10 GB GDDR6X, FP16 tensor with FP32
#     accumulate 59.5 TFLOPS, 119 with sparsity)
CARDS = {
    "h100": Card("NVIDIA H100 SXM", 80, 989.5, r"H100(?!.*PCIe)"),
    "h200": Card("NVIDIA H200 SXM", 141, 989.5, r"H200"),
    "a100-80": Card("NVIDIA A100 80GB", 80, 312, r"A100.*80GB"),
    "a100-40": Card("NVIDIA A100 40GB", 40, 312, r"A100(?!.*80GB)"),
    "l40s": Card("NVIDIA L40S", 48, 362.05, r"L40S"),
    "a10": Card("NVIDIA A10", 24, 125, r"\bA10\b"),
    "t4": Card("NVIDIA T4", 16, 65, r"\bT4\b"),
    "rtx4090": Card("NVIDIA GeForce RTX 4090", 24, 165.2, r"RTX 4090"),
    "rtx3080": Card("NVIDIA GeForce RTX 3080", 10, 59.5, r"RTX 3080(?! Ti)"),
}


def card_named(name: str) -> Card:
    if name not in CARDS:
        raise choices_error("card", name, CARDS)
    return CARDS[name]


class CapacityError(TadpolError):
    """A sweep whose reward services do not fit the cluster asked for: refused before anything runs."""


@dataclass(frozen=True)
class Cluster:
    card_name: str
    gpus: int
    cpus: int

    @classmethod
    def create(cls, card: str = DEFAULT_CARD, gpus: int = DEFAULT_GPUS, cpus: int | None = None) -> Cluster:
        card_named(card)
        if isinstance(gpus, bool) or not isinstance(gpus, int) or gpus < 0:
            raise TadpolError(f"--gpus must be 0 or more, got {gpus!r}")
        cpus = max(gpus, 1) * CPUS_PER_GPU if cpus is None else cpus
        if isinstance(cpus, bool) or not isinstance(cpus, int) or cpus < 1:
            raise TadpolError(f"--cpus must be 1 or more, got {cpus!r}")
        return cls(card, gpus, cpus)

    @property
    def card(self) -> Card:
        return CARDS[self.card_name]


# --- frames and FLOPs per trial ---------------------------------------------------------------------

def action_repeat(settings) -> int:
    return int(settings.env_options.get("action_repeat", 1))


def frames_scored(settings) -> int:
    """Frames a trial's reward service scores: one per agent step (the frame o_{t+1}; the dog's
    action repeat makes 1M env steps 500k agent steps), none for a state or ground-truth reward,
    none in evaluation (its runners never relabel and render nothing)."""
    spec = settings.spec
    if spec is None or spec.input_kind != "frames":
        return 0
    return math.ceil(settings.steps / action_repeat(settings))


def frames_per_call(settings) -> int:
    """Agent steps an env runner's sample() returns, scored as one request (tadpol.agents.relabel)."""
    hp = settings.hyperparameters
    return int(hp["num_envs"]) * int(hp["rollout_steps"])


def episode_limit(settings) -> int:
    """An episode's time limit in agent steps."""
    if settings.env.startswith("dog-"):
        from tadpol.envs.dog import CONTROL_STEPS_PER_EPISODE

        return int(settings.env_options.get("time_limit") or CONTROL_STEPS_PER_EPISODE // action_repeat(settings))
    import gymnasium as gym

    from tadpol.envs.gym_mujoco import GYM_TASKS

    version = settings.env_options.get("version", "v5")
    return int(settings.env_options.get("max_episode_steps")
               or gym.spec(f"{GYM_TASKS[settings.env].gym_name}-{version}").max_episode_steps)


def window_rows_per_frame(settings, clip_length: int, stride: int) -> float:
    """Frame rows the video UNet computes per frame scored: each episode fragment of a request is
    cut into windows (tadpol.rewards.video_reward.window_bounds), the last one end-aligned, so a
    fragment costs its length rounded up to whole windows. Fragments taken as whole episodes at
    the time limit (a call of 2048 steps of 1000-step episodes: 1000, 1000, 48)."""
    from tadpol.rewards.video_reward import window_bounds

    call, limit = frames_per_call(settings), episode_limit(settings)
    fragments = [limit] * (call // limit) + ([call % limit] if call % limit else [])
    rows = sum(b - a for n in fragments for a, b in window_bounds(n, clip_length, stride))
    return rows / call


def flops_per_frame(spec, settings, cost: ModelCost) -> float:
    """FLOPs of one frame scored for this trial's spec: the VAE encoder once, the UNet once, or
    twice when contrastive (the empty prompt's pass); the video UNet on its windows."""
    if spec.family in ("tadpol", "vid-tadpol"):
        passes = 2 if spec.contrastive else 1
        unet_rows = 1.0
        if spec.family == "vid-tadpol":
            from tadpol.rewards.options import parse_options

            stride = parse_options(spec.family, spec.options).stride or cost.clip_length
            unet_rows = window_rows_per_frame(settings, cost.clip_length, stride)
        return cost.stage_flops["vae"] + passes * unet_rows * cost.stage_flops["unet"]
    return float(cost.stage_flops["image"])


# --- measurements in results/ -------------------------------------------------------------------------

def markdown_tables(text: str) -> list[list[dict]]:
    """The pipe tables of a markdown text, each a list of {header: cell} rows."""
    tables, block = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            block.append([cell.strip() for cell in line.strip().strip("|").split("|")])
            continue
        if len(block) > 2:
            tables.append([dict(zip(block[0], row)) for row in block[2:]])
        block = []
    return tables


def _bench_files(results: Path, name: str, profile: str) -> list[Path]:
    """results/*/NAME, the profile's own folder first."""
    files = sorted(Path(results).glob(f"*/{name}"))
    return sorted(files, key=lambda p: p.parent.name != profile)


def _number(cell) -> float | None:
    try:
        return float(str(cell).replace(",", "").split()[0])
    except (ValueError, IndexError):
        return None


_UNET_LINE = re.compile(r"UNet alone at (\d+)x\d+ .*?: [\d.e+]+ GFLOP/frame, [\d.]+ frames/s, ([\d.]+) TFLOP/s"
                        r"(?:, (\d+)% of the measured matmul peak)?")


@dataclass(frozen=True)
class Utilisation:
    value: float
    source: str


def utilisation_from_results(results: Path, cluster: Cluster, profile: str) -> Utilisation:
    """The UNet's share of its card's fp16 peak in a GPU run of benchmarks/reward_service.py
    (results/*/bench_reward_service.md), or ASSUMED_UTILISATION. The share is of the datasheet
    peak of the card measured on when its name is a known card, else of the measured matmul peak."""
    found = []
    for path in _bench_files(results, "bench_reward_service.md", profile):
        text = path.read_text()
        device = next((line.split(",")[0] for line in text.splitlines() if ", torch threads:" in line), "CPU")
        if device == "CPU":
            continue
        for match in _UNET_LINE.finditer(text):
            side, tflops, share = int(match.group(1)), float(match.group(2)), match.group(3)
            card = next((name for name, c in CARDS.items() if re.search(c.device_names, device)), None)
            if card is not None:
                value = tflops / CARDS[card].fp16_tflops
                what = f"{tflops:g} TFLOP/s of {card}'s {CARDS[card].fp16_tflops:g}"
            elif share is not None:
                value, what = int(share) / 100, f"{share}% of the measured matmul peak"
            else:
                continue
            found.append((card == cluster.card_name, side, value,
                          f"measured: {path.parent.name}/{path.name}, {device}, UNet at {side}x{side}: {what}"
                          + ("" if card == cluster.card_name else f"; applied to {cluster.card_name}")))
    if not found:
        return Utilisation(ASSUMED_UTILISATION, "assumed, no GPU measurement in results/")
    # The chosen card's measurement first, then the largest frames (the paper's are 512).
    _, _, value, source = max(found, key=lambda f: (f[0], f[1]))
    return Utilisation(value, source)


@dataclass(frozen=True)
class SteppingRate:
    train: float        # env steps/s of a training trial (acting, learning, rendering)
    evaluation: float   # env steps/s of its evaluation episodes (acting only, no rendering)
    source: str


def stepping_rate(peers: list, settings, profile, results: Path) -> SteppingRate:
    """A trial's env steps per second: the runs of its peers (the sweep's trials of the same env
    and method, itself included) under this profile, the median of their metrics.jsonl's
    charts/env_steps_per_s; else the CPU benchmarks in results/ (the agent's speed plus, for a
    frame reward, rendering a frame per agent step); else ASSUMED_ENV_STEPS_PER_S."""
    from study.run import trial_run_dir

    evaluation = _evaluation_rate(settings, results, profile.name)
    rates = []
    for peer in peers:
        metrics = trial_run_dir(results, profile, peer) / "metrics.jsonl"
        if metrics.exists():
            rates += [row["charts/env_steps_per_s"] for row in map(json.loads, metrics.read_text().splitlines())
                      if isinstance(row.get("charts/env_steps_per_s"), (int, float))]
    if rates:
        return SteppingRate(statistics.median(rates), evaluation[0],
                            f"measured: {len(rates)} iterations of this sweep's runs; evaluation: {evaluation[1]}")
    base = _agent_rate(settings, results, profile.name)
    if base is None:
        return SteppingRate(ASSUMED_ENV_STEPS_PER_S, ASSUMED_ENV_STEPS_PER_S,
                            f"assumed {ASSUMED_ENV_STEPS_PER_S:g} env steps/s, no measurement in results/")
    seconds, source = 1.0 / base[0], base[1]
    if settings.env_options.get("render"):
        render = _render_rate(settings.env, int(settings.env_options.get("size", profile.frame_size)),
                              results, profile.name)
        if render is not None:
            seconds += 1.0 / (render[0] * action_repeat(settings))  # one frame per agent step
            source += f" + {render[1]}"
        else:
            source += " (no rendering benchmark in results/: rendering not counted)"
    return SteppingRate(1.0 / seconds, evaluation[0], source + f"; evaluation: {evaluation[1]}")


def _benchmark_rows(settings, results: Path, profile: str):
    """(path, row) of every row of the agent's speed benchmark (Agent.speed_benchmark) that matches
    the trial, newest source first (_bench_files)."""
    bench = agent_named(settings.agent).speed_benchmark(settings)
    for path in _bench_files(results, bench.file, profile):
        for table in markdown_tables(path.read_text()):
            for row in table:
                if all(row.get(k) == v for k, v in bench.match.items()):
                    yield bench, path, row


def _agent_rate(settings, results: Path, profile: str) -> tuple[float, str] | None:
    """(env steps/s, source) of the agent without rendering: its speed benchmark's row
    (bench_tdmpc.md's row of the trial's TD-MPC preset, or bench_train.md's tadpol-gt row: RPO
    on Gymnasium Hopper)."""
    for bench, path, row in _benchmark_rows(settings, results, profile):
        if _number(row.get("env steps/s")):
            return (_number(row["env steps/s"]),
                    f"{path.parent.name}/{path.name} {bench.label.format(device=row.get('device'))}")
    return None


def _evaluation_rate(settings, results: Path, profile: str) -> tuple[float, str]:
    """(env steps/s, source) of evaluation episodes: a planning agent's (TD-MPC's) env step and
    planning (no update); otherwise (RPO) the training speed without rendering (an upper bound on
    its cost: no learning in evaluation)."""
    if agent_named(settings.agent).speed_benchmark(settings).planning_columns:
        for _, path, row in _benchmark_rows(settings, results, profile):
            step, plan = _number(row.get("env step ms")), _number(row.get("planning ms"))
            if step and plan:
                return (1000.0 * action_repeat(settings) / (step + plan),
                        f"{path.parent.name}/{path.name} env step + planning ms")
        return ASSUMED_ENV_STEPS_PER_S, f"assumed {ASSUMED_ENV_STEPS_PER_S:g} env steps/s"
    base = _agent_rate(settings, results, profile)
    if base is None:
        return ASSUMED_ENV_STEPS_PER_S, f"assumed {ASSUMED_ENV_STEPS_PER_S:g} env steps/s"
    return base[0], "the training speed without rendering"


def _render_rate(env: str, size: int, results: Path, profile: str) -> tuple[float, str] | None:
    """(frames/s, source) of bench_render.md's default renderer for the env, at the largest size
    measured up to the frame size (else the smallest measured)."""
    for path in _bench_files(results, "bench_render.md", profile):
        for table in markdown_tables(path.read_text()):
            rows = [(int(_number(r["size"].split("^")[0])), _number(r.get("ours, fast (default)")))
                    for r in table if r.get("env") == env and r.get("size")]
            rows = [(side, fps) for side, fps in rows if fps]
            if rows:
                below = [r for r in rows if r[0] <= size]
                side, fps = max(below) if below else min(rows)
                return fps, f"rendering {env} at {side}^2 ({path.parent.name}/{path.name}; frames are {size}^2)"
    return None


# --- the plan -----------------------------------------------------------------------------------------

@dataclass
class ServiceCost:
    name: str
    spec: object
    cost: ModelCost | None            # None: a stand-in model, not costed
    trials: int = 0
    frames: int = 0
    flops: float = 0.0
    gpu_hours: float = 0.0


@dataclass
class TrialCost:
    trial: object
    frames: int
    eval_env_steps: int
    rate: SteppingRate

    @property
    def stepping_hours(self) -> float:
        return (self.trial.steps / self.rate.train + self.eval_env_steps / self.rate.evaluation) / 3600


@dataclass
class CostPlan:
    sweep: str
    profile: object
    cluster: Cluster
    utilisation: Utilisation
    services: dict = field(default_factory=dict)   # name -> ServiceCost
    trials: list = field(default_factory=list)     # TrialCost
    concurrent: int = 1

    @property
    def env_steps(self) -> int:
        return sum(t.trial.steps for t in self.trials)

    @property
    def flops(self) -> float:
        return sum(s.flops for s in self.services.values())

    @property
    def gpu_hours(self) -> float:
        return sum(s.gpu_hours for s in self.services.values())

    @property
    def scoring_hours(self) -> float:
        """Wall-clock of the scoring: the services score side by side, each one actor per replica
        on one GPU (its cuda:0; a reservation above one GPU leaves the rest idle, one below shares
        a card), its replicas splitting its frames evenly."""
        share = min(self.profile.service_gpus, 1.0) or 1.0
        replicas = self.profile.service_replicas
        return max((s.gpu_hours / share / replicas for s in self.services.values()), default=0.0)

    @property
    def stepping_hours(self) -> float:
        """Wall-clock of the env stepping: trials started longest first on `concurrent` slots."""
        slots = [0.0] * self.concurrent
        for hours in sorted((t.stepping_hours for t in self.trials), reverse=True):
            heapq.heappush(slots, heapq.heappop(slots) + hours)
        return max(slots, default=0.0)

    @property
    def wall_hours(self) -> float:
        return max(self.scoring_hours, self.stepping_hours)

    def frames_by_model(self) -> dict:
        """{paper model, or STAND_INS: frames scored}."""
        out = {}
        for s in self.services.values():
            model = s.cost.label if s.cost is not None else STAND_INS
            out[model] = out.get(model, 0) + s.frames
        return out

    def lines(self) -> list[str]:
        """The plan's cost section (markdown)."""
        card, cluster, profile = self.cluster.card, self.cluster, self.profile
        out = [f"cost on {cluster.gpus} x {cluster.card_name} ({card.label}: {card.memory_gib:g} GiB, "
               f"{card.fp16_tflops:g} TFLOP/s fp16 dense peak), {cluster.cpus} CPUs; utilisation "
               f"{self.utilisation.value:.2f} of the peak ({self.utilisation.source})", ""]
        if self.services:
            out += ["| service | model | trials | frames scored | GFLOP per frame | PFLOP | GPU-hours | "
                    "weights GiB | activations GiB | needs GiB |",
                    "|---|---|---|---|---|---|---|---|---|---|"]
            for s in self.services.values():
                if s.cost is None:
                    out.append(f"| {s.name} | {s.spec.family}: stand-in model, not costed | {s.trials} | "
                               f"{s.frames:,} | - | - | - | - | - | - |")
                    continue
                c = s.cost
                stages = " + ".join(f"{c.stage_names[k]} {c.stage_flops[k] / 1e9:,.0f}" for k in c.stage_flops)
                out.append(f"| {s.name} | {c.label} ({stages} GFLOP) | {s.trials} | {s.frames:,} | "
                           f"{s.flops / max(s.frames, 1) / 1e9:,.0f} | {s.flops / 1e15:,.1f} | "
                           f"{s.gpu_hours:,.1f} | {c.weights_bytes / GIB:.1f} | {c.activation_bytes / GIB:.1f} "
                           f"(batch {c.batch}, {c.dtype}) | {c.need_bytes / GIB:.1f} |")
            out.append("")
        replicas = profile.service_replicas
        reserved = profile.gpus_reserved(len(self.services))
        out.append(f"- scoring: {self.gpu_hours:,.1f} GPU-hours; {len(self.services)} service(s) side by side, "
                   f"{profile.service_reservation()} each: {self.scoring_hours:,.1f} h"
                   + (f"; {cluster.gpus - reserved:g} of the {cluster.gpus} GPUs score nothing "
                      f"({'one replica' if replicas == 1 else f'{replicas} replicas'} per service: the "
                      "profile's service_replicas)" if cluster.gpus > reserved else ""))
        evals = sum(t.eval_env_steps for t in self.trials)
        out.append(f"- stepping: {len(self.trials)} trials, {self.env_steps:,} env steps (+ {evals:,} in "
                   f"evaluation episodes), {self.concurrent} at once: {self.stepping_hours:,.1f} h")
        groups: dict[tuple, list[TrialCost]] = {}
        for t in self.trials:
            groups.setdefault((t.trial.env, t.trial.method), []).append(t)
        for (env, method), group in groups.items():
            t = group[0]
            out.append(f"  - {env}, {method}: {_rate(t.rate.train)} env steps/s training, "
                       f"{_rate(t.rate.evaluation)} in evaluation, {t.stepping_hours:,.1f} h per trial "
                       f"({t.rate.source})")
        bound = "scoring" if self.scoring_hours >= self.stepping_hours else "stepping"
        out.append(f"- wall-clock: {self.wall_hours:,.1f} h (the {bound} bound: the larger of the two, "
                   f"as if they overlapped fully); the services hold {reserved:g} GPU(s) for it: "
                   f"{reserved * self.wall_hours:,.0f} GPU-hours reserved")
        return out


def _rate(per_second: float) -> str:
    return f"{per_second:,.0f}" if per_second >= 100 else f"{per_second:.3g}"


def cost_plan(sweep, profile, trials, results: Path, cluster: Cluster) -> CostPlan:
    """The cost of a sweep's trials; CapacityError (one line) when the cluster cannot hold its
    services: fewer GPUs than they reserve, or a card too small for one."""
    from study.run import reward_spec_for, service_specs, settings_for
    from tadpol.service import service_name

    specs = service_specs(trials, profile)
    needed = profile.gpus_reserved(len(specs))
    if needed > cluster.gpus:
        raise CapacityError(f"sweep {sweep.name}, profile {profile.name}: its {len(specs)} reward service(s) "
                            f"reserve {needed:g} GPU ({profile.service_reservation()} each); "
                            f"--gpus {cluster.gpus} is fewer")
    from study.model_cost import costed, model_cost_for

    services = {name: ServiceCost(name, spec, model_cost_for(spec) if costed(spec) else None)
                for name, spec in specs.items()}
    card = cluster.card
    for s in services.values():
        if s.cost is not None and s.cost.need_bytes > card.memory_gib * GIB:
            c = s.cost
            raise CapacityError(
                f"sweep {sweep.name}: reward service {s.name} ({c.label}) needs {c.need_bytes / GIB:.1f} GiB "
                f"(weights {c.weights_bytes / GIB:.1f} + activations {c.activation_bytes / GIB:.1f} at batch "
                f"{c.batch}, {c.dtype} + runtime {RUNTIME_GIB:g}); card {cluster.card_name} has "
                f"{card.memory_gib:g} GiB")
    plan = CostPlan(sweep.name, profile, cluster, utilisation_from_results(results, cluster, profile.name),
                    services)
    flops_per_gpu_second = card.fp16_tflops * 1e12 * plan.utilisation.value
    for trial in trials:
        settings = settings_for(trial, profile)
        spec = reward_spec_for(trial, profile)
        frames = frames_scored(settings)
        if frames:
            service = services[service_name(spec)]
            service.trials += 1
            service.frames += frames
            if service.cost is not None:
                flops = frames * flops_per_frame(spec, settings, service.cost)
                service.flops += flops
                service.gpu_hours += flops / flops_per_gpu_second / 3600
        peers = [t for t in trials if (t.env, t.method) == (trial.env, trial.method)]
        plan.trials.append(TrialCost(trial, frames, evaluation_env_steps(settings),
                                     stepping_rate(peers, settings, profile, results)))
    fit = int(cluster.cpus // profile.trial_cpus)
    if fit < 1:
        raise CapacityError(f"profile {profile.name}: a trial reserves {profile.trial_cpus:g} CPU; "
                            f"--cpus {cluster.cpus} fits none")
    plan.concurrent = max(1, min(len(trials), profile.max_concurrent_trials or len(trials), fit))
    return plan


def evaluation_env_steps(settings) -> int:
    """Env steps of a trial's evaluation episodes: every eval_every iterations and once at the end
    (unless the last iteration evaluated), eval_episodes each, counted at the time limit."""
    if not settings.eval_episodes:
        return 0
    repeat = action_repeat(settings)
    per_iteration = frames_per_call(settings) * repeat * agent_named(settings.agent).sampling_runners(settings)
    iterations = math.ceil(settings.steps / per_iteration)
    every = settings.eval_every
    evaluations = (iterations // every if every else 0) + (0 if every and iterations % every == 0 else 1)
    return evaluations * settings.eval_episodes * episode_limit(settings) * repeat


# The totals' column of frames scored by stub, tiny and pocket models (not costed).
STAND_INS = "stand-in models (not costed)"


def total_lines(plans: list[CostPlan]) -> list[str]:
    """The table of every sweep's totals, and their sum (sweeps run one after another)."""
    from tadpol.rewards.architectures import PAPER_ARCHITECTURES

    models = [m for m in (*PAPER_ARCHITECTURES.values(), STAND_INS)
              if any(m in p.frames_by_model() for p in plans)]
    out = ["| sweep | trials | env steps | " + " | ".join(f"frames: {m}" for m in models)
           + " | PFLOP | GPU-hours | wall-clock h |",
           "|---|---|---|" + "---|" * len(models) + "---|---|---|"]

    def row(name, trials, steps, frames, flops, gpu_hours, wall):
        cells = " | ".join(f"{frames.get(m, 0):,}" for m in models)
        return (f"| {name} | {trials} | {steps:,} | {cells}{' | ' if models else ''}{flops / 1e15:,.1f} | "
                f"{gpu_hours:,.1f} | {wall:,.1f} |")

    for p in plans:
        out.append(row(p.sweep, len(p.trials), p.env_steps, p.frames_by_model(), p.flops, p.gpu_hours,
                       p.wall_hours))
    if len(plans) > 1:
        frames = {m: sum(p.frames_by_model().get(m, 0) for p in plans) for m in models}
        out.append(row("**total**", sum(len(p.trials) for p in plans), sum(p.env_steps for p in plans),
                       frames, sum(p.flops for p in plans), sum(p.gpu_hours for p in plans),
                       sum(p.wall_hours for p in plans)))
    return out


NOTES = [
    "frames scored: one per agent step of training (env steps / action repeat; the dog's repeat of 2 "
    "makes 1M env steps 500k frames); evaluation episodes score none (their runners never relabel and "
    "render nothing); state rewards (text2reward) and the ground truth score none; the budget is "
    "counted, not the last iteration's overshoot (under one rollout)",
    "per frame: TADPol runs the VAE encoder once and the UNet once, twice when contrastive (the empty "
    "prompt's pass); Vid-TADPol encodes each frame and runs the 3-D UNet on windows of clip_length "
    "frames (default 16) at stride S (default = clip_length), the last window end-aligned, so a "
    "fragment of n frames costs n rounded up to whole windows (fragments taken as whole episodes at "
    "the time limit); CLIP and LIV run the image tower once; the text encoder runs once per prompt "
    "and the one-frame model check at a trial's start is not counted; nor is the padding of a "
    "request's last chunk to the fixed batch (under one batch per request, less when the service "
    "batches several trials' requests together)",
    "FLOPs: matmuls and convolutions counted by torch's FlopCounterMode on the meta device at the "
    "model's resolution (frames are resized to it: SD 2.1 base 512, the video model 256, CLIP and "
    "LIV 224), attention on SDPA's math path so that its matmuls are counted; elementwise ops "
    "(norms, activations, softmax) are not counted",
    "memory: weights = all parameters the service loads (text encoder and full VAE included) x dtype "
    f"bytes (fp16 on a GPU); activations = the peak of live tensor bytes during the meta forward at "
    "the service's batch (each new storage counted from its creation until Python drops it), "
    "attention as a fused kernel (no tokens x tokens matrix), the largest stage's peak plus its "
    f"inputs; plus {RUNTIME_GIB:g} GiB for the CUDA context, workspaces and fragmentation",
    "GPU-hours = FLOPs / (card's fp16 dense peak x utilisation) / 3600; the utilisation is a GPU run "
    "of benchmarks/reward_service.py in results/ (the UNet's TFLOP/s over its card's peak) when one "
    f"exists, else {ASSUMED_UTILISATION:g} (assumed)",
    "wall-clock: scoring = the largest service's GPU-hours (services score side by side, one actor per "
    "replica on one GPU each, a service's GPU-hours split over its replicas); stepping = the "
    "trials' env steps and evaluation steps at the env steps/s "
    "given per trial, as many trials at once as the cluster's CPUs allow (CPUs / the profile's "
    f"trial_cpus, default {CPUS_PER_GPU} CPUs per GPU) and the profile's max_concurrent_trials; "
    "the plan gives the larger of the two, which assumes the trials step while others wait on "
    "scores; benchmark rates are CPU measurements at small frames, so rendering at 512^2 is slower",
]


def card_lines() -> list[str]:
    return ["| card | GPU | memory GiB | fp16 dense TFLOP/s |", "|---|---|---|---|"] + [
        f"| {name} | {c.label} | {c.memory_gib:g} | {c.fp16_tflops:g} |" for name, c in CARDS.items()]
