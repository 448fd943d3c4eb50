"""No headless OpenGL backend: one clear line, from the probe and from a command that renders."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tadpol.envs import gl
from tadpol.errors import TadpolError


@pytest.fixture
def gl_environment(monkeypatch):
    """This process's GL variables and gl.py's state, restored after the test (setenv first, so
    that a variable the test creates is removed again)."""
    for name in ("MUJOCO_GL", "PYOPENGL_PLATFORM", gl.NO_BACKEND_ENV):
        monkeypatch.setenv(name, os.environ.get(name, ""))
        monkeypatch.delenv(name)
    monkeypatch.setenv("LP_NUM_THREADS", os.environ.get("LP_NUM_THREADS", "0"))
    monkeypatch.setattr(gl, "_NO_BACKEND", None)
    return monkeypatch


@pytest.mark.slow
def test_no_working_backend_is_one_line_naming_each_backend_tried(gl_environment):
    probed = []
    gl_environment.setattr(gl, "_backend_works", lambda backend: probed.append(backend) or False)
    with pytest.raises(TadpolError) as error:
        gl.ensure_headless_gl()
    message = str(error.value)
    assert probed == list(gl.HEADLESS_BACKENDS) == ["egl", "osmesa"]
    assert "\n" not in message and message.startswith("no headless OpenGL backend works for MuJoCo")
    assert "tried MUJOCO_GL=egl, osmesa" in message and "apt-get install" in message
    with pytest.raises(TadpolError) as again:  # rendering says the same
        gl.require_gl()
    assert str(again.value) == message
    # Child processes get OpenGL off (MuJoCo and dm_control then import without GLFW's warning)
    # and the same line, without probing again.
    assert os.environ["MUJOCO_GL"] == "disable" and os.environ[gl.NO_BACKEND_ENV] == message
    gl_environment.setattr(gl, "_NO_BACKEND", None)
    gl_environment.setattr(gl, "_backend_works", lambda backend: pytest.fail("probed again"))
    with pytest.raises(TadpolError) as child:
        gl.ensure_headless_gl()
    assert str(child.value) == message


@pytest.mark.slow
def test_opengl_switched_off_by_the_user_says_so_in_one_line(gl_environment):
    gl_environment.setenv("MUJOCO_GL", "off")
    gl_environment.setattr(gl, "_backend_works", lambda backend: pytest.fail("probed"))
    with pytest.raises(TadpolError, match=r"^MUJOCO_GL=off switches MuJoCo's OpenGL off") as error:
        gl.ensure_headless_gl()
    assert "\n" not in str(error.value)
    with pytest.raises(TadpolError, match="MUJOCO_GL=off"):
        gl.require_gl()


@pytest.mark.slow
def test_render_without_a_backend_exits_with_the_hint_in_one_line(tmp_path):
    # A machine without EGL or OSMesa, as the user meets it: glvnd finds no EGL driver in an
    # empty vendor folder, and OSMesa is absent unless installed.
    (tmp_path / "no-egl-vendors").mkdir()
    out = tmp_path / "hopper.png"
    env = {k: v for k, v in os.environ.items()
           if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY", gl.NO_BACKEND_ENV)}
    env["__EGL_VENDOR_LIBRARY_DIRS"] = str(tmp_path / "no-egl-vendors")
    done = subprocess.run([sys.executable, "-m", "tadpol.cli", "render", "hopper", "--out", str(out),
                           "--size", "16"], capture_output=True, text=True, timeout=300, env=env,
                          cwd=Path(__file__).resolve().parent.parent)
    if done.returncode == 0:
        pytest.skip("a GL backend still works here without EGL's vendor files (OSMesa installed?)")
    assert done.returncode == 2, done.stderr[-3000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr[-3000:]
    assert lines[0].startswith("tadpol render: error: no headless OpenGL backend works for MuJoCo")
    assert not out.exists()
