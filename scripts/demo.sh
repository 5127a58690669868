#!/usr/bin/env bash
# Set up (or reuse) .venv and run the main job on the bundled default.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
exec irld-ros demo "$@"
