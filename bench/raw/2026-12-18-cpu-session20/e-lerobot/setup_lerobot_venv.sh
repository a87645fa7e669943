#!/usr/bin/env bash
# The one-off environment in which LeRobot's own reader checked our exports (session 20).
# lerobot 0.4.4 pins torch<2.11 (and av<16, ...): its full install would pull a CUDA torch of
# several GB, so it gets its own venv with the CPU torch 2.13 wheel on disk and --no-deps.
# PyPI's torchvision does not import beside that torch ("operator torchvision::nms does not
# exist"); LeRobot's read path for video datasets with the torchcodec backend calls nothing of
# torchvision but imports it, so a stand-in package (/tmp/lrshim/torchvision, see NOTES.md) is
# put on PYTHONPATH. torchcodec needs FFmpeg's shared libraries (Debian: apt-get install ffmpeg).
set -euo pipefail
python3 -m venv /tmp/lrvenv
. /tmp/lrvenv/bin/activate
pip install -q /opt/wheels/torch-2.13.0+cpu-cp311-cp311-manylinux_2_28_x86_64.whl
pip download -q --no-deps -d /tmp/lrdl lerobot==0.4.4
pip install -q --no-deps /tmp/lrdl/lerobot-0.4.4-py3-none-any.whl
pip install -q "datasets>=4,<5" "huggingface-hub<0.36,>=0.34.2" pandas av jsonlines draccus==0.10.0 \
    einops deepdiff termcolor packaging pyarrow numpy pillow zarr pytest tqdm
pip install -q --no-deps torchcodec==0.13.0 accelerate safetensors
mkdir -p /tmp/lrshim/torchvision/transforms
cat > /tmp/lrshim/torchvision/__init__.py <<'PY'
"""Stand-in for torchvision in a one-off check of LeRobot's dataset reader; fails loudly if used."""
from . import transforms  # noqa: F401


def set_video_backend(name):
    raise RuntimeError("torchvision stand-in: no video backend (use video_backend='torchcodec')")
PY
cat > /tmp/lrshim/torchvision/transforms/__init__.py <<'PY'
class ToTensor:
    def __init__(self, *a, **k):
        raise RuntimeError("torchvision stand-in: ToTensor is not available (image features need real torchvision)")
PY
