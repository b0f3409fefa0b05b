#!/usr/bin/env bash
# Optional, never fails the install: let LeRobot decode videos with torchcodec, which needs FFmpeg's
# shared libraries. Without them LeRobot falls back to PyAV, which gives the same frames but reads
# a stage-2 batch of 16 windows about 1.6x and random goal frames about 2.8x slower here
# (docs/benchmark.md, "Video storage"). Installs Debian's/Ubuntu's ffmpeg when we are root with apt-get.
set -u
python="$1"
probe() { "$python" -c "import torchcodec.decoders" >/dev/null 2>&1; }
if probe; then echo "Video decoding: torchcodec"; exit 0; fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "Installing FFmpeg's libraries for torchcodec (apt-get) ..."
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends ffmpeg; } >/dev/null 2>&1
    if probe; then echo "Video decoding: torchcodec"; exit 0; fi
fi
echo "note: torchcodec cannot load FFmpeg's libraries; LeRobot will decode videos with PyAV (same frames, slower). Install ffmpeg to speed up training."
exit 0
