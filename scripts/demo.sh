#!/usr/bin/env bash
# Set up (or reuse) .venv and run the main job on the bundled default.
source "$(dirname "$0")/env.sh"
exec irld-ros demo "$@"
