#!/usr/bin/env bash
# Create or reuse .venv and install the pinned requirements and irld_ros itself into it
# (idempotent: skipped when nothing changed). scripts/env.sh runs it, then activates.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3.11}"
command -v "$PY" >/dev/null 2>&1 || PY=python3
if [ ! -x .venv/bin/python ]; then
  echo "[irld_ros] creating .venv with $PY"
  "$PY" -m venv .venv
fi
STAMP=.venv/.irld_ros_installed
WANT="$(cat requirements.txt setup.py setup.cfg | sha256sum | cut -d' ' -f1)"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ]; then
  echo "[irld_ros] installing pinned requirements into .venv"
  .venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements.txt 2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
  .venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e . 2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
  echo "$WANT" > "$STAMP"
fi
# An editable install skips setup.py's data_files; mirror the ament layout into the
# venv prefix so ament_index finds the package and `lib/irld_ros/estimator` exists.
install -D -m 755 bin/estimator .venv/lib/irld_ros/estimator
install -D -m 644 resource/irld_ros .venv/share/ament_index/resource_index/packages/irld_ros
install -D -m 644 package.xml .venv/share/irld_ros/package.xml
for f in config/*.yaml launch/*.launch.* maps/*.yaml maps/*.pgm maps/README.md; do
  if [ -e "$f" ]; then install -D -m 644 "$f" ".venv/share/irld_ros/$f"; fi
done
