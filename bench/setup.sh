#!/usr/bin/env bash
# Creates bench/.venv with the peer libraries the benchmarks compare against.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
python3 -m venv "$here/.venv"
"$here/.venv/bin/pip" install -q --upgrade pip
"$here/.venv/bin/pip" install -q numpy poselib pycolmap opencv-python-headless piexif
echo "bench/.venv ready: $("$here/.venv/bin/python" -c 'import poselib, numpy; print("poselib", poselib.__version__, "numpy", numpy.__version__)')"
