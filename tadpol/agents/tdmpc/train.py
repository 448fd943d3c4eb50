"""TD-MPC runs: settings, the training call and the paper's Dog experiments.

    settings = tdmpc_settings(env="dog-run", reward="tadpol", prompt="a dog walking",
                              steps=1_000_000, preset="dog", reward_spec=spec)
    summary = train_tdmpc(settings, Path("runs/dog-walking"))            # or resume=True

Both are the generic ones for the `tdmpc` agent (tadpol.agents.tdmpc.agent): the settings are
its Agent.settings, the loop is tadpol.agents.train.train, so the run folder is the same as every
agent's (config.json, metrics.jsonl, tb/, checkpoints/, summary.json), plus `video.mp4` of the
final policy when `video_frames > 0`.
"""

from __future__ import annotations

from pathlib import Path

from tadpol.agents.tdmpc.agent import TDMPC
from tadpol.errors import TadpolError

# The paper's Dog prompts (appendix B); the last one trains with the velocity bonus (B.4).
DOG_PROMPTS = (
    ("a dog walking", {}),
    ("a dog standing", {}),
    ("a dog standing on its hind legs", {}),
    ("a dog chasing its tail", {}),
    ("a dog rolling on the ground", {"velocity_weight": 1.0}),
)


def tdmpc_settings(**kwargs):
    """A RunSettings for a TD-MPC run (Agent.settings of the `tdmpc` agent: its preset, `small`
    by default, with `overrides`; the dog's action repeat in the env options)."""
    return TDMPC.settings(**kwargs)


def train_tdmpc(settings, run_dir: Path, resume: bool = False, progress: bool = True,
                callbacks=None, on_iteration=None, video_frames: int = 0, gpu: bool = False) -> dict:
    """tadpol.agents.train.train for TD-MPC settings (refusing any other agent's); returns the
    summary dict, with TD-MPC's agent_steps and gradient_steps."""
    from tadpol.agents.train import train

    if settings.agent != TDMPC.name:
        raise TadpolError(f"train_tdmpc trains agent {TDMPC.name!r}, the settings say {settings.agent!r}")
    return train(settings, run_dir, resume=resume, progress=progress, callbacks=callbacks,
                 on_iteration=on_iteration, video_frames=video_frames, gpu=gpu)


def run_tdmpc(env: str, steps: int, seed: int, out: Path, preset: str = "small", reward: str = "gt",
              prompt: str | None = None, reward_spec=None, shaping=None, overrides=None,
              resume: bool = False, progress: bool = True, video_frames: int = 0, **kwargs) -> dict:
    """One call from arguments to a finished run folder (tdmpc_settings + train_tdmpc)."""
    settings = tdmpc_settings(env=env, reward=reward, prompt=prompt, steps=steps, seed=seed,
                              preset=preset, overrides=overrides, reward_spec=reward_spec,
                              shaping=shaping, **kwargs)
    return train_tdmpc(settings, Path(out), resume=resume, progress=progress,
                       video_frames=video_frames)


def dog_experiments(out: Path, steps: int, seed: int = 0, preset: str = "small",
                    family: str = "tadpol", profile: str = "local", env: str = "dog-run",
                    prompts=DOG_PROMPTS, video_frames: int = 500, **kwargs) -> list[dict]:
    """The paper's Dog runs: one TD-MPC run per prompt under `out/<slug>/`, and
    `out/dog_results.csv` with each policy's ground-truth dog-run (Table 3), dog-walk and
    dog-stand returns and the stand-in note where the reward model is a stub or tiny one."""
    import csv
    import re

    from tadpol.rewards.shaping import ShapingSpec
    from tadpol.rewards.spec import RewardSpec

    out = Path(out)
    rows = []
    for prompt, shaping in prompts:
        slug = re.sub(r"[^a-z0-9]+", "-", prompt.lower()).strip("-")
        spec = RewardSpec(family=family, prompt=prompt, seed=seed, profile=profile)
        summary = run_tdmpc(env, steps, seed, out / slug, preset=preset, reward=family,
                            prompt=prompt, reward_spec=spec, shaping=ShapingSpec(**shaping),
                            video_frames=video_frames, **kwargs)
        final = summary.get("final_eval") or {}
        rows.append({"prompt": prompt, "shaping": ",".join(f"{k}={v}" for k, v in shaping.items()),
                     "env_steps": summary["env_steps"],
                     "dog_run_return": final.get("eval/dog-run_return_mean"),
                     "dog_walk_return": final.get("eval/dog-walk_return_mean"),
                     "dog_stand_return": final.get("eval/dog-stand_return_mean"),
                     "note": summary.get("note") or ""})
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "dog_results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return rows
