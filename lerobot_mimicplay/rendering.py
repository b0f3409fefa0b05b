"""Headless OpenGL for MuJoCo, chosen once, automatically.

MuJoCo picks its OpenGL backend from `MUJOCO_GL` when `mujoco` is imported, and PyOpenGL picks its
platform from `PYOPENGL_PLATFORM` when `OpenGL` is imported. On a machine without a display we
therefore have to decide *before* those imports. `configure_headless_gl()` does that:

1. respect an explicit `MUJOCO_GL` set by the user;
2. with a display (`DISPLAY`/`WAYLAND_DISPLAY`) keep MuJoCo's default (GLFW);
3. otherwise probe, in a child process so a failed probe cannot poison this one, EGL with
   `EGL_PLATFORM=surfaceless` (GPU or Mesa llvmpipe), then OSMesa; the first that renders wins.

The choice is written to the environment, so env workers started later inherit it without
probing again. When nothing works the error names the system packages to install.

Run `python -m lerobot_mimicplay.rendering` to see which backend is used.
"""

from __future__ import annotations

import os
import subprocess
import sys

_BACKEND_ENV = {
    "egl": {"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl", "EGL_PLATFORM": "surfaceless"},
    "osmesa": {"MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"},
}

_PROBE = """
import mujoco
model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size="1"/></worldbody></mujoco>')
with mujoco.Renderer(model, 8, 8) as renderer:
    renderer.update_scene(mujoco.MjData(model))
    renderer.render()
"""

INSTALL_HINT = (
    "MuJoCo found no working headless OpenGL. Install Mesa's EGL or OSMesa, e.g. on Debian/Ubuntu "
    "`apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri` (EGL) or `apt-get install libosmesa6` "
    "(OSMesa), or set MUJOCO_GL yourself (egl, osmesa, glfw)."
)


class HeadlessGLError(RuntimeError):
    """No OpenGL backend could render."""


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def probe_backend(name: str, timeout_s: float = 60.0) -> bool:
    """True when a child process with backend `name` renders a tiny MuJoCo scene."""
    env = {**os.environ, **_BACKEND_ENV[name]}
    try:
        result = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=timeout_s, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return result.returncode == 0


def configure_headless_gl() -> str:
    """Choose and export the OpenGL backend; return its name ('egl', 'osmesa', 'glfw' or the user's)."""
    user_choice = os.environ.get("MUJOCO_GL")
    if user_choice:
        if user_choice in _BACKEND_ENV:
            for key, value in _BACKEND_ENV[user_choice].items():
                os.environ.setdefault(key, value)
        return user_choice
    if _has_display():
        return "glfw"
    if "mujoco" in sys.modules:
        # Too late to choose: mujoco already fixed its backend at import. Say so instead of failing later.
        raise HeadlessGLError(
            "mujoco was imported before lerobot_mimicplay could choose a headless OpenGL backend. "
            "Import lerobot_mimicplay's env first, or set MUJOCO_GL=egl (with EGL_PLATFORM=surfaceless) "
            "or MUJOCO_GL=osmesa before starting Python."
        )
    for name in ("egl", "osmesa"):
        if probe_backend(name):
            os.environ.update(_BACKEND_ENV[name])
            return name
    raise HeadlessGLError(INSTALL_HINT)


def main() -> None:
    try:
        backend = configure_headless_gl()
    except HeadlessGLError as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(1) from err
    print(f"MuJoCo OpenGL backend: {backend}")


if __name__ == "__main__":
    main()
