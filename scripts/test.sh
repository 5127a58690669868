#!/usr/bin/env bash
# Set up (or reuse) .venv and run every check: ruff, mypy on core/, the full pytest suite.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
# A ROS domain of its own per run so parallel runs on one machine never cross-talk.
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( (RANDOM % 100) + 101 ))}"
echo "[irld_ros] ruff"; ruff check irld_ros test benchmarks launch; ruff format --check --quiet irld_ros test benchmarks launch
echo "[irld_ros] mypy irld_ros/core"; mypy --no-error-summary irld_ros/core
echo "[irld_ros] pytest (ROS_DOMAIN_ID=$ROS_DOMAIN_ID)"
set +e
python -m pytest -q "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then echo "[irld_ros] pytest collected no tests"; exit 1; fi
exit "$rc"
