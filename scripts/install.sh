#!/usr/bin/env bash
# Install SocioGesture-Sim and its test tools into the active Python environment.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install -q -e ".[dev]"
# trackers declares opencv-python, which would overwrite opencv-python-headless's cv2: skip its deps.
python -m pip install -q --no-deps "trackers==2.6.1"
