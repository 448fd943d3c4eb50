"""`tadpol envs` and `tadpol render` as a user runs them: real subprocesses, real files (bad input
in-process: the same `main`, its one-line refusals)."""

from __future__ import annotations

import subprocess
import sys

import imageio.v2 as imageio
import pytest

pytestmark = pytest.mark.slow  # starts Ray, trains or runs the CLI end to end: `make test`, not `make check`


def tadpol(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "tadpol.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


def test_envs_lists_every_env_with_sizes():
    done = tadpol("envs")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].split()[:4] == ["name", "suite", "obs", "act"]
    table = {line.split()[0]: line.split() for line in lines[1:]}
    assert table["hopper"][2:4] == ["11", "3"]
    assert table["walker2d"][2:4] == ["17", "6"]
    assert table["inverted-double-pendulum"][2:4] == ["9", "1"]
    for task in ("stand", "walk", "trot", "run"):
        assert table[f"dog-{task}"][3] == "38"


def test_render_png_and_mp4(tmp_path):
    png = tmp_path / "hopper.png"
    done = tadpol("render", "hopper", "--out", str(png), "--size", "40x56", "--floor", "grass")
    assert done.returncode == 0, done.stderr
    frame = imageio.imread(png)
    assert frame.shape == (40, 56, 3) and frame.std() > 5

    mp4 = tmp_path / "walker.mp4"
    done = tadpol("render", "walker2d", "--out", str(mp4), "--steps", "12", "--size", "32")
    assert done.returncode == 0, done.stderr
    frames = imageio.mimread(mp4)
    assert len(frames) == 13 and frames[0].shape[:2] == (32, 32)


@pytest.mark.parametrize(
    "args, message",
    [
        (["render", "hoper"], "unknown env 'hoper'; choose one of:"),
        (["render", "hopper", "--size", "0"], "frame size must be positive"),
        (["render", "hopper", "--size", "-5"], "frame size must be positive"),
        (["render", "hopper", "--camera", "top"], "unknown camera 'top'; choose one of: track"),
        (["render", "hopper", "--floor", "mud"], "unknown floor 'mud'; choose one of: stock, grass"),
        (["render", "hopper", "--steps", "5"], "must end in .mp4 or .gif"),
    ],
)
def test_bad_input_is_one_line_and_nonzero(tmp_path, args, message, refused):
    # In-process (tadpol.cli.main): the commands above are the real processes; a Python start
    # per bad input would be most of this test's time.
    out = tmp_path / "keep.png"
    out.write_bytes(b"earlier result")
    refused([*args, "--out", str(out)], message)
    assert out.read_bytes() == b"earlier result", "an earlier result was destroyed"
