"""Headless rendering is chosen automatically, and explains itself when it cannot be."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from lerobot_mimicplay import rendering


def test_auto_backend_renders_in_a_clean_process():
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "EGL_PLATFORM", "DISPLAY")}
    code = (
        "from lerobot_mimicplay.rendering import configure_headless_gl\n"
        "backend = configure_headless_gl()\n"
        "import mujoco, numpy as np\n"
        "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><light pos=\"0 0 3\"/>"
        "<geom type=\"box\" size=\".5 .5 .5\" rgba=\"1 0 0 1\"/></worldbody></mujoco>')\n"
        "d = mujoco.MjData(m); mujoco.mj_forward(m, d)\n"
        "r = mujoco.Renderer(m, 32, 32); r.update_scene(d); img = r.render()\n"
        "print(backend, img.shape, int(img[..., 0].max()))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    backend, *_, red_max = result.stdout.split()
    assert backend in ("egl", "osmesa")
    assert int(red_max) > 0  # something red was drawn, not an empty buffer


def test_user_choice_is_respected(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    assert rendering.configure_headless_gl() == "osmesa"
    assert os.environ["PYOPENGL_PLATFORM"] == "osmesa"


def test_no_backend_names_what_to_install(monkeypatch):
    for key in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setattr(rendering, "probe_backend", lambda name: False)
    monkeypatch.delitem(sys.modules, "mujoco", raising=False)
    with pytest.raises(rendering.HeadlessGLError, match="libegl1.*libosmesa6"):
        rendering.configure_headless_gl()
