#!/usr/bin/env bash
# Installs sago with its test extras (CPU torch from the local wheel, Debian's Chromium for the browser
# tests) and runs the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install -q torch==2.13.0
python -m pip install -q -e ".[test]"
# The official sam2 package for the SAM2 export tests (README's line): without its own dependencies,
# which would pull a CUDA torchvision that cannot import beside the CPU torch.
SAM2_BUILD_CUDA=0 python -m pip install -q --no-deps --no-build-isolation sam2==1.1.0
python -m pip install -q hydra-core iopath onnx
if ! command -v chromium >/dev/null 2>&1; then
    apt-get update -qq && apt-get install -y -qq chromium >/dev/null
fi
python -m pytest -q "$@"
