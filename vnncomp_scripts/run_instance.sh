#!/usr/bin/env bash
# VNN-COMP run_instance.sh for FEARL.
# Usage: run_instance.sh v1 CATEGORY ONNX_FILE VNNLIB_FILE RESULTS_FILE TIMEOUT
# Writes RESULTS_FILE in the VNN-COMP 2022+ format (unsat / sat + witness / timeout /
# unknown / error) with `fearl run-instance`.  The timeout (seconds) includes loading.
# Environment: FEARL_PYTHON (interpreter with fearl installed; default the venv of
# install_tool.sh), FEARL_BACKEND (default exact).
set -uo pipefail
TOOL_NAME=FEARL
VERSION_STRING=v1
if [ "$#" -ne 6 ] || [ "$1" != "$VERSION_STRING" ]; then
    echo "usage: $0 $VERSION_STRING CATEGORY ONNX_FILE VNNLIB_FILE RESULTS_FILE TIMEOUT (got $# arguments, version '${1:-}')" >&2
    exit 1
fi
CATEGORY=$2
ONNX_FILE=$3
VNNLIB_FILE=$4
RESULTS_FILE=$5
TIMEOUT=$6
TOOL_DIR=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
PY=${FEARL_PYTHON:-$TOOL_DIR/.venv-vnncomp/bin/python}
echo "Running $TOOL_NAME on benchmark instance in category '$CATEGORY' with onnx file '$ONNX_FILE', vnnlib file '$VNNLIB_FILE', results file '$RESULTS_FILE', and timeout $TIMEOUT"
# one thread per BLAS / onnxruntime pool: the verifier parallelises nothing itself
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
rm -f "$RESULTS_FILE"
"$PY" -m fearl.cli.main run-instance "$ONNX_FILE" "$VNNLIB_FILE" "$RESULTS_FILE" \
    --timeout "$TIMEOUT" --backend "${FEARL_BACKEND:-exact}"
rc=$?
if [ ! -f "$RESULTS_FILE" ]; then
    # fearl could not even start (bad interpreter, bad arguments): say so in the result
    echo "error" > "$RESULTS_FILE"
fi
exit $rc
