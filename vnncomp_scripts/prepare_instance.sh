#!/usr/bin/env bash
# VNN-COMP prepare_instance.sh for FEARL.
# Usage: prepare_instance.sh v1 CATEGORY ONNX_FILE VNNLIB_FILE
# Called before each run_instance.sh; its time is not counted.  FEARL keeps no state
# between instances and needs no conversion, so this only checks the arguments and
# that the files are there (exit 1 makes the organisers' scripts skip the instance).
set -uo pipefail
VERSION_STRING=v1
if [ "$#" -ne 4 ] || [ "$1" != "$VERSION_STRING" ]; then
    echo "usage: $0 $VERSION_STRING CATEGORY ONNX_FILE VNNLIB_FILE (got $# arguments, version '${1:-}')" >&2
    exit 1
fi
CATEGORY=$2
ONNX_FILE=$3
VNNLIB_FILE=$4
echo "Preparing FEARL for benchmark instance in category '$CATEGORY' with onnx file '$ONNX_FILE' and vnnlib file '$VNNLIB_FILE'"
for f in "$ONNX_FILE" "$VNNLIB_FILE"; do
    if [ ! -f "$f" ]; then
        echo "no such file: $f" >&2
        exit 1
    fi
done
exit 0
