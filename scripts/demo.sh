#!/usr/bin/env bash
# The README's main command: set up .venv and run the end-to-end demo on the built-in scene.
set -euo pipefail
source "$(dirname "$0")/env.sh"
cd "$ROOT"
splatloc-demo "$@"
