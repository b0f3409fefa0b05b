#!/usr/bin/env bash
# Make sure MuJoCo can render headless. lerobot_mimicplay.rendering probes EGL (surfaceless) and
# OSMesa; when neither works and we may install system packages (root + apt-get), install Mesa's
# EGL/OSMesa libraries once and probe again. Otherwise print what to install and fail.
set -u
python="$1"
if "$python" -m lerobot_mimicplay.rendering; then exit 0; fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "Installing Mesa EGL/OSMesa for headless rendering (apt-get) ..."
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
        libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 >/dev/null
    "$python" -m lerobot_mimicplay.rendering && exit 0
fi
echo "error: no headless OpenGL for MuJoCo; install libegl1 libegl-mesa0 libgl1-mesa-dri (or libosmesa6) and rerun." >&2
exit 1
