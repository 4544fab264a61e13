#!/usr/bin/env bash
# Installs sago with its test extras (CPU torch from the local wheel, Debian's Chromium for the browser
# tests) and runs the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install -q torch==2.13.0
python -m pip install -q -e ".[test]"
if ! command -v chromium >/dev/null 2>&1; then
    apt-get update -qq && apt-get install -y -qq chromium >/dev/null
fi
python -m pytest -q "$@"
