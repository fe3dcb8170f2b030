#!/usr/bin/env bash
# Build a separate virtualenv with the real `lerobot` package, for benchmarks/lerobot_roundtrip.py
# (never for remac-ft itself, which runs on torch 2.13).
#
# lerobot 0.4.4 (PyPI's newest; LeRobotDataset v3 arrived in 0.4.0) accepts Python >= 3.10 and
# pins torch < 2.11. What was tried here:
#  - torch 2.13 CPU (the local wheel) + `pip install --no-deps lerobot` + its dataset imports:
#    fails, because lerobot.datasets imports torchvision and the only torchvision for torch 2.13
#    (0.28.0, PyPI) is the CUDA build, whose extension does not load on a CPU torch
#    ("operator torchvision::nms does not exist").
#  - what works: lerobot's own pins from PyPI (torch 2.10.0+cu128, torchvision 0.25, torchcodec
#    0.10; 8.3 GB, 15 min here). The CUDA build runs on the CPU. torchcodec needs FFmpeg's shared
#    libraries (libavutil.so.56-59), which this machine lacks, so videos are read with
#    `--backend pyav` (torchvision's PyAV reader).
#   usage: tools/lerobot_venv.sh [VENV_DIR]   (default /work/venv-lerobot-full, outside the repository)
set -euo pipefail
VENV=${1:-/work/venv-lerobot-full}
PY=${PYTHON:-python3.11}
"$PY" -m venv "$VENV"
. "$VENV/bin/activate"
python -m pip install -q --upgrade pip
python -m pip install -q lerobot==0.4.4 h5py
python -c "import torch, lerobot; from lerobot.datasets.lerobot_dataset import LeRobotDataset; print('lerobot', lerobot.__version__, 'torch', torch.__version__)"
