#!/usr/bin/env bash
# VNN-COMP install_tool.sh for FEARL.
# Usage: install_tool.sh v1
# Run once by the organisers: creates a virtual environment beside the repository
# (<repo>/.venv-vnncomp) and installs FEARL and its verifier dependencies into it
# (no torch, no gymnasium: the verifier does not need them).
set -euo pipefail
TOOL_NAME=FEARL
VERSION_STRING=v1
if [ "$#" -ne 1 ] || [ "$1" != "$VERSION_STRING" ]; then
    echo "usage: $0 $VERSION_STRING (expected version string '$VERSION_STRING', got '${1:-}')" >&2
    exit 1
fi
TOOL_DIR=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV=${FEARL_VENV:-$TOOL_DIR/.venv-vnncomp}
PYTHON=${PYTHON:-python3}
echo "Installing $TOOL_NAME from $TOOL_DIR into $VENV"
"$PYTHON" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "FEARL needs Python >= 3.11")'
"$PYTHON" -m venv "$VENV"
"$VENV/bin/python" -m pip install --quiet --upgrade pip
"$VENV/bin/python" -m pip install --quiet "$TOOL_DIR"
"$VENV/bin/python" -m fearl.cli.main --version
