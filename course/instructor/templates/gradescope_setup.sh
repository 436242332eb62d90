#!/usr/bin/env bash
# Gradescope runs this once, to build the image; the zip is unpacked in /autograder/source.
set -euo pipefail
ROOT="${{AUTOGRADER_ROOT:-/autograder}}"
SOURCE="$ROOT/source"
if ! command -v python3 >/dev/null || ! python3 -c "import venv, ensurepip" 2>/dev/null; then
    apt-get update
    DEBIAN_FRONTEND=noninteractive apt-get install -y python3 python3-pip python3-venv
fi
python3 -m venv "$ROOT/venv"
"$ROOT/venv/bin/python" -m pip install --quiet --upgrade pip
# torch first, pinned, as the course's Makefile does (a CPU build: there is no GPU). Where
# the pinned version has no wheel for this image's Python, the range the package declares.
SETUP_TORCH="$SOURCE/tools/setup_torch.py"
"$ROOT/venv/bin/python" "$SETUP_TORCH" --quiet --spec "{torch}" \
    || "$ROOT/venv/bin/python" "$SETUP_TORCH" --quiet --spec "{torch_range}"
"$ROOT/venv/bin/python" -m pip install --quiet "$SOURCE"
