#!/usr/bin/env bash
# Build a separate virtualenv with the real `lerobot` package, for benchmarks/lerobot_roundtrip.py.
# lerobot 0.4.4 (the first releases with LeRobotDataset v3 are 0.4.x) pins torch<2.11, whose
# PyPI wheel is the multi-GB CUDA build; this machine's torch is the 2.13 CPU wheel. So: a
# Python 3.11 venv, the CPU torch wheel, `lerobot` without its dependencies, and only the
# dependencies its dataset code imports, at versions that work with torch 2.13.
#   usage: tools/lerobot_venv.sh [VENV_DIR]   (default /work/venv-lerobot, outside the repository)
set -euo pipefail
VENV=${1:-/work/venv-lerobot}
PY=${PYTHON:-python3.11}
TORCH_WHEEL=${TORCH_WHEEL:-$(ls /opt/wheels/torch-2.13.0*cp311*.whl 2>/dev/null | head -1)}
"$PY" -m venv "$VENV"
. "$VENV/bin/activate"
python -m pip install -q --upgrade pip
python -m pip install -q "${TORCH_WHEEL:-torch==2.13.0}"
python -m pip install -q --no-deps lerobot==0.4.4 torchvision==0.28.0
# what lerobot.datasets imports (lerobot's own pins where they do not conflict with torch 2.13)
python -m pip install -q "datasets>=4.0,<5" "huggingface-hub>=0.34.2,<0.36" "av>=15,<16" "packaging>=24.2,<26" \
  "draccus==0.10.0" "jsonlines>=4,<5" "termcolor>=2.4,<4" "einops>=0.8,<0.9" "deepdiff>=7,<9" \
  "imageio[ffmpeg]>=2.34,<3" "gymnasium>=1.1.1,<2" "pillow" "numpy<2.3"
python - <<'PY'
import torch, lerobot
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: F401
print("lerobot", lerobot.__version__, "torch", torch.__version__)
PY
