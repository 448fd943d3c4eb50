"""`tadpol score` and `tadpol models tiny` as a user runs them: the first rollout and the
undecodable video in real processes (the entry point, and stderr as a shell sees it), the rest
in-process (`tadpol.cli.main`, what the command runs): a Python start per command would be most
of their time."""

from __future__ import annotations

import json
import subprocess
import sys

import imageio.v2 as imageio
import numpy as np
import pandas as pd
import pytest

pytestmark = pytest.mark.slow  # starts Ray, trains or runs the CLI end to end: `make test`, not `make check`


def tadpol(*args, env=None):
    return subprocess.run([sys.executable, "-m", "tadpol.cli", *args], capture_output=True,
                          text=True, timeout=600, env=env)


@pytest.fixture(scope="module")
def cache_env(model_cache):
    import os

    return dict(os.environ, TADPOL_CACHE=model_cache)


@pytest.fixture
def tadpol_here(tadpol_here, monkeypatch, cache_env):
    """The shared in-process `tadpol` (conftest), with the shared model cache."""
    monkeypatch.setenv("TADPOL_CACHE", cache_env["TADPOL_CACHE"])
    return tadpol_here


def read(path):
    return pd.read_csv(path)  # plain csv: pandas' defaults, as any reader would


def test_rollout_is_reproducible_and_prompts_differ(tmp_path, cache_env, tadpol_here):
    args = ["score", "--reward", "stub", "--prompt", "a stick figure walking", "--prompt",
            "a dog", "--env", "walker2d", "--steps", "30", "--seed", "3", "--size", "32"]
    first, second = tmp_path / "a.csv", tmp_path / "b.csv"
    done = tadpol(*args, "--out", str(first), "--plot", str(tmp_path / "a.png"), env=cache_env)
    assert done.returncode == 0, done.stderr
    # The same command in another process (in-process here) writes the same bytes.
    assert tadpol_here(*args, "--out", str(second)).returncode == 0
    # Byte for byte: the rewards are written with every digit of their float (a float32 widened
    # to a float64, printed by its shortest round-trip repr), so equal files are equal numbers.
    assert first.read_bytes() == second.read_bytes()
    a, b = read(first), read(second)
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert len(a) == 60 and set(a["prompt"]) == {"a stick figure walking", "a dog"}
    walking = a[a["prompt"] == "a stick figure walking"]["reward"].to_numpy()
    dog = a[a["prompt"] == "a dog"]["reward"].to_numpy()
    assert not np.allclose(walking, dog)
    assert first.read_text().startswith("frame,episode_id,step,prompt,")  # a header row first
    assert (a["note"] == "stub/tiny models: tests the pipeline, not the paper").all()
    beside = json.loads(first.with_suffix(".json").read_text())
    assert beside["note"] == a["note"][0] and beside["reward"]["family"] == "stub"
    assert (tmp_path / "a.png").stat().st_size > 10_000


def test_tiny_tadpol_noise_seeds_and_schedules(tmp_path, tadpol_here):
    out = tmp_path / "r.csv"
    done = tadpol_here("score", "--reward", "tadpol", "--prompt", "a dog walking", "--noise-seed", "0",
                       "--noise-seed", "1", "--env", "hopper", "--steps", "12", "--size", "32",
                       "--out", str(out))
    assert done.returncode == 0, done.stderr
    table = read(out)
    # The kappa line: median error of the frames and 1/median, computed here from the rewards
    # (raw form: reward = exp(-kappa mse), the tiny model's kappa is 1).
    line = next(x for x in done.stdout.splitlines() if x.startswith("median per-frame denoising error"))
    mse = -np.log(table[table["noise_seed"] == 0]["reward"].to_numpy(np.float64)) / 1.0
    median = float(line.split("): ")[1].split(";")[0])
    assert median == pytest.approx(np.median(mse), rel=1e-3)
    assert float(line.split("kappa_for_typical_mse = ")[1].split()[0]) == pytest.approx(1 / median, rel=1e-2)
    assert "this run's kappa: 1, the model's default" in line
    by_seed = {s: g["reward"].to_numpy() for s, g in table.groupby("noise_seed")}
    assert not np.allclose(by_seed[0], by_seed[1]), "the noise seed changed nothing"
    assert {"x_position", "x_velocity", "gt_reward"} <= set(table.columns)


def test_the_authors_preset_records_each_rows_drawn_noise_level(tmp_path, tadpol_here):
    out = tmp_path / "authors.csv"
    done = tadpol_here("score", "--reward", "tadpol", "--reward-preset", "authors", "--prompt", "a dog walking",
                       "--env", "inverted-double-pendulum", "--steps", "40", "--size", "32", "--out", str(out))
    assert done.returncode == 0, done.stderr
    table = read(out)
    levels = table.groupby("episode_id")["noise_level"]
    assert (levels.nunique() == 1).all() and table["episode_id"].nunique() > 1  # one level per episode
    assert table["noise_level"].between(400, 499).all() and levels.first().nunique() > 1
    beside = json.loads(out.with_suffix(".json").read_text())["reward"]
    assert beside["noise_level_range"] == [400, 500] and beside["schedule"] == "per-frame"
    assert beside["options"] == {"contrastive_form": "authors"} and beside["contrastive"] is True
    assert "t drawn per episode from [400, 500)" in done.stdout


def test_models_tiny_then_score_a_png_folder_and_a_video_by_path(tmp_path, tadpol_here):
    done = tadpol_here("models", "tiny", "--out", str(tmp_path / "models"))
    assert done.returncode == 0, done.stderr
    frames_dir = tmp_path / "frames"
    frames_dir.mkdir()
    rng = np.random.default_rng(0)
    clip = rng.integers(0, 256, (5, 40, 48, 3), dtype=np.uint8)
    for i, frame in enumerate(clip):
        imageio.imwrite(frames_dir / f"{i:03d}.png", frame)
    out = tmp_path / "png.csv"
    done = tadpol_here("score", str(frames_dir), "--reward", "tadpol", "--model",
                       str(tmp_path / "models" / "tiny-sd"), "--prompt", "a dog", "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert read(out)["step"].tolist() == [0, 1, 2, 3, 4]

    video = tmp_path / "walk.mp4"
    assert tadpol_here("render", "walker2d", "--steps", "7", "--size", "32", "--out", str(video)).returncode == 0
    out = tmp_path / "clip.csv"
    done = tadpol_here("score", str(video), "--reward", "clip", "--model",
                       str(tmp_path / "models" / "tiny-clip"), "--prompt", "a dog", "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert len(read(out)) == 8


def test_an_undecodable_video_is_one_line(tmp_path, cache_env):
    video = tmp_path / "broken.mp4"
    video.write_bytes(b"\x00\x00\x00\x18ftypmp42 this is not a movie" * 40)
    out = tmp_path / "keep.csv"
    out.write_text("earlier,result\n")
    done = tadpol("score", "--reward", "stub", "--prompt", "x", str(video), "--out", str(out),
                  env=cache_env)
    assert done.returncode == 2, done.stderr
    assert f"input {video} is not a readable video" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr  # no ffmpeg banner, no traceback
    assert out.read_text() == "earlier,result\n"


@pytest.mark.parametrize("args, message", [
    (["--prompt", "", "--env", "hopper", "--steps", "3"], "prompt is empty"),
    (["--prompt", "x", "--env", "hopper", "--steps", "3", "--noise-level", "0"], "noise level 0"),
    (["--prompt", "x", "--env", "hopper", "--steps", "3", "--noise-level", "1000"], "noise level 1000"),
    (["--prompt", "x", "--env", "hopper", "--steps", "3", "--reward", "dalle"], "unknown reward family 'dalle'"),
    (["--prompt", "x", "--env", "hopper", "--steps", "3", "--schedule", "hourly"], "unknown noise schedule"),
    (["--prompt", "x", "--env", "hopper", "--steps", "3", "--model", "/nowhere/sd"], "does not exist"),
    (["--prompt", "x", "--env", "hopper", "--steps", "3", "--model", "org/absent-model"], "not on this machine"),
    (["--prompt", "x", "/nowhere.mp4"], "does not exist"),
    (["--prompt", "x"], "give either INPUT"),
    (["--prompt", "x", "--env", "hopper", "--steps", "0"], "--steps must be positive"),
    (["--prompt", "x", "--env", "hoper", "--steps", "3"], "unknown env 'hoper'"),
    (["--prompt", "x", "--env", "hopper", "--steps", "3", "--reward-preset", "sd"], "unknown reward preset 'sd'"),
])
def test_bad_input_is_one_line_and_keeps_earlier_results(tmp_path, cache_env, refused, monkeypatch, args,
                                                          message):
    # In-process (`tadpol.cli.main`, what the shell command runs): a Python start per case would
    # be most of this test's time. The undecodable video above checks a real process's stderr.
    monkeypatch.setenv("TADPOL_CACHE", cache_env["TADPOL_CACHE"])
    out = tmp_path / "keep.csv"
    out.write_text("earlier,result\n")
    refused(["score", "--reward", "tadpol", *args, "--out", str(out)], message)
    assert out.read_text() == "earlier,result\n"
